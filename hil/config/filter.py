"""Filter files: the filter's own model, calibration, noise and service settings (TOML).

The filter's calibration is what the ground team measured, kept apart from the
emulator's true board parameters. A filter file may name a scenario with
``[model] scenario = "..."``; every section it does not give (orbit, field,
spacecraft, aero, torques, and the boards' nominal calibration and noise) is then
taken from that scenario, so by default the filter's model equals the truth's,
less the scenario's ``[residuals]``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.config.scenario import (
    MAG_RANGE_UT,
    Aero,
    Field,
    Mat3,
    Orbit,
    Spacecraft,
    Torques,
    Vec3,
    check_orbit_and_field,
    load_scenario,
)
from hil.config.schema import collect_dataclass, invertible_problem, raise_problems, read_toml, spec
from hil.errors import ScenarioError
from hil.icd.records import MAX_MISSION_S
from hil.resources import DEFAULT_FILTER, SEED_SCENARIO


@dataclass(frozen=True, kw_only=True)
class Model:
    scenario: str = spec(default="")  # take the sections not given here from this scenario
    circular_orbit: bool = spec(default=False)  # MODEL.md's ω0 and v = sqrt(μ/a) instead of Kepler
    max_step_s: float = spec(lo=1e-3, hi=10.0, default=0.1)
    # ISO 8601 UTC of OBC_TIME's zero (the flight computer's epoch): the Earth's rotation, the
    # IGRF's date and the TLE's propagation; by default the scenario's simulation.epoch_utc.
    epoch_utc: str = spec(default="")


@dataclass(frozen=True, kw_only=True)
class GyroCalibration:
    misalignment: Mat3 = spec(shape=(3, 3), lo=-10.0, hi=10.0, check=invertible_problem)  # A, as a scenario's
    alpha_ref_temp_degc: float = spec(lo=-100.0, hi=150.0)
    alpha_coeffs_rad_s: tuple[Vec3, ...] = spec(shape=(-1, 3), lo=-1.0, hi=1.0)
    noise_rad_s: float = spec(lo=0.0, lo_open=True, hi=1.0)
    # The board's sample rate, as described (0: not given): the verdict compares the frames' own.
    rate_hz: float = spec(lo=0.0, hi=1000.0, default=0.0)


@dataclass(frozen=True, kw_only=True)
class MagCalibration:
    calibration: Mat3 = spec(shape=(3, 3), lo=-10.0, hi=10.0, check=invertible_problem)  # M, as a scenario's
    offset_ut: Vec3 = spec(shape=(3,), lo=-MAG_RANGE_UT, hi=MAG_RANGE_UT)
    noise_ut: float = spec(lo=0.0, lo_open=True, hi=100.0)
    rate_hz: float = spec(lo=0.0, hi=1000.0, default=0.0)  # as the gyro's


@dataclass(frozen=True, kw_only=True)
class Estimate:
    """The states a filter for real boards adds to the study's six (off: the study's filter)."""

    gyro_bias: bool = spec(default=False)  # b_g, rad/s, gyro axes: ω_gyro = A⁻¹ω_B + α(T) + b_g
    mag_offset: bool = spec(default=False)  # b_m, µT, magnetometer axes: m = M⁻¹B_B + x0 + b_m

    @property
    def augmented(self) -> tuple[str, ...]:
        """The augmented states on, in the state's order (estimator.layout.AUGMENTED)."""
        return tuple(name for name in ("gyro_bias", "mag_offset") if getattr(self, name))


@dataclass(frozen=True, kw_only=True)
class Noise:
    """Process noise Q = diag(Qq, Qq, Qq, Qω, Qω, Qω[, Qb ×3][, Qm ×3]) · dt: densities per second."""

    q_att_per_s: float = spec(lo=0.0, hi=1.0)
    q_rate_per_s: float = spec(lo=0.0, hi=1.0)
    # Random-walk densities of the augmented states (used only when [estimate] turns them on);
    # the defaults are filters/flight.toml's, whose comments say why.
    q_gyro_bias_per_s: float = spec(lo=0.0, hi=1e-2, default=4e-12)  # rad²/s³
    q_mag_offset_per_s: float = spec(lo=0.0, hi=1e2, default=2e-7)  # µT²/s


