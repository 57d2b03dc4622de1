import numpy as np
import pytest

from hil.physics.geomag import (
    R_GEOMAG_REF_M,
    axial_dipole_eci,
    dipole_field,
    igrf_dipole_ecef,
    tilted_dipole_eci,
)
from hil.physics.orbit import OMEGA_EARTH_RAD_S

B0_T = 29404.8e-9
R = 6771e3


def test_axial_dipole_at_the_equator_points_north_with_b0_over_r_cubed():
    k = axial_dipole_eci(-29404.8)
    b = dipole_field(np.array([R, 0, 0]), k, B0_T, R_GEOMAG_REF_M)
    expected = B0_T * (R_GEOMAG_REF_M / R) ** 3
    np.testing.assert_allclose(b, [0, 0, expected], rtol=1e-14, atol=1e-20)
    assert expected == pytest.approx(24.5e-6, rel=0.01)  # ~24.5 µT at 393 km


def test_axial_dipole_at_the_north_pole_points_down_with_twice_the_equatorial_field():
    k = axial_dipole_eci(-29404.8)
    b = dipole_field(np.array([0, 0, R]), k, B0_T, R_GEOMAG_REF_M)
    np.testing.assert_allclose(b, [0, 0, -2 * B0_T * (R_GEOMAG_REF_M / R) ** 3], rtol=1e-14)


def test_dipole_field_is_divergence_and_curl_free():
    rng = np.random.default_rng(4)
    k = igrf_dipole_ecef()[0]
    h = 1.0
    for _ in range(5):
        r = rng.standard_normal(3)
        r *= R / np.linalg.norm(r)
        jac = np.empty((3, 3))
        for j in range(3):
            e = np.zeros(3)
            e[j] = h
            jac[:, j] = (
                dipole_field(r + e, k, B0_T, R_GEOMAG_REF_M) - dipole_field(r - e, k, B0_T, R_GEOMAG_REF_M)
            ) / (2 * h)
        scale = np.abs(jac).max()
        assert abs(np.trace(jac)) < 1e-6 * scale
        np.testing.assert_allclose(jac, jac.T, atol=1e-6 * scale)


def test_tilted_dipole_is_igrf_s_and_turns_with_the_earth():
    k_ecef, b0 = igrf_dipole_ecef()
    assert b0 == pytest.approx(29.79e-6, rel=1e-3)
    # IGRF-13 2020 geomagnetic north pole, as published to 0.1°: 80.7° N, 72.7° W; the dipole
    # moment points to its antipode.
    lat = np.degrees(np.arcsin(-k_ecef[2]))
    lon = np.degrees(np.arctan2(-k_ecef[1], -k_ecef[0]))
    assert lat == pytest.approx(80.7, abs=0.15)
    assert lon == pytest.approx(-72.7, abs=0.15)
    quarter_day = (np.pi / 2) / OMEGA_EARTH_RAD_S
    k_later = tilted_dipole_eci(k_ecef, quarter_day, 0.0)
    np.testing.assert_allclose(k_later, [-k_ecef[1], k_ecef[0], k_ecef[2]], atol=1e-12)
