"""What the filter's model needs of the world at a time: the orbit's rate and velocity, the air
density and the geomagnetic field in the orbital frame (layout: estimator.layout.ENV)."""

from __future__ import annotations

import numpy as np

from estimator.algebra import mv3
from estimator.layout import AERO, ENV, FIELD, N_ENV, ORBIT
from hil.jit import inline, jit
from hil.physics.geomag import dipole_field, tilted_dipole_eci
from hil.physics.orbit import dcm_eci2orb


@inline
def environment_into(
    t_s: float, orbit: np.ndarray, pf2eci: np.ndarray, aero: np.ndarray, field: np.ndarray, out: np.ndarray
) -> None:
    """What the filter's model needs of the world at ``t_s``, into ``out`` (:data:`ENV`), from
    the two-body orbit (Newton on Kepler's equation). With ``orbit[ORBIT.circular] = 1`` the
    rate, n² and v take MODEL.md's circular values.
    """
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
        out[w], out[w + 1], out[w + 2] = 0.0, hn / (rn * rn), 0.0
        out[ENV.n2] = mu / (rn * rn * rn)
        out[vo], out[vo + 1], out[vo + 2] = mv3(a_in2orb, v[0], v[1], v[2])
        alt = rn - orbit[ORBIT.r_earth_m]
    out[ENV.rho_kg_m3] = aero[AERO.rho0_kg_m3] * np.exp(-(alt - aero[AERO.h0_m]) / aero[AERO.scale_height_m])
    k_eci = field[FIELD.k : FIELD.k + 3]
    if field[FIELD.tilted] != 0.0:
        k_eci = tilted_dipole_eci(k_eci, t_s, field[FIELD.gmst0_rad])
    b = dipole_field(r, k_eci, field[FIELD.b0_t], field[FIELD.r_ref_m])
    b0, b1, b2 = mv3(a_in2orb, b[0], b[1], b[2])
    out[ENV.b_orb_ut], out[ENV.b_orb_ut + 1], out[ENV.b_orb_ut + 2] = b0 * 1e6, b1 * 1e6, b2 * 1e6


@jit
def environment(
    t_s: float, orbit: np.ndarray, pf2eci: np.ndarray, aero: np.ndarray, field: np.ndarray
) -> np.ndarray:
    out = np.empty(N_ENV)
    environment_into(t_s, orbit, pf2eci, aero, field, out)
    return out