@dataclass(frozen=True, kw_only=True)
class Init:
    """How the filter starts from the first measurements (a cold start)."""

    hypotheses: int = spec(lo=1, hi=64, default=8)  # attitudes tried about the measured field
    sigma_rate_rad_s: float = spec(lo=0.0, lo_open=True, hi=10.0, default=0.005)
    # No GYRO_RATE this long after the first MAG_FIELD: start from the magnetometer alone, the
    # rate from zero with this 1-σ and from then on from the dynamics model (docs/models.md).
    mag_only_after_s: float = spec(lo=0.0, hi=3600.0, default=5.0)
    mag_only_sigma_rate_rad_s: float = spec(lo=0.0, lo_open=True, hi=10.0, default=0.02)
    # The augmented states start at zero with these 1-σ (used only when estimated).
    sigma_gyro_bias_rad_s: float = spec(lo=0.0, lo_open=True, hi=1.0, default=0.005)
    sigma_mag_offset_ut: float = spec(lo=0.0, lo_open=True, hi=100.0, default=5.0)
    # Times since the start: no longer than a mission (MAX_MISSION_S). Margins in −2 log-likelihood:
    # 1e6 is a lead no hypothesis over any run reaches (0.1 s steps of 3 χ² degrees each), so a
    # larger one means the same, never.
    select_after_s: float = spec(lo=0.0, hi=MAX_MISSION_S, default=30.0)
    select_by_s: float = spec(lo=0.0, hi=MAX_MISSION_S, default=900.0)
    select_margin: float = spec(lo=0.0, hi=1e6, default=20.0)  # −2 log-likelihood lead of the winner
    prune_after_s: float = spec(lo=0.0, hi=MAX_MISSION_S, default=10.0)
    prune_margin: float = spec(lo=0.0, hi=1e6, default=100.0)  # −2 log-likelihood behind the best: dropped


CLOCK_MODES = ("auto", "obc", "bus")  # [service] clock


