"""The extended Kalman filter of MODEL.md, as compiled pure functions.

State ``x = [q1, q2, q3, ωx, ωy, ωz]``: the vector part of the attitude quaternion
and the body rate ω_B (rad/s), as in the study; a filter for real boards appends the gyro
bias b_g and the magnetometer's hard-iron residual b_m (estimator.layout.StateLayout), both
random walks: they leave the dynamics alone (identity blocks in Φ) and enter one sensor's
model each (an identity block in H), so the step works on those blocks, not on a dense n×n. The quaternion is held relative
to a *reference attitude* ``q_ref``: the attitude is ``q = q_ref ⊗ [q0, q1, q2, q3]``
with ``q0 = sqrt(1 − |qv|²)``. With ``q_ref`` the identity this is exactly the
study's filter; the service moves ``q_ref`` onto the estimate after every update
(:func:`reset_reference`), so the vector part stays near zero and the filter never
meets the ``q0 → 0`` singularity of the study's parametrisation, whatever the
attitude (180° from the orbital frame included). Kinematics keep their form under
a constant ``q_ref`` because body rates multiply on the right: dq_rel/dt = ½ q_rel ⊗ ω.

Everything here is compiled by numba (hil.jit); the model travels as one bundle of arrays,
estimator.layout.ModelArrays, built once by estimator.model. Each piece comes twice over one body: an
``*_into`` form that writes into buffers it is given (numba heap-allocates every array,
and at 6×6 the allocations cost more than the arithmetic), which :func:`ekf_step_into`
chains without allocating, and a pure form that returns fresh arrays, for readers,
tests and the reference comparisons.
"""

from __future__ import annotations

import numpy as np

from estimator.algebra import (
    matmul66_into,
    matmul66_t_into,
    matmul_into,
    matmul_t_into,
    mv3,
    rot_t3,
    rot_t_jacobian_into,
    scalar_part,
    symmetrize,
)
from estimator.environment import environment_into
from estimator.layout import (
    AERO,
    ENV,
    MEAS,
    VEC_ENV_END,
    VEC_ENV_MID,
    VEC_MEAS,
    ModelArrays,
    Workspace,
    new_workspace,
)
from estimator.measurement import gyro_model_into, mag_model_into, update_into
from hil.jit import inline, jit
from hil.physics.quaternion import dcm_orb2b_into, quat_mul4
from hil.physics.sensors import gyro_drift_rad_s

# The scratch of one filter step (Workspace): ``mats`` (9, n, n), ``dyn`` (5, 6, 6), ``vecs``.
# dyn[0] F·h   dyn[1] one RK4 step's transition   dyn[2] product scratch   dyn[3] F's blocks
# dyn[4] Φ of the study's states
# mats[2] product scratch   mats[3] 3×3 blocks: Jacobians, G
# mats[5] H (rows 0-2), S, S⁻¹ (rows 3-5)   mats[6] P Hᵀ (cols 0-2), K (cols 3-5)
# mats[7] I − K H, or (I − K H) P   mats[8] c_ref (rows, cols 0-2)
# vecs: rows VEC_ENV_MID, VEC_ENV_END (the environment at the midpoint and at the sample
# time) and VEC_MEAS (h(x), ν and the gyro drift at MEAS's offsets), estimator.layout.


# ----------------------------------------------------------------------------- dynamics


