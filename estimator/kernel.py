"""The extended Kalman filter of MODEL.md, as compiled pure functions.

State ``x = [q1, q2, q3, ωx, ωy, ωz]``: the vector part of the attitude quaternion
and the body rate ω_B (rad/s), as in the study. The quaternion is held relative
to a *reference attitude* ``q_ref``: the attitude is ``q = q_ref ⊗ [q0, q1, q2, q3]``
with ``q0 = sqrt(1 − |qv|²)``. With ``q_ref`` the identity this is exactly the
study's filter; the service moves ``q_ref`` onto the estimate after every update
(:func:`reset_reference`), so the vector part stays near zero and the filter never
meets the ``q0 → 0`` singularity of the study's parametrisation, whatever the
attitude (180° from the orbital frame included). Kinematics keep their form under
a constant ``q_ref`` because body rates multiply on the right: dq_rel/dt = ½ q_rel ⊗ ω.

Everything here is a pure function of arrays, compiled by numba (hil._jit). The
model parameters travel as a few flat arrays, built once by estimator.model.
"""

from __future__ import annotations

import numpy as np

from hil._jit import jit
from hil.geomag import dipole_field, tilted_dipole_eci
from hil.orbit import dcm_eci2orb
from hil.quaternion import dcm_orb2b, quat_mul
from hil.sensors import gyro_drift_rad_s

# Layout of the flat parameter arrays (see estimator.model.FilterModel).
# orbit: a, e, n, M0, mu, circular(0/1), R_e ; plus pf2eci (3×3)
# aero:  cd_area, rho0, h0, H, r_cp x, y, z, gravity_gradient_on
# field: b0_t, kx, ky, kz, tilted(0/1), gmst0_rad, r_ref


# Small dense products written as loops: numba hands `@` on 2-D arrays to BLAS, whose
# call overhead dwarfs a 6×6 product. These keep the whole step in registers and cache.


@jit
def mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b for small matrices."""
    n, k = a.shape
    m = b.shape[1]
    out = np.zeros((n, m))
    for i in range(n):
        for c in range(k):
            aic = a[i, c]
            if aic != 0.0:
                for j in range(m):
                    out[i, j] += aic * b[c, j]
    return out


@jit
def mmt(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b.T for small matrices."""
    n, k = a.shape
    m = b.shape[0]
    out = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for c in range(k):
                acc += a[i, c] * b[j, c]
            out[i, j] = acc
    return out


@jit
def mv(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """a @ v for a small matrix and vector."""
    n, k = a.shape
    out = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for c in range(k):
            acc += a[i, c] * v[c]
        out[i] = acc
    return out


@jit
def dot(a: np.ndarray, b: np.ndarray) -> float:
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


@jit
def inv3(s: np.ndarray) -> tuple[np.ndarray, float]:
    """Inverse and determinant of a 3×3 matrix by its adjugate."""
    a, b, c = s[0, 0], s[0, 1], s[0, 2]
    d, e, f = s[1, 0], s[1, 1], s[1, 2]
    g, h, i = s[2, 0], s[2, 1], s[2, 2]
    co0, co1, co2 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co0 + b * co1 + c * co2
    inv = np.empty((3, 3))
    inv[0, 0], inv[0, 1], inv[0, 2] = co0, c * h - b * i, b * f - c * e
    inv[1, 0], inv[1, 1], inv[1, 2] = co1, a * i - c * g, c * d - a * f
    inv[2, 0], inv[2, 1], inv[2, 2] = co2, b * g - a * h, a * e - b * d
    return inv / det, det


@jit
def outer3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i] * b[j]
    return out