@dataclass(frozen=True, kw_only=True)
class Service:
    publish_rate_hz: float = spec(lo=0.1, hi=200.0, default=10.0)
    stale_timeout_s: float = spec(lo=0.01, hi=3600.0, default=1.0)
    track_sigma_deg: float = spec(lo=0.0, lo_open=True, hi=180.0, default=1.0)  # no attitude is further off
    clock_window: int = spec(lo=1, hi=1000, default=16)
    late_tolerance_s: float = spec(lo=0.0, hi=10.0, default=0.002)
    # χ²(3) at 99.9 %: a measurement with a larger NIS is not used; 0: no gate.
    # χ²(3) beyond 1e4 has a probability below 1e-2000: a wider gate is none (say 0).
    gate_nis: float = spec(lo=0.0, hi=1e4, default=16.27)
    # This many of one sensor in a row beyond the gate: the filter diverged; start again.
    reset_after_gated: int = spec(lo=1, hi=1_000_000, default=20)  # a day of one sensor at 10 Hz: never
    # Measurements this far apart (every sensor silent): start again rather than propagate blind.
    max_gap_s: float = spec(lo=0.1, hi=MAX_MISSION_S, default=60.0)
    # A sensor repeating its exact reading this many times in a row is stuck: not used until
    # it changes. 0: off (for a board whose noise is below its resolution, e.g. at rest).
    stuck_after: int = spec(lo=0, hi=1_000_000, default=20)  # as reset_after_gated
    # Readings no working board can produce are refused (FLAGS MEAS_IMPLAUSIBLE): a calibrated
    # field outside [min_field_ut, max_field_ut] (LEO's is 18–60 µT); a reading further than
    # max_gyro_step_rad_s or max_field_step_ut from both the last one used and the last one
    # seen (each within 1 s; 0: no check): no CubeSat turns that fast between two readings.
    min_field_ut: float = spec(lo=0.0, hi=1000.0, default=10.0)
    max_field_ut: float = spec(lo=0.0, lo_open=True, hi=1000.0, default=100.0)
    max_gyro_step_rad_s: float = spec(lo=0.0, hi=10.0, default=0.5)
    max_field_step_ut: float = spec(lo=0.0, hi=1000.0, default=20.0)
    # The gyro against the field (docs/reliability.md, defences): over each interval the
    # field's turn in body axes must be the one the gyro integrates, within the field's own turn
    # along the orbit, 5σ of the magnetometer's noise, and the allowance times the time for a
    # gyro bias the calibration misses (the check does not take the filter's b_g off: a swap of
    # two axes at a steady rate is a bias); 2 of 4 intervals beyond: MEAS_IMPLAUSIBLE and MODE
    # DEGRADED until 12 agree in a row. 10 s: 5σ of the seed boards' noise is 0.4 deg/s of it,
    # and a broken gyro is caught within 20-35 s. 0: off. Beyond 600 s the field's own turn (up
    # to ~3 orbital rates, ~120° in 600 s in LEO) nears the half turn where an angle wraps.
    gyro_field_interval_s: float = spec(lo=0.0, hi=600.0, default=10.0)
    # 0.3 deg/s, with the noise's share (0.15-0.4 deg/s over 10 s), passes a bias of 0.45-0.7
    # deg/s across the field; the boards of `hil accuracy -r residuals` (0.1 deg/s per axis the
    # calibration misses) need 0.1. Beyond 10 deg/s no gyro's bias: no check.
    gyro_field_allowance_deg_s: float = spec(lo=0.0, hi=10.0, default=0.3)
    # Mission time from OBC_TIME ("obc"), from the frames' bus stamps ("bus": the first sensor
    # frame is mission_start_s, at rate 1; ICD, Time), or OBC_TIME unless none comes within
    # obc_wait_s of bus time after the first sensor frame ("auto"; the ICD sends it at 1 Hz).
    clock: str = spec(choices=CLOCK_MODES, default="auto")
    obc_wait_s: float = spec(lo=0.0, hi=3600.0, default=2.0)
    mission_start_s: float = spec(lo=-1e9, hi=1e9, default=0.0)
    # The bus profile (docs/bus-profiles.md) the boards speak, beside this file; "": the ICD's.
    # A command's --profile wins over it.
    profile: str = spec(default="")


@dataclass(frozen=True, kw_only=True)
class FilterConfig:
    model: Model = dataclasses.field(default_factory=Model)
    orbit: Orbit
    field: Field = dataclasses.field(default_factory=Field)
    torques: Torques = dataclasses.field(default_factory=Torques)
    spacecraft: Spacecraft
    aero: Aero | None = None  # needed only with torques.aerodynamic
    gyro: GyroCalibration
    mag: MagCalibration
    noise: Noise
    estimate: Estimate = dataclasses.field(default_factory=Estimate)
    init: Init = dataclasses.field(default_factory=Init)
    service: Service = dataclasses.field(default_factory=Service)
    source: str = dataclasses.field(default="<memory>", compare=False)


_FROM_SCENARIO = ("orbit", "field", "torques", "spacecraft", "aero")


def _sections_from_scenario(path: Path) -> dict[str, Any]:
    sc = load_scenario(path)
    out: dict[str, Any] = {name: _given(dataclasses.asdict(getattr(sc, name))) for name in _FROM_SCENARIO}
    out["model"] = {"epoch_utc": sc.simulation.epoch_utc} if sc.simulation.epoch_utc else {}
    g, m = sc.gyro, sc.mag
    out["gyro"] = {
        "misalignment": g.misalignment,
        "alpha_ref_temp_degc": g.alpha_ref_temp_degc,
        "alpha_coeffs_rad_s": g.alpha_coeffs_rad_s,
        "noise_rad_s": g.noise_rad_s,
    }
    out["mag"] = {"calibration": m.calibration, "offset_ut": m.offset_ut, "noise_ut": m.noise_ut}
    return out


def _given(table: dict[str, Any]) -> dict[str, Any]:
    """A section as a file would give it: without the values that stand for "not given"
    (NaN numbers, empty arrays of lines)."""
    return {
        k: v for k, v in table.items() if not (isinstance(v, float) and math.isnan(v)) and v not in ((), "")
    }