@jit
def _dynamics6(
    y, c_ref: np.ndarray, env: np.ndarray, inertia: np.ndarray, inertia_inv: np.ndarray, aero: np.ndarray
):
    """f(x) on a 6-tuple: [vector part of ½ q ⊗ [0, ω_orb] ; I⁻¹(M_ext − ω × Iω)], MODEL.md's
    filter model. ``c_ref = A_orb2b(q_ref)``: ORB vectors enter as ``R(q_rel)ᵀ c_ref v_orb``."""
    a0, a1, a2, w0, w1, w2 = y
    q0 = np.sqrt(max(1e-12, 1.0 - (a0 * a0 + a1 * a1 + a2 * a2)))
    # ω_orb = ω_B − A_orb2b ω_ORB/ECI
    u0, u1, u2 = mv3(c_ref, env[ENV.omega_orb], env[ENV.omega_orb + 1], env[ENV.omega_orb + 2])
    r0, r1, r2 = rot_t3(a0, a1, a2, q0, u0, u1, u2)
    o0, o1, o2 = w0 - r0, w1 - r1, w2 - r2
    # Gravity gradient: 3 n² e × I e, e the local vertical in body axes.
    e0, e1, e2 = rot_t3(a0, a1, a2, q0, c_ref[0, 2], c_ref[1, 2], c_ref[2, 2])
    ie0, ie1, ie2 = mv3(inertia, e0, e1, e2)
    g = aero[AERO.gravity_gradient] * 3.0 * env[ENV.n2]
    t0 = g * (e1 * ie2 - e2 * ie1)
    t1 = g * (e2 * ie0 - e0 * ie2)
    t2 = g * (e0 * ie1 - e1 * ie0)
    v2 = (
        env[ENV.v_orb] * env[ENV.v_orb]
        + env[ENV.v_orb + 1] * env[ENV.v_orb + 1]
        + env[ENV.v_orb + 2] * env[ENV.v_orb + 2]
    )
    if aero[AERO.cd_area_m2] > 0.0 and v2 > 0.0:  # drag −½ρC_D S v² e_v at the centre of pressure r_a
        vn = np.sqrt(v2)
        s0, s1, s2 = mv3(c_ref, env[ENV.v_orb] / vn, env[ENV.v_orb + 1] / vn, env[ENV.v_orb + 2] / vn)
        ev0, ev1, ev2 = rot_t3(a0, a1, a2, q0, s0, s1, s2)
        k = -0.5 * env[ENV.rho_kg_m3] * aero[AERO.cd_area_m2] * v2
        t0 += k * (aero[AERO.r_cp_b_m + 1] * ev2 - aero[AERO.r_cp_b_m + 2] * ev1)
        t1 += k * (aero[AERO.r_cp_b_m + 2] * ev0 - aero[AERO.r_cp_b_m] * ev2)
        t2 += k * (aero[AERO.r_cp_b_m] * ev1 - aero[AERO.r_cp_b_m + 1] * ev0)
    iw0, iw1, iw2 = mv3(inertia, w0, w1, w2)
    d0, d1, d2 = mv3(
        inertia_inv, t0 - (w1 * iw2 - w2 * iw1), t1 - (w2 * iw0 - w0 * iw2), t2 - (w0 * iw1 - w1 * iw0)
    )
    return (
        0.5 * (q0 * o0 + a1 * o2 - a2 * o1),
        0.5 * (q0 * o1 + a2 * o0 - a0 * o2),
        0.5 * (q0 * o2 + a0 * o1 - a1 * o0),
        d0,
        d1,
        d2,
    )


@inline
def _tuple6(x: np.ndarray):
    return (x[0], x[1], x[2], x[3], x[4], x[5])


@inline
def _axpy6(y, a: float, k):
    """y + a k on 6-tuples."""
    return (
        y[0] + a * k[0],
        y[1] + a * k[1],
        y[2] + a * k[2],
        y[3] + a * k[3],
        y[4] + a * k[4],
        y[5] + a * k[5],
    )


@jit
def dynamics(x, c_ref, env, inertia, inertia_inv, aero) -> np.ndarray:
    """f(x) as an array (see :func:`_dynamics6`)."""
    out = np.empty(6)
    out[0], out[1], out[2], out[3], out[4], out[5] = _dynamics6(
        _tuple6(x), c_ref, env, inertia, inertia_inv, aero
    )
    return out


@jit
def _cross_columns_minus_skew(e0: float, e1: float, e2: float, m: np.ndarray, out: np.ndarray) -> None:
    """out = [e ×] M − [(M e) ×], 3×3: the derivative of e × M e in e."""
    for c in range(3):
        m0, m1, m2 = m[0, c], m[1, c], m[2, c]
        out[0, c] = e1 * m2 - e2 * m1
        out[1, c] = e2 * m0 - e0 * m2
        out[2, c] = e0 * m1 - e1 * m0
    me0, me1, me2 = mv3(m, e0, e1, e2)
    out[0, 1] += me2
    out[0, 2] -= me1
    out[1, 0] -= me2
    out[1, 2] += me0
    out[2, 0] += me1
    out[2, 1] -= me0


