import numpy as np
import pytest

from hil.physics.quaternion import (
    attitude_error_deg,
    dcm_orb2b,
    quat_canonical,
    quat_conj,
    quat_from_axis_angle,
    quat_mul,
    quat_to_dcm,
)


def random_quats(n, rng):
    q = rng.standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_rotation_matrix_is_the_hamilton_sandwich_product():
    rng = np.random.default_rng(1)
    for q in random_quats(20, rng):
        v = rng.standard_normal(3)
        sandwich = quat_mul(quat_mul(q, np.concatenate(([0.0], v))), quat_conj(q))
        np.testing.assert_allclose(quat_to_dcm(q) @ v, sandwich[1:], atol=1e-14)


def test_composition_matches_matrix_product_and_matrices_are_rotations():
    rng = np.random.default_rng(2)
    p, q = random_quats(2, rng)
    np.testing.assert_allclose(quat_to_dcm(quat_mul(p, q)), quat_to_dcm(p) @ quat_to_dcm(q), atol=1e-14)
    r = quat_to_dcm(p)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_attitude_matrix_maps_orbital_coordinates_to_body():
    # A body turned +90° about ORB z: its x axis points along ORB y, so ORB y is body x.
    q = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2)
    np.testing.assert_allclose(dcm_orb2b(q) @ np.array([0.0, 1.0, 0.0]), [1.0, 0.0, 0.0], atol=1e-15)


def test_attitude_error_is_the_rotation_angle_and_ignores_sign():
    rng = np.random.default_rng(3)
    q = random_quats(1, rng)[0]
    delta = quat_from_axis_angle(rng.standard_normal(3), np.radians(7.5))
    q_est = quat_mul(delta, q)
    assert attitude_error_deg(q, q_est) == pytest.approx(7.5)
    assert attitude_error_deg(q, -q_est) == pytest.approx(7.5)
    assert quat_canonical(-q)[0] >= 0
