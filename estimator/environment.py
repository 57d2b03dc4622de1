"""What the filter's model needs of the world at a time: the orbit's rate and velocity, the air
density and the geomagnetic field in the orbital frame (layout: estimator.layout.ENV).

The orbit is Kepler's (the study's) or a TLE's, tabulated by SGP4 and interpolated
(hil.physics.ephemeris); its inertial frame is then TEME, which the Earth turns in by GMST.
The field is a dipole or the IGRF (hil.physics.igrf) in the Earth-fixed frame."""

from __future__ import annotations

import numpy as np

from estimator.algebra import mv3
from estimator.layout import AERO, ENV, FIELD, N_ENV, ORBIT, ORBIT_TABLE
from hil.jit import inline, jit
from hil.physics.ephemeris import hermite_into
from hil.physics.geomag import dipole_field, tilted_dipole_eci
from hil.physics.igrf import field_eci_t
from hil.physics.orbit import dcm_eci2orb


@inline
def _kepler_rv_into(t_s: float, orbit: np.ndarray, pf2eci: np.ndarray, out: np.ndarray) -> None:
    """r, v (ECI) of the two-body orbit at ``t_s`` into ``out`` (Newton on Kepler's equation)."""
    a, e, n, m0 = orbit[ORBIT.a_m], orbit[ORBIT.e], orbit[ORBIT.n_rad_s], orbit[ORBIT.m0_rad]
    m = m0 + n * t_s
    ea = m + e * np.sin(m)
    for _ in range(20):
        step = (ea - e * np.sin(ea) - m) / (1.0 - e * np.cos(ea))
        ea -= step
        if abs(step) < 1e-10:  # Newton converges quadratically: what is left is below 1e-19
            break
    ce, se = np.cos(ea), np.sin(ea)
    s = np.sqrt(1.0 - e * e)
    edot = n / (1.0 - e * ce)
    px, py = a * (ce - e), a * s * se
    vx, vy = -a * se * edot, a * s * ce * edot
    for i in range(3):
        out[ENV.r_eci_m + i] = pf2eci[i, 0] * px + pf2eci[i, 1] * py
        out[ENV.v_eci_m_s + i] = pf2eci[i, 0] * vx + pf2eci[i, 1] * vy


@inline
def _tabled_rv_into(t_s: float, orbit: np.ndarray, table: np.ndarray, out: np.ndarray) -> float:
    """r, v (TEME) at ``t_s`` into ``out`` from the SGP4 table, and the ORB frame's out-of-plane
    rate r (a·ŷ)/|h| (NaN outside the table)."""
    acc = np.empty(3)
    r = out[ENV.r_eci_m : ENV.r_eci_m + 3]
    v = out[ENV.v_eci_m_s : ENV.v_eci_m_s + 3]
    t = ORBIT_TABLE
    inside = hermite_into(
        t_s,
        orbit[ORBIT.table_t0_s],
        orbit[ORBIT.table_step_s],
        table[:, t.r_m : t.r_m + 3],
        table[:, t.v_m_s : t.v_m_s + 3],
        table[:, t.a_m_s2 : t.a_m_s2 + 3],
        r,
        v,
        acc,
    )
    if not inside:
        return np.nan
    h0, h1, h2 = r[1] * v[2] - r[2] * v[1], r[2] * v[0] - r[0] * v[2], r[0] * v[1] - r[1] * v[0]
    hn2 = h0 * h0 + h1 * h1 + h2 * h2
    rn = np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    return rn * (acc[0] * h0 + acc[1] * h1 + acc[2] * h2) / hn2


@inline
def environment_into(
    t_s: float,
    orbit: np.ndarray,
    pf2eci: np.ndarray,
    aero: np.ndarray,
    field: np.ndarray,
    table: np.ndarray,
    igrf: np.ndarray,
    out: np.ndarray,
) -> None:
    """What the filter's model needs of the world at ``t_s``, into ``out`` (:data:`ENV`), from
    the two-body orbit or the SGP4 table. With ``orbit[ORBIT.circular] = 1`` the rate, n² and
    v take MODEL.md's circular values.
    """
    tabled = orbit[ORBIT.tabled] != 0.0
    omega_z = 0.0
    if tabled:
        omega_z = _tabled_rv_into(t_s, orbit, table, out)
    else:
        _kepler_rv_into(t_s, orbit, pf2eci, out)
    n = orbit[ORBIT.n_rad_s]
    a = orbit[ORBIT.a_m]
    r = out[ENV.r_eci_m : ENV.r_eci_m + 3]
    v = out[ENV.v_eci_m_s : ENV.v_eci_m_s + 3]
    r0, r1, r2 = r[0], r[1], r[2]
    rn = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    h0, h1, h2 = r1 * v[2] - r2 * v[1], r2 * v[0] - r0 * v[2], r0 * v[1] - r1 * v[0]
    hn = np.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
    a_in2orb = dcm_eci2orb(r, v)
    mu = orbit[ORBIT.mu_m3_s2]
    if orbit[ORBIT.circular] != 0.0:
        w, vo = ENV.omega_orb, ENV.v_orb
        out[w], out[w + 1], out[w + 2] = 0.0, n, 0.0
        out[ENV.n2] = n * n
        out[vo], out[vo + 1], out[vo + 2] = np.sqrt(mu / a), 0.0, 0.0
        alt = a - orbit[ORBIT.r_earth_m]
    else:
        w, vo = ENV.omega_orb, ENV.v_orb
        out[w], out[w + 1], out[w + 2] = 0.0, hn / (rn * rn), omega_z
        out[ENV.n2] = mu / (rn * rn * rn)
        out[vo], out[vo + 1], out[vo + 2] = mv3(a_in2orb, v[0], v[1], v[2])
        alt = rn - orbit[ORBIT.r_earth_m]
    out[ENV.rho_kg_m3] = aero[AERO.rho0_kg_m3] * np.exp(-(alt - aero[AERO.h0_m]) / aero[AERO.scale_height_m])
    if field[FIELD.igrf] != 0.0:
        b0, b1, b2 = field_eci_t(
            t_s, r, field[FIELD.gmst0_rad], field[FIELD.earth_rate_rad_s], int(field[FIELD.degree]), igrf
        )
    else:
        k_eci = field[FIELD.k : FIELD.k + 3]
        if field[FIELD.tilted] != 0.0:
            k_eci = tilted_dipole_eci(k_eci, t_s, field[FIELD.gmst0_rad])
        b = dipole_field(r, k_eci, field[FIELD.b0_t], field[FIELD.r_ref_m])
        b0, b1, b2 = b[0], b[1], b[2]
    b0, b1, b2 = mv3(a_in2orb, b0, b1, b2)
    out[ENV.b_orb_ut], out[ENV.b_orb_ut + 1], out[ENV.b_orb_ut + 2] = b0 * 1e6, b1 * 1e6, b2 * 1e6


@jit
def environment(
    t_s: float,
    orbit: np.ndarray,
    pf2eci: np.ndarray,
    aero: np.ndarray,
    field: np.ndarray,
    table: np.ndarray,
    igrf: np.ndarray,
) -> np.ndarray:
    out = np.empty(N_ENV)
    environment_into(t_s, orbit, pf2eci, aero, field, table, igrf, out)
    return out