@inline
def _dynamics_jacobian_into(
    y, c_ref, env, inertia, inertia_inv, aero, jac: np.ndarray, scratch: np.ndarray
) -> None:
    """F = ∂f/∂x, analytic, 6×6, into ``jac`` (``scratch``: a 6×6 it may overwrite):

    ∂q̇/∂qv = ½(−ω_orb qvᵀ/q0 − [ω_orb ×] − (q0 I + [qv ×]) J(u)),  ∂q̇/∂ω = ½(q0 I + [qv ×]),
    ∂ω̇/∂qv = I⁻¹(3n² ([e ×] I − [Ie ×]) J(e_ref) + k_a [r_a ×] J(v_ref)),
    ∂ω̇/∂ω = −I⁻¹([ω ×] I − [Iω ×]),

    J(v) = ∂(R(q)ᵀ v)/∂qv (:func:`rot_t_jacobian`), u the ORB rate, e_ref the vertical and
    v_ref the velocity direction, all in reference-body axes.
    """
    a0, a1, a2, w0, w1, w2 = y
    a = (a0, a1, a2)
    q0 = np.sqrt(max(1e-12, 1.0 - (a0 * a0 + a1 * a1 + a2 * a2)))
    jj = scratch[0:3, 0:3]  # J(·)
    dt = scratch[0:3, 3:6]  # torque sensitivity to the attitude, body axes
    dd = scratch[3:6, 0:3]  # [e ×] I − [Ie ×], then [ω ×] I − [Iω ×]
    u0, u1, u2 = mv3(c_ref, env[ENV.omega_orb], env[ENV.omega_orb + 1], env[ENV.omega_orb + 2])
    r0, r1, r2 = rot_t3(a0, a1, a2, q0, u0, u1, u2)
    o = (w0 - r0, w1 - r1, w2 - r2)
    rot_t_jacobian_into(a0, a1, a2, q0, u0, u1, u2, jj)
    for j in range(3):
        j0, j1, j2 = jj[0, j], jj[1, j], jj[2, j]  # column j of (q0 I + [qv ×]) J(u):
        l0 = q0 * j0 + a1 * j2 - a2 * j1
        l1 = q0 * j1 + a2 * j0 - a0 * j2
        l2 = q0 * j2 + a0 * j1 - a1 * j0
        aj = a[j] / q0
        jac[0, j] = 0.5 * (-o[0] * aj - l0)
        jac[1, j] = 0.5 * (-o[1] * aj - l1)
        jac[2, j] = 0.5 * (-o[2] * aj - l2)
        jac[j, 3] = jac[j, 4] = jac[j, 5] = 0.0
    jac[0, 1] += 0.5 * o[2]  # − ½ [ω_orb ×]
    jac[0, 2] -= 0.5 * o[1]
    jac[1, 0] -= 0.5 * o[2]
    jac[1, 2] += 0.5 * o[0]
    jac[2, 0] += 0.5 * o[1]
    jac[2, 1] -= 0.5 * o[0]
    for i in range(3):
        jac[i, 3 + i] = 0.5 * q0
    jac[0, 4], jac[0, 5] = -0.5 * a2, 0.5 * a1
    jac[1, 3], jac[1, 5] = 0.5 * a2, -0.5 * a0
    jac[2, 3], jac[2, 4] = -0.5 * a1, 0.5 * a0
    dt[:, :] = 0.0
    g = aero[AERO.gravity_gradient] * 3.0 * env[ENV.n2]
    if g != 0.0:
        e0, e1, e2 = rot_t3(a0, a1, a2, q0, c_ref[0, 2], c_ref[1, 2], c_ref[2, 2])
        _cross_columns_minus_skew(e0, e1, e2, inertia, dd)
        rot_t_jacobian_into(a0, a1, a2, q0, c_ref[0, 2], c_ref[1, 2], c_ref[2, 2], jj)
        for i in range(3):
            for j in range(3):
                dt[i, j] = g * (dd[i, 0] * jj[0, j] + dd[i, 1] * jj[1, j] + dd[i, 2] * jj[2, j])
    v2 = (
        env[ENV.v_orb] * env[ENV.v_orb]
        + env[ENV.v_orb + 1] * env[ENV.v_orb + 1]
        + env[ENV.v_orb + 2] * env[ENV.v_orb + 2]
    )
    if aero[AERO.cd_area_m2] > 0.0 and v2 > 0.0:
        vn = np.sqrt(v2)
        s0, s1, s2 = mv3(c_ref, env[ENV.v_orb] / vn, env[ENV.v_orb + 1] / vn, env[ENV.v_orb + 2] / vn)
        rot_t_jacobian_into(a0, a1, a2, q0, s0, s1, s2, jj)
        k = -0.5 * env[ENV.rho_kg_m3] * aero[AERO.cd_area_m2] * v2
        ra0, ra1, ra2 = aero[AERO.r_cp_b_m], aero[AERO.r_cp_b_m + 1], aero[AERO.r_cp_b_m + 2]
        for j in range(3):  # k [r_a ×] J(v_ref), column by column
            c0, c1, c2 = jj[0, j], jj[1, j], jj[2, j]
            dt[0, j] += k * (ra1 * c2 - ra2 * c1)
            dt[1, j] += k * (ra2 * c0 - ra0 * c2)
            dt[2, j] += k * (ra0 * c1 - ra1 * c0)
    _cross_columns_minus_skew(w0, w1, w2, inertia, dd)
    for i in range(3):
        for j in range(3):
            acc_q = 0.0
            acc_w = 0.0
            for c in range(3):
                acc_q += inertia_inv[i, c] * dt[c, j]
                acc_w += inertia_inv[i, c] * dd[c, j]
            jac[3 + i, j] = acc_q
            jac[3 + i, 3 + j] = -acc_w