@jit
def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@jit
def skew(v: np.ndarray) -> np.ndarray:
    """[v ×], so that skew(v) @ w = v × w."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@jit
def scalar_part(qv: np.ndarray) -> float:
    return np.sqrt(max(1e-12, 1.0 - (qv[0] * qv[0] + qv[1] * qv[1] + qv[2] * qv[2])))


@jit
def rot_t(qv: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q)ᵀ v = v − 2 q0 (qv × v) + 2 qv × (qv × v): a vector from the outer frame to the body."""
    q0 = scalar_part(qv)
    c0 = qv[1] * v[2] - qv[2] * v[1]
    c1 = qv[2] * v[0] - qv[0] * v[2]
    c2 = qv[0] * v[1] - qv[1] * v[0]
    out = np.empty(3)
    out[0] = v[0] - 2.0 * q0 * c0 + 2.0 * (qv[1] * c2 - qv[2] * c1)
    out[1] = v[1] - 2.0 * q0 * c1 + 2.0 * (qv[2] * c0 - qv[0] * c2)
    out[2] = v[2] - 2.0 * q0 * c2 + 2.0 * (qv[0] * c1 - qv[1] * c0)
    return out


@jit
def rot_t_jacobian(qv: np.ndarray, v: np.ndarray) -> np.ndarray:
    """∂(R(q)ᵀ v)/∂qv with q0 = sqrt(1 − |qv|²), 3×3:

    (2/q0)(qv × v) qvᵀ + 2 q0 [v×] + 2 qv vᵀ + 2 (qv·v) I − 4 v qvᵀ.
    """
    q0 = scalar_part(qv)
    c = np.empty(3)
    c[0] = qv[1] * v[2] - qv[2] * v[1]
    c[1] = qv[2] * v[0] - qv[0] * v[2]
    c[2] = qv[0] * v[1] - qv[1] * v[0]
    d = qv[0] * v[0] + qv[1] * v[1] + qv[2] * v[2]
    k = 2.0 / q0
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = k * c[i] * qv[j] + 2.0 * qv[i] * v[j] - 4.0 * v[i] * qv[j]
        out[i, i] += 2.0 * d
    t = 2.0 * q0
    out[0, 1] -= t * v[2]
    out[0, 2] += t * v[1]
    out[1, 0] += t * v[2]
    out[1, 2] -= t * v[0]
    out[2, 0] -= t * v[1]
    out[2, 1] += t * v[0]
    return out


# ----------------------------------------------------------------------------- environment


