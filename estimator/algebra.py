"""Small linear algebra and rotations for the compiled filter, by loops on scalars: at 3×3 and
6×6, numba's calls into BLAS and its array allocations cost more than the arithmetic."""

from __future__ import annotations

import numpy as np

from hil.jit import inline, jit


@inline
def dot(a: np.ndarray, b: np.ndarray) -> float:
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


@inline
def matmul_into(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a @ b for small matrices, by loops: numba hands ``@`` to BLAS, whose call
    overhead dwarfs a 6×6 product. ``out`` must not overlap ``a`` or ``b``."""
    n, k = a.shape
    m = b.shape[1]
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for c in range(k):
                acc += a[i, c] * b[c, j]
            out[i, j] = acc


@inline
def matmul_t_into(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a @ b.T for small matrices."""
    n, k = a.shape
    m = b.shape[0]
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for c in range(k):
                acc += a[i, c] * b[j, c]
            out[i, j] = acc


@inline
def matmul66_into(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a @ b for 6×6 matrices: constant trip counts let the compiler unroll and vectorise."""
    for i in range(6):
        for j in range(6):
            out[i, j] = (a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]
                         + a[i, 3] * b[3, j] + a[i, 4] * b[4, j] + a[i, 5] * b[5, j])  # fmt: skip


@inline
def matmul66_t_into(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a @ b.T for 6×6 matrices."""
    for i in range(6):
        for j in range(6):
            out[i, j] = (a[i, 0] * b[j, 0] + a[i, 1] * b[j, 1] + a[i, 2] * b[j, 2]
                         + a[i, 3] * b[j, 3] + a[i, 4] * b[j, 4] + a[i, 5] * b[j, 5])  # fmt: skip


@inline
def symmetrize(p: np.ndarray) -> None:
    n = p.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            s = 0.5 * (p[i, j] + p[j, i])
            p[i, j] = s
            p[j, i] = s


@inline
def inv3_into(s: np.ndarray, out: np.ndarray) -> float:
    """Inverse of a 3×3 matrix by its adjugate into ``out``; returns the determinant."""
    a, b, c = s[0, 0], s[0, 1], s[0, 2]
    d, e, f = s[1, 0], s[1, 1], s[1, 2]
    g, h, i = s[2, 0], s[2, 1], s[2, 2]
    co0, co1, co2 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co0 + b * co1 + c * co2
    k = 1.0 / det
    out[0, 0], out[0, 1], out[0, 2] = co0 * k, (c * h - b * i) * k, (b * f - c * e) * k
    out[1, 0], out[1, 1], out[1, 2] = co1 * k, (a * i - c * g) * k, (c * d - a * f) * k
    out[2, 0], out[2, 1], out[2, 2] = co2 * k, (b * g - a * h) * k, (a * e - b * d) * k
    return det


@inline
def scalar_part(qv: np.ndarray) -> float:
    return np.sqrt(max(1e-12, 1.0 - (qv[0] * qv[0] + qv[1] * qv[1] + qv[2] * qv[2])))


@inline
def rot_t3(a0: float, a1: float, a2: float, q0: float, v0: float, v1: float, v2: float):
    """R(q)ᵀ v = v − 2 q0 (qv × v) + 2 qv × (qv × v) on scalars: a vector from the outer
    frame to the body, q = [q0, a0, a1, a2]."""
    c0 = a1 * v2 - a2 * v1
    c1 = a2 * v0 - a0 * v2
    c2 = a0 * v1 - a1 * v0
    return (
        v0 - 2.0 * q0 * c0 + 2.0 * (a1 * c2 - a2 * c1),
        v1 - 2.0 * q0 * c1 + 2.0 * (a2 * c0 - a0 * c2),
        v2 - 2.0 * q0 * c2 + 2.0 * (a0 * c1 - a1 * c0),
    )


@jit
def rot_t(qv: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q)ᵀ v with q0 = sqrt(1 − |qv|²)."""
    out = np.empty(3)
    out[0], out[1], out[2] = rot_t3(qv[0], qv[1], qv[2], scalar_part(qv), v[0], v[1], v[2])
    return out


@jit
def rot_t_jacobian_into(
    a0: float, a1: float, a2: float, q0: float, v0: float, v1: float, v2: float, out: np.ndarray
) -> None:
    """∂(R(q)ᵀ v)/∂qv with q0 = sqrt(1 − |qv|²), 3×3:

    (2/q0)(qv × v) qvᵀ + 2 q0 [v×] + 2 qv vᵀ + 2 (qv·v) I − 4 v qvᵀ.
    """
    a = (a0, a1, a2)
    v = (v0, v1, v2)
    c = (a1 * v2 - a2 * v1, a2 * v0 - a0 * v2, a0 * v1 - a1 * v0)
    d2 = 2.0 * (a0 * v0 + a1 * v1 + a2 * v2)
    k = 2.0 / q0
    for i in range(3):
        for j in range(3):
            out[i, j] = k * c[i] * a[j] + 2.0 * a[i] * v[j] - 4.0 * v[i] * a[j]
        out[i, i] += d2
    t = 2.0 * q0
    out[0, 1] -= t * v2
    out[0, 2] += t * v1
    out[1, 0] += t * v2
    out[1, 2] -= t * v0
    out[2, 0] -= t * v1
    out[2, 1] += t * v0


@jit
def rot_t_jacobian(qv: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = np.empty((3, 3))
    rot_t_jacobian_into(qv[0], qv[1], qv[2], scalar_part(qv), v[0], v[1], v[2], out)
    return out


@inline
def mv3(m: np.ndarray, v0: float, v1: float, v2: float):
    """m @ v for the top-left 3×3 of ``m``, on scalars."""
    return (
        m[0, 0] * v0 + m[0, 1] * v1 + m[0, 2] * v2,
        m[1, 0] * v0 + m[1, 1] * v1 + m[1, 2] * v2,
        m[2, 0] * v0 + m[2, 1] * v1 + m[2, 2] * v2,
    )