@jit
def dynamics_jacobian(x, c_ref, env, inertia, inertia_inv, aero) -> np.ndarray:
    jac = np.empty((6, 6))
    _dynamics_jacobian_into(_tuple6(x), c_ref, env, inertia, inertia_inv, aero, jac, np.empty((6, 6)))
    return jac


@inline
def propagate_into(x, dt_s, max_step_s, c_ref, env, inertia, inertia_inv, aero, phi, mats) -> None:
    """x ← x(t + dt) = x + ∫f dt by RK4 (steps ≤ max_step_s), and the transition matrix Φ
    into ``phi``: Π (I + F h + (F h)²/2) over the steps, F at each step's midpoint. ``env``
    is held over the interval (it changes at the orbital rate, far slower than a step).
    Only the study's states x[0:6] move; ``mats``: four 6×6 scratch matrices (Workspace.dyn)."""
    phi[:, :] = 0.0
    for i in range(6):
        phi[i, i] = 1.0
    if dt_s <= 0.0:
        return
    n = int(np.ceil(dt_s / max_step_s - 1e-9))
    h = dt_s / n
    fh, step, tmp = mats[0], mats[1], mats[2]
    y = _tuple6(x)
    for k in range(n):
        k1 = _dynamics6(y, c_ref, env, inertia, inertia_inv, aero)
        k2 = _dynamics6(_axpy6(y, 0.5 * h, k1), c_ref, env, inertia, inertia_inv, aero)
        mid = _axpy6(y, 0.5 * h, k2)
        k3 = _dynamics6(mid, c_ref, env, inertia, inertia_inv, aero)
        k4 = _dynamics6(_axpy6(y, h, k3), c_ref, env, inertia, inertia_inv, aero)
        _dynamics_jacobian_into(mid, c_ref, env, inertia, inertia_inv, aero, fh, mats[3])
        for i in range(6):
            for j in range(6):
                fh[i, j] *= h
        matmul66_into(fh, fh, step)
        for i in range(6):
            for j in range(6):
                step[i, j] = 0.5 * step[i, j] + fh[i, j]
            step[i, i] += 1.0
        if k == 0:
            phi[:, :] = step
        else:
            matmul66_into(step, phi, tmp)
            phi[:, :] = tmp
        y = _axpy6(y, h / 6.0, _axpy6(_axpy6(k1, 2.0, k2), 2.0, _axpy6(k3, 0.5, k4)))
    for i in range(6):
        x[i] = y[i]