def filter_from_dict(
    data: dict[str, Any], source: str = "<memory>", base_dir: Path | None = None
) -> FilterConfig:
    data = dict(data)
    ref = data.get("model", {}).get("scenario") if isinstance(data.get("model"), dict) else None
    if ref is not None and not isinstance(ref, str):
        raise ScenarioError(
            f"{source}: model.scenario: expected a scenario file's path (a string), got {ref!r}"
        )
    if ref:
        path = Path(ref)
        if not path.is_absolute():
            path = (base_dir or Path.cwd()) / path
        try:
            sections = _sections_from_scenario(path)
        except ScenarioError as exc:  # the scenario's own line, and which file named it
            raise ScenarioError(f"{source}: model.scenario: {exc}") from None
        for name, table in sections.items():
            if name in data and isinstance(data[name], dict) and isinstance(table, dict):
                data[name] = {**table, **data[name]}
            else:
                data.setdefault(name, table)
    service = data.get("service")
    if isinstance(service, dict) and isinstance(service.get("profile"), str) and service["profile"]:
        where = Path(service["profile"])
        if not where.is_absolute():  # beside the filter file, as [model] scenario
            data["service"] = {**service, "profile": str((base_dir or Path.cwd()) / where)}
    problems: list[str] = []
    cfg = collect_dataclass(FilterConfig, data, "", source, problems)
    raise_problems(problems)
    if cfg.torques.aerodynamic and cfg.aero is None:
        problems.append(f"{source}: aero: missing (torques.aerodynamic is on; or set it false)")
    if cfg.service.min_field_ut >= cfg.service.max_field_ut:
        problems.append(f"{source}: service.min_field_ut must be below service.max_field_ut")
    try:
        check_orbit_and_field(cfg.orbit, cfg.field, cfg.model.epoch_utc, source, "model.epoch_utc")
    except ScenarioError as exc:
        problems.append(str(exc))
    raise_problems(problems)
    return dataclasses.replace(cfg, source=source)


def load_filter(path: str | Path = DEFAULT_FILTER, scenario: str | Path | None = None) -> FilterConfig:
    """Read a filter file; errors are one line naming the file and the field. ``scenario``:
    take the model from this scenario instead of the file's ``[model] scenario`` (the file's
    own sections still win over it)."""
    path = Path(path)
    data = read_toml(path)
    if scenario is not None:
        model = data.get("model", {})
        if not isinstance(model, dict):
            raise ScenarioError(f"{path}: model: expected a table")
        data = {**data, "model": {**model, "scenario": str(Path(scenario).resolve())}}
    return filter_from_dict(data, str(path), path.parent)


def filter_for_scenario(scenario_path: str | Path, base: FilterConfig | None = None) -> FilterConfig:
    """A filter whose model and calibration are a scenario's nominal ones, with ``base``'s tuning."""
    base = base or load_filter()
    data = {
        "model": {**_given(dataclasses.asdict(base.model)), "scenario": str(Path(scenario_path).resolve())},
        "noise": dataclasses.asdict(base.noise),
        "estimate": dataclasses.asdict(base.estimate),
        "init": dataclasses.asdict(base.init),
        "service": dataclasses.asdict(base.service),
    }
    return filter_from_dict(data, f"{base.source} with {scenario_path}")


def filter_for_run(filter_path: str | Path | None, scenario_path: str | Path) -> FilterConfig:
    """The filter for a run of a scenario: the filter file given, on that scenario's model
    (:func:`load_filter` with ``scenario``); with none, the default filter, or for a scenario
    other than the seed's, a filter whose model and calibration are that scenario's
    (:func:`filter_for_scenario`, with the default tuning)."""
    if filter_path is not None:
        return load_filter(filter_path, scenario=scenario_path)
    if Path(scenario_path).resolve() != SEED_SCENARIO.resolve():
        return filter_for_scenario(scenario_path, load_filter(DEFAULT_FILTER))
    return load_filter(DEFAULT_FILTER)
