"""Attitude dynamics against conservation laws, finite differences and textbook torques."""

import numpy as np
import pytest

from hil.config.scenario import with_overrides
from hil.physics.dynamics import aero_torque, exponential_density_kg_m3, gravity_gradient_torque, quat_dot
from hil.physics.orbit import dcm_eci2orb
from hil.physics.quaternion import dcm_orb2b, quat_from_axis_angle
from hil.physics.truth import TruthPropagator


def skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def test_kinematics_satisfy_the_attitude_matrix_equation():
    """dA_orb2b/dt = −[ω_orb ×] A_orb2b, checked by central differences of A(q)."""
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        w = rng.standard_normal(3) * 0.05
        h = 1e-5
        a_dot = (dcm_orb2b(q + h * quat_dot(q, w)) - dcm_orb2b(q - h * quat_dot(q, w))) / (2 * h)
        np.testing.assert_allclose(a_dot, -skew(w) @ dcm_orb2b(q), atol=1e-10)


def _torque_free(seed, omega_b):
    return with_overrides(
        seed,
        torques={"gravity_gradient": False, "aerodynamic": False},
        initial={"omega_b_rad_s": omega_b},
    )


def _momentum_eci(tp, inertia):
    x = tp.state
    a_eci2b = dcm_orb2b(x[6:10]) @ dcm_eci2orb(x[0:3], x[3:6])
    return a_eci2b.T @ (inertia @ x[10:13])


@pytest.mark.parametrize("omega_b", [(0.05, -0.03, 0.08), (0.001, 0.2, 0.002)])
def test_a_torque_free_body_conserves_momentum_in_eci_and_energy_over_an_orbit(seed, omega_b):
    sc = _torque_free(seed, omega_b)
    inertia = np.asarray(sc.spacecraft.inertia_kg_m2)
    tp = TruthPropagator(sc)
    h0 = _momentum_eci(tp, inertia)
    e0 = 0.5 * tp.state[10:13] @ inertia @ tp.state[10:13]
    worst_h = worst_e = worst_norm = 0.0
    for t in np.linspace(0, sc.orbit.period_s, 200)[1:]:
        tp.advance_to(t)
        w = tp.state[10:13]
        worst_h = max(worst_h, np.linalg.norm(_momentum_eci(tp, inertia) - h0) / np.linalg.norm(h0))
        worst_e = max(worst_e, abs(0.5 * w @ inertia @ w - e0) / e0)
        worst_norm = max(worst_norm, abs(np.linalg.norm(tp.state[6:10]) - 1))
    assert worst_h < 1e-7
    assert worst_e < 1e-9
    assert worst_norm < 1e-14


def test_gravity_gradient_vanishes_with_a_principal_axis_along_the_vertical(seed):
    inertia = np.asarray(seed.spacecraft.inertia_kg_m2)
    n2 = (2 * np.pi / seed.orbit.period_s) ** 2
    for axis_to_vertical in ([1, 0, 0], [0, 1, 0]):  # turn body x or y onto ORB z
        q = quat_from_axis_angle(np.cross(axis_to_vertical, [0, 0, 1]), np.pi / 2)
        np.testing.assert_allclose(gravity_gradient_torque(dcm_orb2b(q), inertia, n2), 0, atol=1e-20)
    assert np.all(gravity_gradient_torque(np.eye(3), inertia, n2) == 0)


def test_gravity_gradient_has_the_textbook_magnitude_for_a_tilt(seed):
    """Tilted by θ about body x: M_x = (3/2) n² (I_z − I_y) sin 2θ (Wie, Space Vehicle Dynamics §6.3)."""
    inertia = np.asarray(seed.spacecraft.inertia_kg_m2)
    n2 = (2 * np.pi / seed.orbit.period_s) ** 2
    theta = np.radians(20.0)
    q = quat_from_axis_angle(np.array([1.0, 0, 0]), theta)
    torque = gravity_gradient_torque(dcm_orb2b(q), inertia, n2)
    expected = 1.5 * n2 * abs(inertia[2, 2] - inertia[1, 1]) * np.sin(2 * theta)
    assert np.linalg.norm(torque) == pytest.approx(expected, rel=1e-12)
    assert abs(torque[1]) < 1e-22 and abs(torque[2]) < 1e-22
    # Restoring for a long body (I_z < I_y): the torque turns z back towards the vertical.
    assert np.sign(torque[0]) == -np.sign(theta)


def test_aero_torque_is_drag_at_the_centre_of_pressure():
    v_orb = np.array([7670.0, 0, 0])
    r_cp = np.array([0.0, 0.0, 0.02])
    rho, cd_area = 3e-12, 2.2 * 0.034
    torque = aero_torque(np.eye(3), v_orb, rho, cd_area, r_cp)
    drag_force_b = -0.5 * rho * cd_area * v_orb @ v_orb * (v_orb / np.linalg.norm(v_orb))
    np.testing.assert_allclose(torque, np.cross(r_cp, drag_force_b), rtol=1e-14)
    assert exponential_density_kg_m3(400e3 + 58515.0, 3.725e-12, 400e3, 58515.0) == pytest.approx(
        3.725e-12 / np.e
    )


def test_gravity_gradient_stabilises_a_long_body_about_the_vertical(seed):
    """Start near the stable gravity-gradient attitude (long z axis vertical, at the orbital
    rate): the libration stays small over an orbit, where a tumbling body would not."""
    w0 = 2 * np.pi / seed.orbit.period_s
    sc = with_overrides(
        seed,
        torques={"aerodynamic": False},
        initial={
            "q_orb2b": tuple(quat_from_axis_angle(np.array([1.0, 0, 0]), np.radians(5))),
            "omega_b_rad_s": (0.0, w0 * np.cos(np.radians(5)), -w0 * np.sin(np.radians(5))),
        },
    )
    tp = TruthPropagator(sc)
    worst = 0.0
    for t in np.linspace(0, sc.orbit.period_s, 100)[1:]:
        tp.advance_to(t)
        z_b_in_orb = dcm_orb2b(tp.state[6:10]).T @ np.array([0.0, 0, 1])
        worst = max(worst, np.degrees(np.arccos(np.clip(z_b_in_orb[2], -1, 1))))
    assert worst < 10.0