@jit
def propagate(x, dt_s, max_step_s, c_ref, env, inertia, inertia_inv, aero) -> tuple[np.ndarray, np.ndarray]:
    """The pure form of :func:`propagate_into`: (x(t + dt), Φ of x[0:6])."""
    y, phi = x.copy(), np.empty((6, 6))
    propagate_into(y, dt_s, max_step_s, c_ref, env, inertia, inertia_inv, aero, phi, new_workspace().dyn)
    return y, phi


@inline
def predict_into(
    x, p, dt_s, max_step_s, c_ref, env, inertia, inertia_inv, aero, q_diag_per_s, mats, dyn
) -> None:
    """The time update in place: x⁻ by :func:`propagate_into`, P⁻ = Φ P Φᵀ + Q·dt. The
    augmented states are random walks, Φ = diag(Φ₆, I): P's study block is Φ₆ P Φ₆ᵀ as in the
    study's filter, its cross block Φ₆ P, and the rest only gains Q·dt."""
    phi, tmp = dyn[4], mats[2]
    n = x.shape[0]
    propagate_into(x, dt_s, max_step_s, c_ref, env, inertia, inertia_inv, aero, phi, dyn)
    matmul66_into(phi, p, tmp)
    matmul66_t_into(tmp, phi, p)
    for j in range(6, n):
        for i in range(6):
            acc = 0.0
            for c in range(6):
                acc += phi[i, c] * p[c, j]
            tmp[i, j] = acc
        for i in range(6):
            p[i, j] = p[j, i] = tmp[i, j]
    for i in range(n):
        p[i, i] += q_diag_per_s[i] * max(dt_s, 0.0)
    symmetrize(p)


@jit
def predict(x, p, dt_s, max_step_s, c_ref, env, inertia, inertia_inv, aero, q_diag_per_s):
    y, p_new = x.copy(), p.copy()
    work = new_workspace(x.shape[0])
    predict_into(
        y, p_new, dt_s, max_step_s, c_ref, env, inertia, inertia_inv, aero, q_diag_per_s, work.mats, work.dyn
    )
    return y, p_new


@inline
def attitude4(x: np.ndarray, q_ref: np.ndarray):
    """The full attitude q_ref ⊗ [q0, qv], unit, orbital frame → body, on scalars."""
    q = quat_mul4(q_ref[0], q_ref[1], q_ref[2], q_ref[3], scalar_part(x[0:3]), x[0], x[1], x[2])
    k = 1.0 / np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return q[0] * k, q[1] * k, q[2] * k, q[3] * k


