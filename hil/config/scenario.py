"""Scenario files: one TOML file loaded into frozen dataclasses, validated at load time.

Each field declares its unit in its name and, through ``spec()``, what it accepts.
A bad file raises :class:`ScenarioError` with one line naming the file, the field
and what was expected, e.g.
``scenarios/x.toml: gyro.rate_hz: expected a number in [1, 200], got 500``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil.config.faults import Fault, window_problem
from hil.config.schema import (
    check_invertible,
    collect_dataclass,
    inertia_problem,
    invertible_problem,
    raise_problems,
    read_toml,
    spec,
)
from hil.errors import ScenarioError
from hil.icd.records import MAX_MISSION_S
from hil.physics.epoch import parse_epoch_utc
from hil.physics.orbit import KeplerElements, orbital_period_s
from hil.physics.tle import parse_tle, propagate_teme

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]
# What the ICD's frames carry (dbc/adcs.dbc): GYRO_RATE's RATE_* and MAG_FIELD's FIELD_*.
GYRO_RANGE_RAD_S = 2.0
MAG_RANGE_UT = 163.84


@dataclass(frozen=True, kw_only=True)
class Simulation:
    duration_s: float = spec(lo=0.0, lo_open=True, hi=MAX_MISSION_S)  # OBC_TIME carries no later time
    seed: int = spec(lo=0, hi=2**63 - 1)  # a 64-bit integer, as JSON readers and numpy take it
    step_s: float = spec(lo=1e-4, hi=1.0, default=0.05)
    truth_rate_hz: float = spec(lo=0.1, hi=1000.0, default=10.0)
    obc_time_rate_hz: float = spec(lo=0.1, hi=100.0, default=1.0)
    # ISO 8601 UTC: mission time 0 and OBC_TIME's zero (ICD.md); the Earth's rotation (GMST),
    # the IGRF's date and a TLE's propagation come from it. "": none (Kepler, dipole only).
    epoch_utc: str = spec(default="")


KEPLER = (
    "semi_major_axis_km",
    "eccentricity",
    "inclination_deg",
    "raan_deg",
    "arg_perigee_deg",
    "true_anomaly_deg",
)


@dataclass(frozen=True, kw_only=True)
class Orbit:
    """Kepler elements at the epoch (the study's), or a TLE propagated by SGP4: one or the
    other. An element not given is NaN."""

    semi_major_axis_km: float = spec(lo=6478.0, hi=100000.0, default=math.nan)
    eccentricity: float = spec(lo=0.0, hi=0.9, default=math.nan)
    inclination_deg: float = spec(lo=0.0, hi=180.0, default=math.nan)
    raan_deg: float = spec(lo=-360.0, hi=360.0, default=math.nan)
    arg_perigee_deg: float = spec(lo=-360.0, hi=360.0, default=math.nan)
    true_anomaly_deg: float = spec(lo=-360.0, hi=360.0, default=math.nan)
    j2: bool = spec(default=False)
    tle: tuple[str, ...] = spec(default=(), lines=2)  # the two lines of a TLE, or none

    def elements(self) -> KeplerElements:
        return KeplerElements(
            semi_major_axis_m=self.semi_major_axis_km * 1e3,
            eccentricity=self.eccentricity,
            inclination_rad=math.radians(self.inclination_deg),
            raan_rad=math.radians(self.raan_deg),
            arg_perigee_rad=math.radians(self.arg_perigee_deg),
            true_anomaly_rad=math.radians(self.true_anomaly_deg),
        )

    @property
    def period_s(self) -> float:
        """The Kepler period, or a TLE's from its mean motion."""
        if self.tle:
            return 2.0 * math.pi / (parse_tle(*self.tle).no_kozai / 60.0)  # rad/min
        return orbital_period_s(self.semi_major_axis_km * 1e3)


@dataclass(frozen=True, kw_only=True)
class Field:
    """The study's axial dipole, a tilted dipole (g10, g11, h11) turning with the Earth, or the
    IGRF-14 to ``degree`` (13: the whole model) at the epoch plus mission time."""

    model: str = spec(choices=("axial", "tilted", "igrf"), default="axial")
    g10_nt: float = spec(lo=-1e5, hi=1e5, default=-29404.8)
    g11_nt: float = spec(lo=-1e5, hi=1e5, default=-1450.9)
    h11_nt: float = spec(lo=-1e5, hi=1e5, default=4652.5)
    degree: int = spec(lo=1, hi=13, default=13)
    # The Earth's rotation angle at mission time 0 with no epoch; with one, GMST (IAU-82).
    gmst0_deg: float = spec(lo=-360.0, hi=360.0, default=math.nan)


IGRF_YEARS = (1900, 2035)  # the model's first epoch; 2030 plus five years on the 2025 model's SV


def check_orbit_and_field(orbit: Orbit, fld: Field, epoch_utc: str, source: str, epoch_path: str) -> None:
    """The checks that span the orbit, the field and the epoch (``epoch_path``: where the
    epoch is given, for the message)."""
    given = [name for name in KEPLER if not math.isnan(getattr(orbit, name))]
    if orbit.tle:
        if given:
            raise ScenarioError(
                f"{source}: orbit.{given[0]}: give orbit.tle or the Kepler elements, not both"
            )
        try:
            parse_tle(*orbit.tle)
        except ValueError as exc:
            raise ScenarioError(f"{source}: orbit.tle: {exc}") from None
    else:
        missing = [name for name in KEPLER if name not in given]
        if missing:
            raise ScenarioError(
                f"{source}: orbit.{missing[0]}: missing (a Kepler element, or give orbit.tle)"
            )
        perigee_km = orbit.semi_major_axis_km * (1 - orbit.eccentricity)
        if perigee_km < 6478.0:
            raise ScenarioError(
                f"{source}: orbit.eccentricity: perigee at {perigee_km - 6378.137:.0f} km altitude "
                "is below 100 km"
            )
    if epoch_utc:
        try:
            when = parse_epoch_utc(epoch_utc)
        except ValueError as exc:
            raise ScenarioError(f"{source}: {epoch_path}: {exc}") from None
        if fld.model == "igrf" and not IGRF_YEARS[0] <= when.year < IGRF_YEARS[1]:
            raise ScenarioError(
                f"{source}: {epoch_path}: the IGRF-14 covers {IGRF_YEARS[0]}–2030 (and a few years on its "
                f"secular variation), not {when.year}"
            )
        if orbit.tle:
            try:
                propagate_teme(parse_tle(*orbit.tle), when, 0.0)
            except ValueError as exc:
                raise ScenarioError(f"{source}: orbit.tle: {exc}, at {epoch_path}") from None
        if not math.isnan(fld.gmst0_deg):
            raise ScenarioError(
                f"{source}: field.gmst0_deg: not with {epoch_path} (the Earth's angle is GMST then)"
            )
    else:
        for needs, what in ((orbit.tle, "orbit.tle"), (fld.model == "igrf", 'field.model = "igrf"')):
            if needs:
                raise ScenarioError(f"{source}: {what} needs {epoch_path} (an ISO 8601 UTC time)")


@dataclass(frozen=True, kw_only=True)
class Spacecraft:
    inertia_kg_m2: Mat3 = spec(
        shape=(3, 3), lo=-1e6, hi=1e6, check=inertia_problem
    )  # the ISS is ~1e8; a CubeSat ~0.05


@dataclass(frozen=True, kw_only=True)
class Aero:
    drag_coefficient: float = spec(lo=0.0, hi=10.0)
    area_m2: float = spec(lo=0.0, hi=100.0)
    cop_offset_b_m: Vec3 = spec(shape=(3,), lo=-100.0, hi=100.0)
    rho0_kg_m3: float = spec(lo=0.0, hi=1.0)
    h0_km: float = spec(lo=0.0, hi=2000.0)
    scale_height_km: float = spec(lo=1.0, hi=1000.0, lo_open=True)


@dataclass(frozen=True, kw_only=True)
class Torques:
    """Which external torques act (switch one off to study it, or for a torque-free check)."""

    gravity_gradient: bool = spec(default=True)
    aerodynamic: bool = spec(default=True)


@dataclass(frozen=True, kw_only=True)
class Initial:
    q_orb2b: tuple[float, float, float, float] = spec(shape=(4,), lo=-1.0, hi=1.0)
    # 5× the gyro's whole range (±2 rad/s): a saturation study fits, the RK4 step stays accurate
    omega_b_rad_s: Vec3 = spec(shape=(3,), lo=-10.0, hi=10.0)


@dataclass(frozen=True, kw_only=True)
class Thermal:
    """Board temperature T(t) = mean + amplitude sin(2π t / period + phase)."""

    mean_degc: float = spec(lo=-100.0, hi=150.0)
    amplitude_degc: float = spec(lo=0.0, hi=100.0)
    period_s: float = spec(lo=0.0, hi=1e9, default=0.0)  # 0: one orbital period; else at least 1 s
    phase_deg: float = spec(lo=-360.0, hi=360.0, default=0.0)


@dataclass(frozen=True, kw_only=True)
class Gyro:
    rate_hz: float = spec(lo=1.0, hi=200.0)
    phase_s: float = spec(lo=0.0, hi=1.0, default=0.0)
    hk_rate_hz: float = spec(lo=0.1, hi=10.0, default=1.0)
    noise_rad_s: float = spec(lo=0.0, hi=1.0)
    range_rad_s: float = spec(lo=0.0, lo_open=True, hi=2.0, default=2.0)  # GYRO_RATE carries ±2 rad/s
    misalignment: Mat3 = spec(shape=(3, 3), lo=-10.0, hi=10.0, check=invertible_problem)  # near the identity
    alpha_ref_temp_degc: float = spec(lo=-100.0, hi=150.0, default=25.0)
    alpha_coeffs_rad_s: tuple[Vec3, ...] = spec(shape=(-1, 3), lo=-1.0, hi=1.0)  # per °C^k: a drift in rad/s
    temp_offset_degc: float = spec(lo=-50.0, hi=50.0, default=0.0)
    temp_noise_degc: float = spec(lo=0.0, hi=10.0, default=0.05)
    overtemp_degc: float = spec(lo=-100.0, hi=200.0, default=85.0)


@dataclass(frozen=True, kw_only=True)
class Mag:
    rate_hz: float = spec(lo=1.0, hi=100.0)
    phase_s: float = spec(lo=0.0, hi=1.0, default=0.0)
    hk_rate_hz: float = spec(lo=0.1, hi=10.0, default=1.0)
    noise_ut: float = spec(lo=0.0, hi=100.0)
    range_ut: float = spec(lo=0.0, lo_open=True, hi=163.84, default=163.84)  # MAG_FIELD carries ±163.84 µT
    calibration: Mat3 = spec(shape=(3, 3), lo=-10.0, hi=10.0, check=invertible_problem)  # near the identity
    offset_ut: Vec3 = spec(shape=(3,), lo=-MAG_RANGE_UT, hi=MAG_RANGE_UT)  # beyond it every reading saturates
    temp_offset_degc: float = spec(lo=-50.0, hi=50.0, default=0.0)
    temp_noise_degc: float = spec(lo=0.0, hi=10.0, default=0.05)
    overtemp_degc: float = spec(lo=-100.0, hi=200.0, default=85.0)


@dataclass(frozen=True, kw_only=True)
class Residuals:
    """Calibration errors the ground team did not measure: added to the boards' true
    parameters by the emulator, unknown to a filter built from the nominal values."""

    # b_g at t = 0, gyro axes (within the gyro's range); b_m at t = 0, magnetometer axes (within its
    # range); the misalignment and calibration added to the boards' (small beside the identity)
    gyro_bias_rad_s: Vec3 = spec(
        shape=(3,), lo=-GYRO_RANGE_RAD_S, hi=GYRO_RANGE_RAD_S, default=(0.0, 0.0, 0.0)
    )
    gyro_misalignment: Mat3 = spec(shape=(3, 3), lo=-1.0, hi=1.0, default=((0.0,) * 3,) * 3)
    mag_offset_ut: Vec3 = spec(shape=(3,), lo=-MAG_RANGE_UT, hi=MAG_RANGE_UT, default=(0.0, 0.0, 0.0))
    mag_calibration: Mat3 = spec(shape=(3, 3), lo=-1.0, hi=1.0, default=((0.0,) * 3,) * 3)
    # b_g and b_m wander from there as random walks of these densities (per axis; 0: constant),
    # drawn from their own random streams, so the boards' noise is the same with or without.
    gyro_bias_rw_rad_s_sqrt_s: float = spec(lo=0.0, hi=1e-2, default=0.0)
    mag_offset_rw_ut_sqrt_s: float = spec(lo=0.0, hi=10.0, default=0.0)


@dataclass(frozen=True, kw_only=True)
class Scenario:
    simulation: Simulation
    orbit: Orbit
    spacecraft: Spacecraft
    aero: Aero
    initial: Initial
    thermal: Thermal
    gyro: Gyro
    mag: Mag
    field: Field = dataclasses.field(default_factory=Field)
    torques: Torques = dataclasses.field(default_factory=Torques)
    residuals: Residuals = dataclasses.field(default_factory=Residuals)
    faults: tuple[Any, ...] = dataclasses.field(default=())  # sim_bus.faults.Fault, from [[faults]] tables
    source: str = dataclasses.field(default="<memory>", compare=False)

    @property
    def thermal_period_s(self) -> float:
        return self.thermal.period_s or self.orbit.period_s


# --------------------------------------------------------------------------- loading


def _validate_physics(sc: Scenario, source: str) -> None:
    """Checks that span fields: a board's matrix with its residual still invertible, the
    orbit with its field and epoch (each field's own checks were made as it was read)."""
    res = sc.residuals
    for path, mat in (
        ("residuals.gyro_misalignment", np.asarray(sc.gyro.misalignment) + np.asarray(res.gyro_misalignment)),
        ("residuals.mag_calibration", np.asarray(sc.mag.calibration) + np.asarray(res.mag_calibration)),
    ):
        check_invertible(mat, path, source)
    q = np.asarray(sc.initial.q_orb2b)
    if abs(np.linalg.norm(q) - 1.0) > 1e-6:
        raise ScenarioError(
            f"{source}: initial.q_orb2b: expected a unit quaternion [q0, q1, q2, q3], "
            f"got norm {np.linalg.norm(q):.6g}"
        )
    # A board's temperature does not cycle within a second: a shorter period only aliases the
    # samples into noise, and a tiny one overflows 2π t / period (a NaN temperature).
    if 0.0 < sc.thermal.period_s < 1.0:
        raise ScenarioError(
            f"{source}: thermal.period_s: expected 0 (one orbital period) or a period of at least 1 s, "
            f"got {sc.thermal.period_s:g}"
        )
    check_orbit_and_field(sc.orbit, sc.field, sc.simulation.epoch_utc, source, "simulation.epoch_utc")


def _faults(items: Any, source: str, problems: list[str]) -> tuple[Any, ...]:
    if not isinstance(items, list):
        problems.append(f"{source}: faults: expected [[faults]] tables")
        return ()
    faults = tuple(
        collect_dataclass(Fault, item, f"faults[{i}]", source, problems) for i, item in enumerate(items)
    )
    for i, fault in enumerate(faults):
        problem = window_problem(fault, f"faults[{i}]") if fault is not None else None
        if problem:
            problems.append(f"{source}: {problem}")
    return faults


def scenario_from_dict(data: dict[str, Any], source: str = "<memory>") -> Scenario:
    """Build and validate a scenario from an already-parsed TOML document: every problem of
    its fields at once, then (when they are all right) the checks that span them."""
    data = dict(data)
    problems: list[str] = []
    faults = _faults(data.pop("faults"), source, problems) if "faults" in data else ()
    sc = collect_dataclass(Scenario, data, "", source, problems)
    raise_problems(problems)
    sc = dataclasses.replace(sc, source=source, faults=faults)
    _validate_physics(sc, source)
    return sc


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario TOML file. Raises :class:`ScenarioError` with a one-line message."""
    return scenario_from_dict(read_toml(path), str(path))


def with_overrides(sc: Scenario, **sections: dict[str, Any]) -> Scenario:
    """A copy of ``sc`` with some fields of some sections replaced (for CLI flags and tests)."""
    changes = {name: dataclasses.replace(getattr(sc, name), **values) for name, values in sections.items()}
    return dataclasses.replace(sc, **changes)