@jit
def kepler_rv(t_s: float, orbit: np.ndarray, pf2eci: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two-body position and velocity in ECI at mission time ``t_s`` (Newton on Kepler's equation)."""
    a, e, n, m0 = orbit[0], orbit[1], orbit[2], orbit[3]
    m = m0 + n * t_s
    ea = m + e * np.sin(m)
    for _ in range(20):
        step = (ea - e * np.sin(ea) - m) / (1.0 - e * np.cos(ea))
        ea -= step
        if abs(step) < 1e-15:
            break
    ce, se = np.cos(ea), np.sin(ea)
    s = np.sqrt(1.0 - e * e)
    edot = n / (1.0 - e * ce)
    r = mv(pf2eci, np.array([a * (ce - e), a * s * se, 0.0]))
    v = mv(pf2eci, np.array([-a * se * edot, a * s * ce * edot, 0.0]))
    return r, v


@jit
def environment(
    t_s: float, orbit: np.ndarray, pf2eci: np.ndarray, aero: np.ndarray, field: np.ndarray
) -> np.ndarray:
    """What the filter's model needs of the world at ``t_s``, as one array of 11:

    ``[ω_ORB/ECI in ORB (3), n² = μ/r³, v in ORB (3), ρ, B in ORB in µT (3)]``.
    With ``orbit[5] = 1`` the rate, n² and v take MODEL.md's circular values.
    """
    r, v = kepler_rv(t_s, orbit, pf2eci)
    rn = np.sqrt(dot(r, r))
    h = cross3(r, v)
    hn = np.sqrt(dot(h, h))
    a_in2orb = dcm_eci2orb(r, v)
    out = np.empty(11)
    mu = orbit[4]
    if orbit[5] != 0.0:
        n0 = orbit[2]
        out[0:3] = np.array([0.0, n0, 0.0])
        out[3] = n0 * n0
        out[4:7] = np.array([np.sqrt(mu / orbit[0]), 0.0, 0.0])
        alt = orbit[0] - orbit[6]
    else:
        out[0:3] = np.array([0.0, hn / (rn * rn), 0.0])
        out[3] = mu / (rn * rn * rn)
        out[4:7] = mv(a_in2orb, v)
        alt = rn - orbit[6]
    out[7] = aero[1] * np.exp(-(alt - aero[2]) / aero[3])
    k = field[1:4].copy()
    if field[4] != 0.0:
        k = tilted_dipole_eci(k, t_s, field[5])
    out[8:11] = mv(a_in2orb, dipole_field(r, k, field[0], field[6])) * 1e6
    return out


# ----------------------------------------------------------------------------- dynamics


@jit
def _rot_t3(a0: float, a1: float, a2: float, q0: float, v0: float, v1: float, v2: float):
    """:func:`rot_t` on scalars (no arrays: the RK4 stages call it a dozen times a step)."""
    c0 = a1 * v2 - a2 * v1
    c1 = a2 * v0 - a0 * v2
    c2 = a0 * v1 - a1 * v0
    return (
        v0 - 2.0 * q0 * c0 + 2.0 * (a1 * c2 - a2 * c1),
        v1 - 2.0 * q0 * c1 + 2.0 * (a2 * c0 - a0 * c2),
        v2 - 2.0 * q0 * c2 + 2.0 * (a0 * c1 - a1 * c0),
    )


@jit
def dynamics(
    x: np.ndarray,
    c_ref: np.ndarray,
    env: np.ndarray,
    inertia: np.ndarray,
    inertia_inv: np.ndarray,
    aero: np.ndarray,
) -> np.ndarray:
    """f(x): [vector part of ½ q ⊗ [0, ω_orb] ; I⁻¹(M_ext − ω × Iω)], MODEL.md's filter model.

    ``c_ref = A_orb2b(q_ref)``: ORB vectors enter as ``R(q_rel)ᵀ c_ref v_orb``. Written on
    scalars, it allocates only its result.
    """
    a0, a1, a2 = x[0], x[1], x[2]
    w0, w1, w2 = x[3], x[4], x[5]
    q0 = scalar_part(x[0:3])
    # ω_orb = ω_B − A_orb2b ω_ORB/ECI
    u0 = c_ref[0, 0] * env[0] + c_ref[0, 1] * env[1] + c_ref[0, 2] * env[2]
    u1 = c_ref[1, 0] * env[0] + c_ref[1, 1] * env[1] + c_ref[1, 2] * env[2]
    u2 = c_ref[2, 0] * env[0] + c_ref[2, 1] * env[1] + c_ref[2, 2] * env[2]
    r0, r1, r2 = _rot_t3(a0, a1, a2, q0, u0, u1, u2)
    o0, o1, o2 = w0 - r0, w1 - r1, w2 - r2
    out = np.empty(6)
    out[0] = 0.5 * (q0 * o0 + a1 * o2 - a2 * o1)
    out[1] = 0.5 * (q0 * o1 + a2 * o0 - a0 * o2)
    out[2] = 0.5 * (q0 * o2 + a0 * o1 - a1 * o0)
    # Gravity gradient: 3 n² e × I e, e the local vertical in body axes.
    e0, e1, e2 = _rot_t3(a0, a1, a2, q0, c_ref[0, 2], c_ref[1, 2], c_ref[2, 2])
    ie0 = inertia[0, 0] * e0 + inertia[0, 1] * e1 + inertia[0, 2] * e2
    ie1 = inertia[1, 0] * e0 + inertia[1, 1] * e1 + inertia[1, 2] * e2
    ie2 = inertia[2, 0] * e0 + inertia[2, 1] * e1 + inertia[2, 2] * e2
    g = aero[7] * 3.0 * env[3]
    t0 = g * (e1 * ie2 - e2 * ie1)
    t1 = g * (e2 * ie0 - e0 * ie2)
    t2 = g * (e0 * ie1 - e1 * ie0)
    v2 = env[4] * env[4] + env[5] * env[5] + env[6] * env[6]
    if aero[0] > 0.0 and v2 > 0.0:  # drag −½ρC_D S v² e_v at the centre of pressure r_a
        vn = np.sqrt(v2)
        h0, h1, h2 = env[4] / vn, env[5] / vn, env[6] / vn
        s0 = c_ref[0, 0] * h0 + c_ref[0, 1] * h1 + c_ref[0, 2] * h2
        s1 = c_ref[1, 0] * h0 + c_ref[1, 1] * h1 + c_ref[1, 2] * h2
        s2 = c_ref[2, 0] * h0 + c_ref[2, 1] * h1 + c_ref[2, 2] * h2
        ev0, ev1, ev2 = _rot_t3(a0, a1, a2, q0, s0, s1, s2)
        k = -0.5 * env[7] * aero[0] * v2
        t0 += k * (aero[5] * ev2 - aero[6] * ev1)
        t1 += k * (aero[6] * ev0 - aero[4] * ev2)
        t2 += k * (aero[4] * ev1 - aero[5] * ev0)
    iw0 = inertia[0, 0] * w0 + inertia[0, 1] * w1 + inertia[0, 2] * w2
    iw1 = inertia[1, 0] * w0 + inertia[1, 1] * w1 + inertia[1, 2] * w2
    iw2 = inertia[2, 0] * w0 + inertia[2, 1] * w1 + inertia[2, 2] * w2
    m0 = t0 - (w1 * iw2 - w2 * iw1)
    m1 = t1 - (w2 * iw0 - w0 * iw2)
    m2 = t2 - (w0 * iw1 - w1 * iw0)
    for i in range(3):
        out[3 + i] = inertia_inv[i, 0] * m0 + inertia_inv[i, 1] * m1 + inertia_inv[i, 2] * m2
    return out


@jit
def _skew_entry(v0: float, v1: float, v2: float, i: int, j: int) -> float:
    """[v ×] at row i, column j."""
    if i == j:
        return 0.0
    if i == 0:
        return -v2 if j == 1 else v1
    if i == 1:
        return v2 if j == 0 else -v0
    return -v1 if j == 0 else v0


@jit
def dynamics_jacobian(
    x: np.ndarray,
    c_ref: np.ndarray,
    env: np.ndarray,
    inertia: np.ndarray,
    inertia_inv: np.ndarray,
    aero: np.ndarray,
) -> np.ndarray:
    """F = ∂f/∂x, analytic, 6×6:

    ∂q̇/∂qv = ½(−ω_orb qvᵀ/q0 − [ω_orb ×] − (q0 I + [qv ×]) J(u)),  ∂q̇/∂ω = ½(q0 I + [qv ×]),
    ∂ω̇/∂qv = I⁻¹(3n² ([e ×] I − [Ie ×]) J(e_ref) + k_a [r_a ×] J(v_ref)),
    ∂ω̇/∂ω = −I⁻¹([ω ×] I − [Iω ×]),

    J(v) = ∂(R(q)ᵀ v)/∂qv (:func:`rot_t_jacobian`), u the ORB rate, e_ref the vertical and
    v_ref the velocity direction, all in reference-body axes.
    """
    a0, a1, a2 = x[0], x[1], x[2]
    w0, w1, w2 = x[3], x[4], x[5]
    qv = x[0:3]
    q0 = scalar_part(qv)
    u = mv(c_ref, env[0:3])
    r0, r1, r2 = _rot_t3(a0, a1, a2, q0, u[0], u[1], u[2])
    o0, o1, o2 = w0 - r0, w1 - r1, w2 - r2
    ju = rot_t_jacobian(qv, u)
    jac = np.zeros((6, 6))
    for i in range(3):
        oi = (o0, o1, o2)[i]
        for j in range(3):
            lj = 0.0  # ((q0 I + [qv ×]) J(u))[i, j]
            for c in range(3):
                left = (q0 if i == c else 0.0) + _skew_entry(a0, a1, a2, i, c)
                lj += left * ju[c, j]
            jac[i, j] = 0.5 * (-oi * qv[j] / q0 - _skew_entry(o0, o1, o2, i, j) - lj)
            jac[i, 3 + j] = 0.5 * ((q0 if i == j else 0.0) + _skew_entry(a0, a1, a2, i, j))
    # Torque sensitivity to the attitude, body axes: 3×3.
    dt = np.zeros((3, 3))
    e0, e1, e2 = _rot_t3(a0, a1, a2, q0, c_ref[0, 2], c_ref[1, 2], c_ref[2, 2])
    ie = (inertia[0, 0] * e0 + inertia[0, 1] * e1 + inertia[0, 2] * e2,
          inertia[1, 0] * e0 + inertia[1, 1] * e1 + inertia[1, 2] * e2,
          inertia[2, 0] * e0 + inertia[2, 1] * e1 + inertia[2, 2] * e2)  # fmt: skip
    g = aero[7] * 3.0 * env[3]
    if g != 0.0:
        jz = rot_t_jacobian(qv, c_ref[:, 2].copy())
        for i in range(3):
            for c in range(3):
                d_ic = 0.0  # ([e ×] I − [Ie ×])[i, c]
                for m in range(3):
                    d_ic += _skew_entry(e0, e1, e2, i, m) * inertia[m, c]
                d_ic -= _skew_entry(ie[0], ie[1], ie[2], i, c)
                for j in range(3):
                    dt[i, j] += g * d_ic * jz[c, j]
    v2 = env[4] * env[4] + env[5] * env[5] + env[6] * env[6]
    if aero[0] > 0.0 and v2 > 0.0:
        jv = rot_t_jacobian(qv, mv(c_ref, env[4:7] / np.sqrt(v2)))
        k = -0.5 * env[7] * aero[0] * v2
        for i in range(3):
            for c in range(3):
                s_ic = k * _skew_entry(aero[4], aero[5], aero[6], i, c)
                if s_ic != 0.0:
                    for j in range(3):
                        dt[i, j] += s_ic * jv[c, j]
    iw = (inertia[0, 0] * w0 + inertia[0, 1] * w1 + inertia[0, 2] * w2,
          inertia[1, 0] * w0 + inertia[1, 1] * w1 + inertia[1, 2] * w2,
          inertia[2, 0] * w0 + inertia[2, 1] * w1 + inertia[2, 2] * w2)  # fmt: skip
    for i in range(3):
        for j in range(3):
            acc_q = 0.0
            acc_w = 0.0
            for c in range(3):
                acc_q += inertia_inv[i, c] * dt[c, j]
                b_cj = 0.0  # ([ω ×] I − [Iω ×])[c, j]
                for m in range(3):
                    b_cj += _skew_entry(w0, w1, w2, c, m) * inertia[m, j]
                b_cj -= _skew_entry(iw[0], iw[1], iw[2], c, j)
                acc_w += inertia_inv[i, c] * b_cj
            jac[3 + i, j] = acc_q
            jac[3 + i, 3 + j] = -acc_w
    return jac


@jit
def propagate(
    x: np.ndarray,
    dt_s: float,
    max_step_s: float,
    c_ref: np.ndarray,
    env: np.ndarray,
    inertia: np.ndarray,
    inertia_inv: np.ndarray,
    aero: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """x(t + dt) = x + ∫f dt by RK4 (steps ≤ max_step_s), and the transition matrix Φ.

    Φ is Π (I + F h + (F h)²/2) over the steps, F at each step's midpoint; ``env`` is
    held over the interval (it changes at the orbital rate, far slower than a step).
    """
    if dt_s <= 0.0:
        return x.copy(), np.eye(6)
    n = int(np.ceil(dt_s / max_step_s - 1e-9))
    h = dt_s / n
    y = x.copy()
    phi = np.eye(6)
    for _ in range(n):
        k1 = dynamics(y, c_ref, env, inertia, inertia_inv, aero)
        k2 = dynamics(y + 0.5 * h * k1, c_ref, env, inertia, inertia_inv, aero)
        k3 = dynamics(y + 0.5 * h * k2, c_ref, env, inertia, inertia_inv, aero)
        k4 = dynamics(y + h * k3, c_ref, env, inertia, inertia_inv, aero)
        fh = dynamics_jacobian(y + 0.5 * h * k2, c_ref, env, inertia, inertia_inv, aero) * h
        phi = mm(np.eye(6) + fh + 0.5 * mm(fh, fh), phi)
        y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return y, phi


@jit
def predict(
    x: np.ndarray,
    p: np.ndarray,
    dt_s: float,
    max_step_s: float,
    c_ref: np.ndarray,
    env: np.ndarray,
    inertia: np.ndarray,
    inertia_inv: np.ndarray,
    aero: np.ndarray,
    q_diag_per_s: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The time update: x⁻ by :func:`propagate`, P⁻ = Φ P Φᵀ + Q·dt."""
    y, phi = propagate(x, dt_s, max_step_s, c_ref, env, inertia, inertia_inv, aero)
    p_new = mmt(mm(phi, p), phi)
    for i in range(6):
        p_new[i, i] += q_diag_per_s[i] * max(dt_s, 0.0)
    return y, 0.5 * (p_new + p_new.T)


# ----------------------------------------------------------------------------- measurements


@jit
def mag_model(x: np.ndarray, c_ref: np.ndarray, b_orb_ut: np.ndarray, m_inv: np.ndarray, x0_ut: np.ndarray):
    """h = M⁻¹ B_B + x0 and its Jacobian H (3×6), B_B = R(q_rel)ᵀ c_ref B_orb, in µT."""
    v = mv(c_ref, b_orb_ut)
    hx = mv(m_inv, rot_t(x[0:3], v)) + x0_ut
    jac = np.zeros((3, 6))
    jac[:, 0:3] = mm(m_inv, rot_t_jacobian(x[0:3], v))
    return hx, jac


@jit
def gyro_model(x: np.ndarray, a_inv: np.ndarray, drift_rad_s: np.ndarray):
    """h = A⁻¹ ω_B + α(T) and its Jacobian H (3×6)."""
    jac = np.zeros((3, 6))
    jac[:, 3:6] = a_inv
    return mv(a_inv, x[3:6]) + drift_rad_s, jac


@jit
def update(x: np.ndarray, p: np.ndarray, z: np.ndarray, hx: np.ndarray, jac: np.ndarray, r_diag: np.ndarray):
    """Kalman correction in Joseph form. Returns x⁺, P⁺, innovation ν, its covariance S, NIS.

    K = P Hᵀ S⁻¹, S = H P Hᵀ + R; P⁺ = (I − K H) P (I − K H)ᵀ + K R Kᵀ stays symmetric
    positive definite where the textbook (I − K H) P drifts.
    """
    nu = z - hx
    pht = mmt(p, jac)
    s = mm(jac, pht)
    for i in range(s.shape[0]):
        s[i, i] += r_diag[i]
    s_inv, _ = inv3(s)
    k = mm(pht, s_inv)
    ikh = np.eye(6) - mm(k, jac)
    p_new = mmt(mm(ikh, p), ikh)
    for i in range(s.shape[0]):
        for a in range(6):
            for b in range(6):
                p_new[a, b] += r_diag[i] * k[a, i] * k[b, i]
    nis = dot(nu, mv(s_inv, nu))
    return x + mv(k, nu), 0.5 * (p_new + p_new.T), nu, s, nis


@jit
def attitude(x: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """The full attitude q_ref ⊗ [q0, qv], unit, orbital frame → body."""
    q = quat_mul(q_ref, np.array([scalar_part(x[0:3]), x[0], x[1], x[2]]))
    return q / np.sqrt(dot(q, q))


@jit
def reset_reference(
    x: np.ndarray, p: np.ndarray, q_ref: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fold the vector part into the reference: q_ref ← q_ref ⊗ q_rel, qv ← 0, and carry P over.

    The new attitude error is vec(q̂_rel⁻¹ ⊗ q_rel); its Jacobian with respect to the
    old coordinates is G = q̂0 I + x xᵀ / q̂0 − [x ×] (x the folded vector part), so
    P ← diag(G, I) P diag(G, I)ᵀ. Dropping G, as a first-order multiplicative EKF
    may, turns the error ellipsoid a little at every update; with an elongated
    ellipsoid (the attitude about the field is the least known) that makes the
    filter overconfident.
    """
    qv = x[0:3]
    q0 = scalar_part(qv)
    g = q0 * np.eye(3) + outer3(qv, qv) / q0 - skew(qv)
    q = attitude(x, q_ref)
    x_new = x.copy()
    x_new[0:3] = 0.0
    # diag(G, I) P diag(G, I)ᵀ by blocks: [[G Pqq Gᵀ, G Pqω], [(G Pqω)ᵀ, Pωω]].
    p_new = p.copy()
    pqq = mmt(mm(g, p[0:3, 0:3]), g)
    pqw = mm(g, p[0:3, 3:6])
    for i in range(3):
        for j in range(3):
            p_new[i, j] = 0.5 * (pqq[i, j] + pqq[j, i])
            p_new[i, 3 + j] = pqw[i, j]
            p_new[3 + j, i] = pqw[i, j]
    return x_new, p_new, q


@jit
def ekf_step(
    x: np.ndarray,
    p: np.ndarray,
    q_ref: np.ndarray,
    t_from_s: float,
    t_to_s: float,
    is_mag: bool,
    z: np.ndarray,
    temp_gyro_degc: float,
    orbit: np.ndarray,
    pf2eci: np.ndarray,
    field: np.ndarray,
    max_step_s: float,
    inertia: np.ndarray,
    inertia_inv: np.ndarray,
    aero: np.ndarray,
    q_diag_per_s: np.ndarray,
    m_inv: np.ndarray,
    x0_ut: np.ndarray,
    r_mag: np.ndarray,
    a_inv: np.ndarray,
    alpha: np.ndarray,
    ref_temp_degc: float,
    r_gyro: np.ndarray,
):
    """One whole filter step, as the service, replay and the demo run it: predict from
    ``t_from_s`` to the frame's sample time ``t_to_s`` (the environment held at the
    midpoint), update with the frame's three rows, fold the attitude into the reference.

    Returns x, P, q_ref, the innovation ν, NIS νᵀS⁻¹ν and log det S.
    """
    dt = t_to_s - t_from_s
    env = environment(t_from_s + 0.5 * dt, orbit, pf2eci, aero, field)
    c_ref = dcm_orb2b(q_ref)
    x, p = predict(x, p, dt, max_step_s, c_ref, env, inertia, inertia_inv, aero, q_diag_per_s)
    if is_mag:
        b_orb = environment(t_to_s, orbit, pf2eci, aero, field)[8:11] if dt > 0.0 else env[8:11]
        hx, jac = mag_model(x, c_ref, b_orb, m_inv, x0_ut)
        x, p, nu, s, nis = update(x, p, z, hx, jac, r_mag)
    else:
        hx, jac = gyro_model(x, a_inv, gyro_drift_rad_s(temp_gyro_degc, alpha, ref_temp_degc))
        x, p, nu, s, nis = update(x, p, z, hx, jac, r_gyro)
    _, det = inv3(s)
    x, p, q_ref = reset_reference(x, p, q_ref)
    return x, p, q_ref, nu, nis, np.log(det)