@jit
def attitude(x: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = attitude4(x, q_ref)
    return out


@inline
def reset_reference_into(x: np.ndarray, p: np.ndarray, q_ref: np.ndarray, scratch: np.ndarray) -> None:
    """Fold the vector part into the reference, in place: q_ref ← q_ref ⊗ q_rel, qv ← 0,
    and carry P over.

    The new attitude error is vec(q̂_rel⁻¹ ⊗ q_rel); its Jacobian with respect to the
    old coordinates is G = q̂0 I + x xᵀ / q̂0 − [x ×] (x the folded vector part), so
    P ← diag(G, I) P diag(G, I)ᵀ. Dropping G, as a first-order multiplicative EKF
    may, turns the error ellipsoid a little at every update; with an elongated
    ellipsoid (the attitude about the field is the least known) that makes the
    filter overconfident.
    """
    a0, a1, a2 = x[0], x[1], x[2]
    q0 = scalar_part(x[0:3])
    n = x.shape[0]
    g, gp, gpq = scratch[0:3, 0:3], scratch[0:3, 3:6], scratch[3:6, 0 : n - 3]
    a = (a0, a1, a2)
    for i in range(3):
        for j in range(3):
            g[i, j] = a[i] * a[j] / q0
        g[i, i] += q0
    g[0, 1] += a2  # − [x ×]
    g[0, 2] -= a1
    g[1, 0] -= a2
    g[1, 2] += a0
    g[2, 0] += a1
    g[2, 1] -= a0
    q_ref[0], q_ref[1], q_ref[2], q_ref[3] = attitude4(x, q_ref)
    x[0] = x[1] = x[2] = 0.0
    # diag(G, I) P diag(G, I)ᵀ by blocks: [[G Pqq Gᵀ, G Pq·], [(G Pq·)ᵀ, P··]], · every other state.
    matmul_into(g, p[0:3, 0:3], gp)
    matmul_into(g, p[0:3, 3:n], gpq)
    matmul_t_into(gp, g, p[0:3, 0:3])
    for i in range(3):
        for j in range(n - 3):
            p[i, 3 + j] = gpq[i, j]
            p[3 + j, i] = gpq[i, j]
    symmetrize(p)


@jit
def reset_reference(x, p, q_ref) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x_new, p_new, q_new = x.copy(), p.copy(), q_ref.copy()
    n = x.shape[0]
    reset_reference_into(x_new, p_new, q_new, np.empty((n, n)))
    return x_new, p_new, q_new


@inline
def ekf_step_into(
    x: np.ndarray,
    p: np.ndarray,
    q_ref: np.ndarray,
    t_from_s: float,
    t_to_s: float,
    is_mag: bool,
    z: np.ndarray,
    temp_gyro_degc: float,
    model: ModelArrays,
    gate_nis: float,
    work: Workspace,
) -> tuple[float, float]:
    """One whole filter step, in place on x, P and q_ref, as the service, replay and the
    tuner run it: predict from ``t_from_s`` to the frame's sample time ``t_to_s`` (the
    environment held at the midpoint), update with the frame's three rows, fold the
    attitude into the reference. Returns NIS νᵀS⁻¹ν and log det S; ν is left in
    ``work.vecs[VEC_MEAS]`` (at ``MEAS.nu``). A measurement with NIS beyond ``gate_nis`` is not used (the step
    only predicts).
    """
    m = model
    mats, vecs = work.mats, work.vecs
    dt = t_to_s - t_from_s
    meas = vecs[VEC_MEAS]
    env, hx, nu = vecs[VEC_ENV_MID], meas[MEAS.hx : MEAS.hx + 3], meas[MEAS.nu : MEAS.nu + 3]
    environment_into(t_from_s + 0.5 * dt, m.orbit, m.pf2eci, m.aero, m.field, m.orbit_table, m.igrf, env)
    c_ref = mats[8][0:3, 0:3]
    dcm_orb2b_into(q_ref, c_ref)
    predict_into(
        x, p, dt, m.max_step_s, c_ref, env, m.inertia, m.inertia_inv, m.aero, m.q_diag_per_s, mats, work.dyn
    )
    jac = mats[5][0:3, :]
    if is_mag:
        env_end = vecs[VEC_ENV_END]
        if dt > 0.0:
            environment_into(t_to_s, m.orbit, m.pf2eci, m.aero, m.field, m.orbit_table, m.igrf, env_end)
        else:
            env_end[:] = env
        b_orb_ut = env_end[ENV.b_orb_ut : ENV.b_orb_ut + 3]
        mag_model_into(x, c_ref, b_orb_ut, m.mag_m_inv, m.mag_x0_ut, m.mag_offset_at, hx, jac, mats[3])
        nis, det = update_into(x, p, z, hx, jac, m.r_mag, nu, mats, gate_nis)
    else:
        drift = gyro_drift_rad_s(temp_gyro_degc, m.gyro_alpha, m.gyro_ref_temp_degc)
        gyro_model_into(x, m.gyro_a_inv, drift, m.gyro_bias_at, hx, jac)
        nis, det = update_into(x, p, z, hx, jac, m.r_gyro, nu, mats, gate_nis)
    reset_reference_into(x, p, q_ref, mats[3])
    return nis, np.log(det)


@jit
def ekf_step(x, p, q_ref, t_from_s, t_to_s, is_mag, z, temp_gyro_degc, model, gate_nis=np.inf):
    """The pure form of :func:`ekf_step_into`: returns x, P, q_ref, ν, NIS and log det S.
    ``model``: a ModelArrays, or the plain tuple of its fields, which numba types faster
    (estimator.engine.run_block)."""
    x, p, q_ref = x.copy(), p.copy(), q_ref.copy()
    work = new_workspace(x.shape[0])
    m = ModelArrays(*model)
    nis, logdet = ekf_step_into(x, p, q_ref, t_from_s, t_to_s, is_mag, z, temp_gyro_degc, m, gate_nis, work)
    return x, p, q_ref, work.vecs[VEC_MEAS][MEAS.nu : MEAS.nu + 3].copy(), nis, logdet
