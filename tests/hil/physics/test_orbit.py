"""The orbit against closed-form two-body results and the textbook J2 node regression."""

import numpy as np
import pytest

from hil.physics.dynamics import NO_EPHEMERIS, propagate_truth
from hil.physics.orbit import (
    J2_EARTH,
    MU_EARTH_M3_S2,
    R_EARTH_M,
    KeplerElements,
    dcm_eci2orb,
    gravity_accel_eci,
    kepler_rv_eci,
    omega_orb_eci_orb,
    orbital_period_s,
    solve_kepler,
    specific_energy_j_kg,
)

SEED_ORBIT = KeplerElements(6771e3, 0.004, *np.radians([51.64, 10.75, 75.14, 115.95]))


def test_kepler_equation_is_solved_to_machine_precision():
    m = np.linspace(-np.pi, 3 * np.pi, 2001)
    for e in (0.0, 0.004, 0.3, 0.9):
        e_anom = solve_kepler(m, e)
        assert np.max(np.abs(e_anom - e * np.sin(e_anom) - m)) < 4 * np.finfo(float).eps * 4 * np.pi


def test_period_and_energy_follow_from_the_semi_major_axis():
    a = SEED_ORBIT.semi_major_axis_m
    assert orbital_period_s(a) == pytest.approx(2 * np.pi * np.sqrt(a**3 / MU_EARTH_M3_S2), rel=1e-15)
    assert orbital_period_s(a) == pytest.approx(5544.85, abs=0.01)  # 92.4 min for a 393 km orbit
    r, v = kepler_rv_eci(SEED_ORBIT, np.linspace(0, 6000, 50))
    np.testing.assert_allclose(specific_energy_j_kg(r, v), -MU_EARTH_M3_S2 / (2 * a), rtol=1e-12)
    h = np.cross(r, v)
    np.testing.assert_allclose(h, np.broadcast_to(h[0], h.shape), rtol=1e-11)


def test_position_returns_after_one_period():
    period = orbital_period_s(SEED_ORBIT.semi_major_axis_m)
    r0, v0 = kepler_rv_eci(SEED_ORBIT, 0.0)
    r1, v1 = kepler_rv_eci(SEED_ORBIT, period)
    assert np.linalg.norm(r1 - r0) < 1e-4  # metres, out of 6.8e6
    assert np.linalg.norm(v1 - v0) < 1e-7


def test_elements_are_the_ones_given():
    r, v = kepler_rv_eci(SEED_ORBIT, 0.0)
    h = np.cross(r, v)
    inclination = np.degrees(np.arccos(h[2] / np.linalg.norm(h)))
    raan = np.degrees(np.arctan2(h[0], -h[1]))
    e_vec = np.cross(v, h) / MU_EARTH_M3_S2 - r / np.linalg.norm(r)
    assert inclination == pytest.approx(51.64)
    assert raan == pytest.approx(10.75)
    assert np.linalg.norm(e_vec) == pytest.approx(0.004, rel=1e-9)
    true_anomaly = np.degrees(np.arccos(np.dot(e_vec, r) / (np.linalg.norm(e_vec) * np.linalg.norm(r))))
    assert true_anomaly == pytest.approx(115.95)


def _propagate_orbit(x0, duration_s, step_s, j2):
    inertia = np.diag([0.04, 0.04, 0.007])
    return propagate_truth(
        x0,
        0.0,
        duration_s,
        step_s,
        inertia,
        np.linalg.inv(inertia),
        MU_EARTH_M3_S2,
        j2,
        R_EARTH_M,
        0.0,
        np.zeros(3),
        np.array([1e-12, 4e5, 6e4, R_EARTH_M]),
        0.0,
        NO_EPHEMERIS,
    )


def test_numerical_two_body_propagation_agrees_with_kepler():
    r0, v0 = kepler_rv_eci(SEED_ORBIT, 0.0)
    x0 = np.concatenate([r0, v0, [1.0, 0, 0, 0], [0.0, 0, 0]])
    period = orbital_period_s(SEED_ORBIT.semi_major_axis_m)
    x1 = _propagate_orbit(x0, period, 0.5, 0.0)
    r1, _ = kepler_rv_eci(SEED_ORBIT, period)
    assert np.linalg.norm(x1[0:3] - r1) < 0.01  # metres after a whole orbit


def test_j2_regresses_the_node_at_the_textbook_rate():
    r0, v0 = kepler_rv_eci(SEED_ORBIT, 0.0)
    x = np.concatenate([r0, v0, [1.0, 0, 0, 0], [0.0, 0, 0]])
    period = orbital_period_s(SEED_ORBIT.semi_major_axis_m)
    n_orbits = 15
    x1 = _propagate_orbit(x, n_orbits * period, 2.0, J2_EARTH)

    def raan(state):
        h = np.cross(state[0:3], state[3:6])
        return np.arctan2(h[0], -h[1])

    a, e, i = SEED_ORBIT.semi_major_axis_m, SEED_ORBIT.eccentricity, SEED_ORBIT.inclination_rad
    p = a * (1 - e**2)
    n = np.sqrt(MU_EARTH_M3_S2 / a**3)
    secular = -1.5 * n * J2_EARTH * (R_EARTH_M / p) ** 2 * np.cos(i)  # Vallado eq. 9-41
    assert raan(x1) - raan(x) == pytest.approx(secular * n_orbits * period, rel=0.03)


def test_orbital_frame_axes_and_its_rate_match_finite_differences_with_j2():
    r0, v0 = kepler_rv_eci(SEED_ORBIT, 0.0)
    x0 = np.concatenate([r0, v0, [1.0, 0, 0, 0], [0.0, 0, 0]])
    a_in2orb = dcm_eci2orb(r0, v0)
    np.testing.assert_allclose(a_in2orb @ (r0 / np.linalg.norm(r0)), [0, 0, 1], atol=1e-15)
    assert (a_in2orb @ v0)[0] > 0 and abs((a_in2orb @ v0)[1]) < 1e-9  # along-track, no normal part
    h = 0.5
    xp, xm = _propagate_orbit(x0, h, 0.05, J2_EARTH), x0.copy()
    x_minus = _propagate_orbit(x0, 2 * h, 0.05, J2_EARTH)  # centre the difference on t = h
    a_dot = (dcm_eci2orb(x_minus[0:3], x_minus[3:6]) - dcm_eci2orb(xm[0:3], xm[3:6])) / (2 * h)
    r, v = xp[0:3], xp[3:6]
    w = omega_orb_eci_orb(r, v, gravity_accel_eci(r, MU_EARTH_M3_S2, J2_EARTH, R_EARTH_M))
    w_cross = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    np.testing.assert_allclose(a_dot, -w_cross @ dcm_eci2orb(r, v), atol=1e-9)
    assert abs(w[2]) > 1e-8  # J2 makes the frame roll about the radial axis too
