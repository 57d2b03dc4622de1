"""The true state of the satellite over time, and the truth file that records it.

:class:`TruthPropagator` is the thin stateful shell over the pure dynamics: it
holds the state ``[r_eci, v_eci, q_orb2b, ω_b]`` and advances it to each
requested time. The truth file is a CSV (one row per truth sample, mission time
in seconds) with a JSON sidecar holding the constants (the boards' true
calibration among them). Neither ever goes onto the sensor bus.
"""

from __future__ import annotations

import numpy as np

from hil.config.scenario import Scenario
from hil.errors import ScenarioError
from hil.jit import jit
from hil.offsets import flat_array
from hil.physics.dynamics import NO_EPHEMERIS, TRUTH_STATE, propagate_truth
from hil.physics.ephemeris import hermite_rv, orbit_table
from hil.physics.epoch import earth_rotation, parse_epoch_utc
from hil.physics.geomag import R_GEOMAG_REF_M, dipole_field, dipole_model, tilted_dipole_eci
from hil.physics.igrf import fields_eci_t, igrf_planes
from hil.physics.orbit import J2_EARTH, MU_EARTH_M3_S2, R_EARTH_M, dcm_eci2orb, kepler_rv_eci
from hil.physics.quaternion import dcm_orb2b
from hil.physics.tle import parse_tle


