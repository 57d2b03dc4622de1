"""Attitude dynamics of MODEL.md: torques, Euler's equations and Poisson's kinematics.

Everything here is a pure function of arrays. The truth integrator at the end
advances the full state ``x = [r_eci (m), v_eci (m/s), q_orb2b, ω_b (rad/s)]``
with fixed-step RK4, renormalising the quaternion after every step.
"""

from __future__ import annotations

import numpy as np

from hil.jit import inline, jit
from hil.offsets import offsets, slices
from hil.physics.ephemeris import hermite_into
from hil.physics.orbit import dcm_eci2orb, gravity_accel_eci, omega_orb_eci_orb
from hil.physics.quaternion import dcm_orb2b

# The true state the dynamics propagate: position and velocity in ECI, the attitude
# quaternion ORB → body and the body rate.
TRUTH_STATE, N_TRUTH_STATE = offsets("TruthState", r_eci_m=3, v_eci_m_s=3, q_orb2b=4, omega_b_rad_s=3)
TRUTH_SLICES = slices(TRUTH_STATE)


@jit
def gravity_gradient_torque(
    dcm_orb2b_: np.ndarray, inertia_kg_m2: np.ndarray, n2_rad2_s2: float
) -> np.ndarray:
    """M_grav = 3 n² (e_b × I e_b), e_b the local vertical (ORB z) in body axes, N·m.

    ``n2`` is μ/r³; MODEL.md's circular approximation uses ω0².
    """
    e_b = dcm_orb2b_[:, 2].copy()
    return 3.0 * n2_rad2_s2 * np.cross(e_b, inertia_kg_m2 @ e_b)


@jit
def exponential_density_kg_m3(
    altitude_m: float, rho0_kg_m3: float, h0_m: float, scale_height_m: float
) -> float:
    """Exponential atmosphere ρ = ρ0 exp(−(h − h0) / H)."""
    return rho0_kg_m3 * np.exp(-(altitude_m - h0_m) / scale_height_m)


@jit
def aero_torque(
    dcm_orb2b_: np.ndarray,
    v_orb_m_s: np.ndarray,
    rho_kg_m3: float,
    cd_area_m2: float,
    r_cp_b_m: np.ndarray,
) -> np.ndarray:
    """M_aero = −½ ρ C_D S v² (r_a × e_v), e_v the velocity direction in body axes, N·m.

    The drag force −½ρC_D S v² e_v acts at the centre of pressure r_a.
    """
    v2 = np.sum(v_orb_m_s * v_orb_m_s)
    e_v = dcm_orb2b_ @ v_orb_m_s / np.sqrt(v2)
    return -0.5 * rho_kg_m3 * cd_area_m2 * v2 * np.cross(r_cp_b_m, e_v)


@jit
def euler_omega_dot(
    omega_b_rad_s: np.ndarray,
    inertia_kg_m2: np.ndarray,
    inertia_inv: np.ndarray,
    torque_b_nm: np.ndarray,
) -> np.ndarray:
    """Euler's equations dω_B/dt = I⁻¹ (M_ext − ω_B × I ω_B), rad/s²."""
    return inertia_inv @ (torque_b_nm - np.cross(omega_b_rad_s, inertia_kg_m2 @ omega_b_rad_s))


@jit
def quat_dot(q_orb2b: np.ndarray, omega_rel_b_rad_s: np.ndarray) -> np.ndarray:
    """Poisson's equation dQ/dt = ½ Q ⊗ [0, ω_orb].

    ``omega_rel_b`` is the body's rate relative to ORB, in body axes:
    ω_orb = ω_B − A_orb2b ω_ORB/ECI. Vector part: ½ (q0 ω + q × ω).
    """
    q0, q1, q2, q3 = q_orb2b[0], q_orb2b[1], q_orb2b[2], q_orb2b[3]
    wx, wy, wz = omega_rel_b_rad_s[0], omega_rel_b_rad_s[1], omega_rel_b_rad_s[2]
    return 0.5 * np.array(
        [
            -q1 * wx - q2 * wy - q3 * wz,
            q0 * wx + q2 * wz - q3 * wy,
            q0 * wy + q3 * wx - q1 * wz,
            q0 * wz + q1 * wy - q2 * wx,
        ]
    )


