"""The filter's measurement models and its correction, as compiled pure functions: h(x) and
H for the magnetometer and the gyro (MODEL.md), and the Kalman update in Joseph form."""

from __future__ import annotations

import numpy as np

from estimator.algebra import (
    inv3_into,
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
from estimator.layout import new_workspace
from hil.jit import inline, jit


@inline
def _add_residual_state(x, at, hx, jac) -> None:
    """A sensor's additive residual (b_g, b_m) in its own axes, estimated at x[at:at+3]: h gains
    it and H its identity block (−1: not estimated, nothing added)."""
    if at >= 0:
        for i in range(3):
            hx[i] += x[at + i]
            jac[i, at + i] = 1.0


@inline
def mag_model_into(x, c_ref, b_orb_ut, m_inv, x0_ut, offset_at, hx, jac, scratch) -> None:
    """h = M⁻¹ B_B + x0 (+ b_m) and its Jacobian H (3×n), B_B = R(q_rel)ᵀ c_ref B_orb, in µT.
    ``offset_at``: where b_m lies in x (−1: not estimated)."""
    a0, a1, a2 = x[0], x[1], x[2]
    q0 = scalar_part(x[0:3])
    v0, v1, v2 = mv3(c_ref, b_orb_ut[0], b_orb_ut[1], b_orb_ut[2])
    b0, b1, b2 = rot_t3(a0, a1, a2, q0, v0, v1, v2)
    m0, m1, m2 = mv3(m_inv, b0, b1, b2)
    hx[0], hx[1], hx[2] = m0 + x0_ut[0], m1 + x0_ut[1], m2 + x0_ut[2]
    jj = scratch[0:3, 0:3]
    rot_t_jacobian_into(a0, a1, a2, q0, v0, v1, v2, jj)
    for i in range(3):
        for j in range(3):
            jac[i, j] = m_inv[i, 0] * jj[0, j] + m_inv[i, 1] * jj[1, j] + m_inv[i, 2] * jj[2, j]
        for j in range(3, x.shape[0]):
            jac[i, j] = 0.0
    _add_residual_state(x, offset_at, hx, jac)


@jit
def mag_model(x, c_ref, b_orb_ut, m_inv, x0_ut, offset_at=-1):
    n = x.shape[0]
    hx, jac = np.empty(3), np.empty((3, n))
    mag_model_into(x, c_ref, b_orb_ut, m_inv, x0_ut, offset_at, hx, jac, np.empty((n, n)))
    return hx, jac


@inline
def gyro_model_into(x, a_inv, drift_rad_s, bias_at, hx, jac) -> None:
    """h = A⁻¹ ω_B + α(T) (+ b_g) and its Jacobian H (3×n). ``bias_at``: where b_g lies in x
    (−1: not estimated)."""
    w0, w1, w2 = mv3(a_inv, x[3], x[4], x[5])
    hx[0], hx[1], hx[2] = w0 + drift_rad_s[0], w1 + drift_rad_s[1], w2 + drift_rad_s[2]
    for i in range(3):
        for j in range(3):
            jac[i, j] = 0.0
            jac[i, 3 + j] = a_inv[i, j]
        for j in range(6, x.shape[0]):
            jac[i, j] = 0.0
    _add_residual_state(x, bias_at, hx, jac)


@jit
def gyro_model(x, a_inv, drift_rad_s, bias_at=-1):
    hx, jac = np.empty(3), np.empty((3, x.shape[0]))
    gyro_model_into(x, a_inv, drift_rad_s, bias_at, hx, jac)
    return hx, jac


@inline
def update_into(x, p, z, hx, jac, r_diag, nu, mats, gate_nis: float) -> tuple[float, float]:
    """Kalman correction in Joseph form, in place; the innovation into ``nu``. Returns
    (NIS νᵀS⁻¹ν, det S); S is left in mats[5][3:6, 0:3]. A measurement whose NIS exceeds
    ``gate_nis`` (χ²-gating; inf: none) is not used: x and P are left as they were.

    K = P Hᵀ S⁻¹, S = H P Hᵀ + R; P⁺ = (I − K H) P (I − K H)ᵀ + K R Kᵀ stays symmetric
    positive definite where the textbook (I − K H) P drifts.
    """
    n = x.shape[0]
    pht, k = mats[6][:, 0:3], mats[6][:, 3:6]
    s, s_inv = mats[5][3:6, 0:3], mats[5][3:6, 3:6]
    for i in range(3):
        nu[i] = z[i] - hx[i]
    matmul_t_into(p, jac, pht)
    matmul_into(jac, pht, s)
    for i in range(3):
        s[i, i] += r_diag[i]
    det = inv3_into(s, s_inv)
    nis = 0.0
    for i in range(3):
        nis += nu[i] * (s_inv[i, 0] * nu[0] + s_inv[i, 1] * nu[1] + s_inv[i, 2] * nu[2])
    if not nis <= gate_nis:  # beyond the gate, or NaN
        return nis, det
    matmul_into(pht, s_inv, k)
    if n == 6:
        _joseph6_into(p, k, jac, r_diag, mats)
    else:
        _joseph_low_rank_into(p, k, jac, r_diag, mats)
    symmetrize(p)
    for a in range(n):
        x[a] += k[a, 0] * nu[0] + k[a, 1] * nu[1] + k[a, 2] * nu[2]
    return nis, det


@inline
def _joseph6_into(p, k, jac, r_diag, mats) -> None:
    """P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ by dense 6×6 products: the study's filter, bit for bit."""
    ikh, tmp = mats[7], mats[2]
    for a in range(6):
        for b in range(6):
            ikh[a, b] = (1.0 if a == b else 0.0) - (
                k[a, 0] * jac[0, b] + k[a, 1] * jac[1, b] + k[a, 2] * jac[2, b]
            )
    matmul66_into(ikh, p, tmp)
    matmul66_t_into(tmp, ikh, p)
    for a in range(6):
        for b in range(6):
            p[a, b] += (
                r_diag[0] * k[a, 0] * k[b, 0] + r_diag[1] * k[a, 1] * k[b, 1] + r_diag[2] * k[a, 2] * k[b, 2]
            )


@inline
def _joseph_low_rank_into(p, k, jac, r_diag, mats) -> None:
    """The same Joseph form for any n, by its rank-3 factors instead of n×n products. With
    C = P Hᵀ (still in mats[6]) and S = H P Hᵀ + R, for any gain K:

    (I − K H) P (I − K H)ᵀ + K R Kᵀ = P − K Cᵀ − (C − K (S − R)) Kᵀ + K R Kᵀ,

    as H P = Cᵀ (P symmetric) and H P Hᵀ = S − R, i.e. P − K Cᵀ − (C − K S) Kᵀ. It keeps
    the Joseph form's first-order insensitivity to an error in K (C − K S is K's error times
    S), not its sum of symmetric terms. Every product has an inner dimension of 3, so the
    update costs O(n²), not the O(n³) of multiplying by I − K H; the upper triangle is
    computed and mirrored."""
    n = p.shape[0]
    c, s, lht = mats[6][:, 0:3], mats[5][3:6, 0:3], mats[7][:, 0:3]
    for a in range(n):  # L Hᵀ − K R = C − K (S − R) − K R = C − K S
        for i in range(3):
            lht[a, i] = c[a, i] - (k[a, 0] * s[0, i] + k[a, 1] * s[1, i] + k[a, 2] * s[2, i])
    for a in range(n):
        for b in range(a, n):
            v = (
                p[a, b]
                - (k[a, 0] * c[b, 0] + k[a, 1] * c[b, 1] + k[a, 2] * c[b, 2])
                - (lht[a, 0] * k[b, 0] + lht[a, 1] * k[b, 1] + lht[a, 2] * k[b, 2])
            )
            p[a, b] = v
            p[b, a] = v


@jit
def update(x, p, z, hx, jac, r_diag):
    """The pure form of :func:`update_into`: x⁺, P⁺, innovation ν, its covariance S, NIS."""
    x_new, p_new, nu = x.copy(), p.copy(), np.empty(3)
    mats = new_workspace(x.shape[0]).mats
    nis, _ = update_into(x_new, p_new, z, hx, jac, r_diag, nu, mats, np.inf)
    return x_new, p_new, nu, mats[5][3:6, 0:3].copy(), nis