@jit
def field_eci_and_body(
    x: np.ndarray, k_eci: np.ndarray, b0_t: float, r_ref_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The dipole field at the truth state's position, in ECI and in body axes (T):
    B_B = A_orb2b A_in2orb B_ECI."""
    s = TRUTH_STATE
    r, v = x[s.r_eci_m : s.r_eci_m + 3].copy(), x[s.v_eci_m_s : s.v_eci_m_s + 3].copy()
    b_eci = dipole_field(r, k_eci, b0_t, r_ref_m)
    return b_eci, dcm_orb2b(x[s.q_orb2b : s.q_orb2b + 4].copy()) @ (dcm_eci2orb(r, v) @ b_eci)


@jit
def propagate_truth_through(
    x: np.ndarray,
    t0_s: float,
    times_s: np.ndarray,
    max_step_s: float,
    inertia_kg_m2: np.ndarray,
    inertia_inv: np.ndarray,
    mu_m3_s2: float,
    j2: float,
    r_ref_m: float,
    cd_area_m2: float,
    r_cp_b_m: np.ndarray,
    atmosphere: np.ndarray,
    gravity_gradient_on: float,
    ephemeris: tuple,
) -> np.ndarray:
    """The truth state at each of ``times_s`` (ascending, ≥ t0), stepping from one to the
    next exactly as successive :func:`propagate_truth` calls would: n×13."""
    out = np.empty((times_s.shape[0], x.shape[0]))
    y, t = x, t0_s
    for i in range(times_s.shape[0]):
        y = propagate_truth(
            y,
            t,
            times_s[i] - t,
            max_step_s,
            inertia_kg_m2,
            inertia_inv,
            mu_m3_s2,
            j2,
            r_ref_m,
            cd_area_m2,
            r_cp_b_m,
            atmosphere,
            gravity_gradient_on,
            ephemeris,
        )
        t = times_s[i]
        out[i] = y
    return out


@jit
def fields_eci_and_body(
    states: np.ndarray,
    times_s: np.ndarray,
    k: np.ndarray,
    tilted: bool,
    gmst0_rad: float,
    b0_t: float,
    r_ref_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`field_eci_and_body` at each state (the tilted dipole turned to each time)."""
    n = states.shape[0]
    b_eci, b_b = np.empty((n, 3)), np.empty((n, 3))
    for i in range(n):
        k_i = tilted_dipole_eci(k, times_s[i], gmst0_rad) if tilted else k
        b_eci[i], b_b[i] = field_eci_and_body(states[i], k_i, b0_t, r_ref_m)
    return b_eci, b_b


@jit
def in_body(states: np.ndarray, b_eci: np.ndarray) -> np.ndarray:
    """Each field (n, 3), ECI, in body axes at each truth state: B_B = A_orb2b A_in2orb B."""
    s = TRUTH_STATE
    out = np.empty_like(b_eci)
    for i in range(states.shape[0]):
        x = states[i]
        r, v = x[s.r_eci_m : s.r_eci_m + 3].copy(), x[s.v_eci_m_s : s.v_eci_m_s + 3].copy()
        out[i] = dcm_orb2b(x[s.q_orb2b : s.q_orb2b + 4].copy()) @ (dcm_eci2orb(r, v) @ b_eci[i].copy())
    return out


# The truth's SGP4 orbit is tabulated this finely (cubic Hermite, r within ~2 cm of SGP4's,
# hil.physics.ephemeris) over the run and a minute beyond it.
TRUTH_TABLE_STEP_S = 10.0


def truth_ephemeris(sc: Scenario) -> tuple:
    """The ephemeris :func:`propagate_truth` takes: a TLE's SGP4 orbit over the run, or none."""
    if not sc.orbit.tle:
        return NO_EPHEMERIS
    try:
        tab = orbit_table(
            parse_tle(*sc.orbit.tle),
            parse_epoch_utc(sc.simulation.epoch_utc),
            0.0,
            sc.simulation.duration_s + 60.0,
            TRUTH_TABLE_STEP_S,
        )
    except ValueError as exc:  # SGP4 fails within the run: the TLE is too far from the epoch
        raise ScenarioError(f"{sc.source}: orbit.tle: {exc}, in the run from simulation.epoch_utc") from None
    return (tab.t0_s, tab.step_s, tab.r_teme_m, tab.v_teme_m_s, tab.a_teme_m_s2)


class TruthPropagator:
    """Advances the scenario's true state monotonically in time."""

    def __init__(self, sc: Scenario) -> None:
        self.scenario = sc
        self._ephemeris = truth_ephemeris(sc)
        if sc.orbit.tle:
            r, v, _ = hermite_rv(0.0, *self._ephemeris)
        else:
            r, v = kepler_rv_eci(sc.orbit.elements(), 0.0)
        q = np.asarray(sc.initial.q_orb2b, dtype=float)
        self._x = flat_array(
            TRUTH_STATE,
            r_eci_m=r,
            v_eci_m_s=v,
            q_orb2b=q / np.linalg.norm(q),
            omega_b_rad_s=sc.initial.omega_b_rad_s,
        )
        self.t_s = 0.0
        inertia = np.asarray(sc.spacecraft.inertia_kg_m2, dtype=float)
        a = sc.aero
        self._args = (
            inertia,
            np.linalg.inv(inertia),
            MU_EARTH_M3_S2,
            J2_EARTH if sc.orbit.j2 else 0.0,
            R_EARTH_M,
            a.drag_coefficient * a.area_m2 if sc.torques.aerodynamic else 0.0,
            np.asarray(a.cop_offset_b_m, dtype=float),
            np.array([a.rho0_kg_m3, a.h0_km * 1e3, a.scale_height_km * 1e3, R_EARTH_M]),
            1.0 if sc.torques.gravity_gradient else 0.0,
            self._ephemeris,
        )
        self._max_step_s = sc.simulation.step_s
        fld = sc.field
        self._igrf = fld.model == "igrf"
        self._k, self._b0_t = dipole_model(
            "tilted" if self._igrf else fld.model, fld.g10_nt, fld.g11_nt, fld.h11_nt
        )
        self._tilted = fld.model == "tilted"
        self._gmst0_rad, self._earth_rate = earth_rotation(sc.simulation.epoch_utc, fld.gmst0_deg)
        self._planes = (
            igrf_planes(parse_epoch_utc(sc.simulation.epoch_utc), fld.degree) if self._igrf else None
        )

    @property
    def state(self) -> np.ndarray:
        return self._x.copy()

    def advance_to(self, t_s: float) -> None:
        if t_s < self.t_s:
            raise ValueError(f"truth cannot go back in time ({t_s} < {self.t_s})")
        if t_s > self.t_s:
            self._x = propagate_truth(self._x, self.t_s, t_s - self.t_s, self._max_step_s, *self._args)
            self.t_s = t_s

    def advance_through(self, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance through ``times_s`` in one compiled call: the state at each (n×13) and the
        field there in ECI and in body axes (n×3 each, T)."""
        if len(times_s) and times_s[0] < self.t_s:
            raise ValueError(f"truth cannot go back in time ({times_s[0]} < {self.t_s})")
        states = propagate_truth_through(self._x, self.t_s, times_s, self._max_step_s, *self._args)
        if len(times_s):
            self._x, self.t_s = states[-1].copy(), float(times_s[-1])
        if self._igrf:
            s = TRUTH_STATE
            b_eci = fields_eci_t(
                times_s,
                np.ascontiguousarray(states[:, s.r_eci_m : s.r_eci_m + 3]),
                self._gmst0_rad,
                self._earth_rate,
                self.scenario.field.degree,
                self._planes,
            )
            return states, b_eci, in_body(states, b_eci)
        b_eci, b_b = fields_eci_and_body(
            states, times_s, self._k, self._tilted, self._gmst0_rad, self._b0_t, R_GEOMAG_REF_M
        )
        return states, b_eci, b_b