@jit
def truth_derivative(
    x: np.ndarray,
    inertia_kg_m2: np.ndarray,
    inertia_inv: np.ndarray,
    mu_m3_s2: float,
    j2: float,
    r_ref_m: float,
    cd_area_m2: float,
    r_cp_b_m: np.ndarray,
    atmosphere: np.ndarray,
    gravity_gradient_on: float,
    orbit_acc_eci: np.ndarray,
) -> np.ndarray:
    """dx/dt of the full truth state ``[r_eci, v_eci, q_orb2b, ω_b]`` (13 elements).
    ``orbit_acc_eci``: the orbit's acceleration when r, v come from an ephemeris (SGP4's,
    hil.physics.ephemeris); NaN: two-body gravity (and J2) at r.

    ``atmosphere = [ρ0 (kg/m³), h0 (m), H (m), R_body (m)]`` for the exponential model;
    ``cd_area_m2 = 0`` switches the aerodynamic torque off, ``gravity_gradient_on = 0`` the
    gravity-gradient torque.
    The ORB frame's rate and the gravity gradient use the actual r and v, not the
    circular approximation the filter makes.
    """
    s = TRUTH_STATE
    r = x[s.r_eci_m : s.r_eci_m + 3]
    v = x[s.v_eci_m_s : s.v_eci_m_s + 3]
    q = x[s.q_orb2b : s.q_orb2b + 4]
    w = x[s.omega_b_rad_s : s.omega_b_rad_s + 3]
    acc = gravity_accel_eci(r, mu_m3_s2, j2, r_ref_m) if np.isnan(orbit_acc_eci[0]) else orbit_acc_eci
    a_in2orb = dcm_eci2orb(r, v)
    a_orb2b = dcm_orb2b(q)
    r_norm = np.sqrt(np.sum(r * r))
    rho = exponential_density_kg_m3(r_norm - atmosphere[3], atmosphere[0], atmosphere[1], atmosphere[2])
    n2 = mu_m3_s2 / r_norm**3
    torque = gravity_gradient_on * gravity_gradient_torque(a_orb2b, inertia_kg_m2, n2) + aero_torque(
        a_orb2b, a_in2orb @ v, rho, cd_area_m2, r_cp_b_m
    )
    w_rel = w - a_orb2b @ omega_orb_eci_orb(r, v, acc)
    out = np.empty(N_TRUTH_STATE)
    out[s.r_eci_m : s.r_eci_m + 3] = v
    out[s.v_eci_m_s : s.v_eci_m_s + 3] = acc
    out[s.q_orb2b : s.q_orb2b + 4] = quat_dot(q, w_rel)
    out[s.omega_b_rad_s : s.omega_b_rad_s + 3] = euler_omega_dot(w, inertia_kg_m2, inertia_inv, torque)
    return out


@inline
def _on_ephemeris(y: np.ndarray, t_s: float, ephemeris: tuple) -> np.ndarray:
    """With an ephemeris (rows in its tables), ``y``'s r, v set from it at ``t_s`` and its
    acceleration returned; without one, NaN (gravity from r)."""
    t0_s, step_s, r_tab, v_tab, a_tab = ephemeris
    if r_tab.shape[0] == 0:
        return np.full(3, np.nan)
    s = TRUTH_STATE
    a = np.empty(3)
    hermite_into(
        t_s,
        t0_s,
        step_s,
        r_tab,
        v_tab,
        a_tab,
        y[s.r_eci_m : s.r_eci_m + 3],
        y[s.v_eci_m_s : s.v_eci_m_s + 3],
        a,
    )
    return a


NO_EPHEMERIS = (0.0, 1.0, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))


@jit
def propagate_truth(
    x: np.ndarray,
    t_s: float,
    duration_s: float,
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
    """Advance the truth state at mission time ``t_s`` by ``duration_s`` with RK4 steps of
    at most ``max_step_s``.

    Equal steps cover the interval exactly, so sample times need not be multiples of
    the step. The quaternion is renormalised after each step (its sign is kept). With an
    ``ephemeris`` (t0_s, step_s, r, v, a tables: a TLE's SGP4 orbit) r and v are not
    integrated but taken from it at each stage's time, and the attitude follows them;
    :data:`NO_EPHEMERIS`: the orbit is integrated (two-body, J2).
    """
    if duration_s <= 0.0:
        return x.copy()
    n_steps = int(np.ceil(duration_s / max_step_s - 1e-9))
    h = duration_s / n_steps
    y = x.copy()
    args = (
        inertia_kg_m2,
        inertia_inv,
        mu_m3_s2,
        j2,
        r_ref_m,
        cd_area_m2,
        r_cp_b_m,
        atmosphere,
        gravity_gradient_on,
    )
    for i in range(n_steps):
        t = t_s + i * h
        acc = _on_ephemeris(y, t, ephemeris)
        k1 = truth_derivative(y, *args, acc)
        y2 = y + 0.5 * h * k1
        acc = _on_ephemeris(y2, t + 0.5 * h, ephemeris)
        k2 = truth_derivative(y2, *args, acc)
        y3 = y + 0.5 * h * k2
        _on_ephemeris(y3, t + 0.5 * h, ephemeris)
        k3 = truth_derivative(y3, *args, acc)
        y4 = y + h * k3
        acc = _on_ephemeris(y4, t + h, ephemeris)
        k4 = truth_derivative(y4, *args, acc)
        y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        _on_ephemeris(y, t + h, ephemeris)
        qs = TRUTH_STATE.q_orb2b
        y[qs : qs + 4] = y[qs : qs + 4] / np.sqrt(np.sum(y[qs : qs + 4] * y[qs : qs + 4]))
    return y
