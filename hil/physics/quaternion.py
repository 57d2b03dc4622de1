"""Quaternions and direction-cosine matrices, in the project's one convention.

Hamilton product, scalar first: ``q = [q0, q1, q2, q3]``. ``q_orb2b`` is the
orientation of the body frame B in the orbital frame ORB: its rotation matrix
``R(q)`` (``R v = q ⊗ v ⊗ q*``) maps body coordinates to orbital ones, so the
attitude matrix is ``dcm_orb2b = R(q)ᵀ`` and ``v_b = dcm_orb2b @ v_orb``
(MODEL.md, "Frames and conventions").
"""

from __future__ import annotations

import numpy as np

from hil.jit import inline, jit


@inline
def quat_mul4(
    p0: float, p1: float, p2: float, p3: float, q0: float, q1: float, q2: float, q3: float
) -> tuple[float, float, float, float]:
    """Hamilton product ``p ⊗ q`` on scalars, for compiled callers that must not allocate."""
    return (
        p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3,
        p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2,
        p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1,
        p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0,
    )


@jit
def quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q`` of two scalar-first quaternions."""
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = quat_mul4(p[0], p[1], p[2], p[3], q[0], q[1], q[2], q[3])
    return out


@jit
def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate, which is the inverse of a unit quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


@jit
def quat_canonical(q: np.ndarray) -> np.ndarray:
    """The one of ``±q`` (the same attitude) whose scalar part is non-negative."""
    return -q if q[0] < 0.0 else q.copy()


@jit
def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """Hamilton rotation matrix ``R(q)``: maps body coordinates to orbital ones."""
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    return np.array(
        [
            [1 - 2 * (q2 * q2 + q3 * q3), 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)],
            [2 * (q1 * q2 + q0 * q3), 1 - 2 * (q1 * q1 + q3 * q3), 2 * (q2 * q3 - q0 * q1)],
            [2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), 1 - 2 * (q1 * q1 + q2 * q2)],
        ]
    )


@inline
def dcm_orb2b_into(q_orb2b: np.ndarray, out: np.ndarray) -> None:
    """:func:`dcm_orb2b` into ``out`` (3×3), for compiled callers that must not allocate."""
    q0, q1, q2, q3 = q_orb2b[0], q_orb2b[1], q_orb2b[2], q_orb2b[3]
    out[0, 0], out[1, 0], out[2, 0] = (
        1 - 2 * (q2 * q2 + q3 * q3),
        2 * (q1 * q2 - q0 * q3),
        2 * (q1 * q3 + q0 * q2),
    )
    out[0, 1], out[1, 1], out[2, 1] = (
        2 * (q1 * q2 + q0 * q3),
        1 - 2 * (q1 * q1 + q3 * q3),
        2 * (q2 * q3 - q0 * q1),
    )
    out[0, 2], out[1, 2], out[2, 2] = (
        2 * (q1 * q3 - q0 * q2),
        2 * (q2 * q3 + q0 * q1),
        1 - 2 * (q1 * q1 + q2 * q2),
    )


@jit
def dcm_orb2b(q_orb2b: np.ndarray) -> np.ndarray:
    """Attitude matrix ``A_orb2b = R(q)ᵀ``: ``v_b = A_orb2b @ v_orb``."""
    out = np.empty((3, 3))
    dcm_orb2b_into(q_orb2b, out)
    return out


def quat_from_axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Unit quaternion of a rotation by ``angle_rad`` about ``axis`` (any length > 0)."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate(([np.cos(angle_rad / 2)], np.sin(angle_rad / 2) * axis))


def attitude_error_deg(q_true: np.ndarray, q_est: np.ndarray) -> np.ndarray:
    """Rotation angle between two attitudes, ``2 acos |(q_true ⊗ q_est⁻¹)_0|``, in degrees.

    Works on single quaternions (shape (4,)) or stacks (shape (n, 4)).
    """
    q_true = np.asarray(q_true, dtype=float)
    q_est = np.asarray(q_est, dtype=float)
    # Scalar part of q_true ⊗ conj(q_est) is the 4-D dot product.
    dot = np.abs(np.sum(q_true * q_est, axis=-1))
    return np.degrees(2.0 * np.arccos(np.clip(dot, 0.0, 1.0)))
