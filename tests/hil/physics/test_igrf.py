"""The compiled IGRF-14 against ppigrf, the tilted dipole, scipy's Legendre functions and
Maxwell's equations."""

from datetime import UTC, datetime, timedelta, timezone
from math import factorial

import numpy as np
import ppigrf
import pytest
from scipy.special import lpmv

from hil.physics.geomag import R_GEOMAG_REF_M, dipole_field, igrf_dipole_ecef
from hil.physics.igrf import (
    MAX_DEGREE,
    decimal_year_utc,
    field_ecef_nt,
    field_ecef_nt_into,
    field_ecef_nt_many,
    field_rtp_nt,
    gauss_coefficients_nt,
    igrf14,
    new_field_work,
    read_shc,
    schmidt_legendre_into,
)

R_LEO_M = 6771e3


def _ecef(r_m: np.ndarray, colat_rad: np.ndarray, lon_rad: np.ndarray) -> np.ndarray:
    st, ct = np.sin(colat_rad), np.cos(colat_rad)
    return r_m[..., None] * np.stack([st * np.cos(lon_rad), st * np.sin(lon_rad), ct], axis=-1)


def _rtp_to_ecef(b_r, b_t, b_p, colat_rad, lon_rad) -> np.ndarray:
    """(B_r, B_θ south, B_φ east) to ECEF through the local unit vectors r̂, θ̂, φ̂."""
    ct, st, cp, sp = np.cos(colat_rad), np.sin(colat_rad), np.cos(lon_rad), np.sin(lon_rad)
    r_hat = np.stack([st * cp, st * sp, ct], axis=-1)
    t_hat = np.stack([ct * cp, ct * sp, -st], axis=-1)
    p_hat = np.stack([-sp, cp, np.zeros_like(sp)], axis=-1)
    return b_r[..., None] * r_hat + b_t[..., None] * t_hat + b_p[..., None] * p_hat


def _random_positions(rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Radii 0–1000 km above the reference sphere, uniform over the sphere, and one in ten
    within 1° of a pole (down to 1e-4°: ppigrf divides by sin θ, so not on it)."""
    r_m = R_GEOMAG_REF_M + rng.uniform(0.0, 1000e3, k)
    colat = np.arccos(rng.uniform(-1.0, 1.0, k))
    near = rng.random(k) < 0.1
    off = np.radians(10.0 ** rng.uniform(-4.0, 0.0, k))
    colat[near] = np.where(rng.random(near.sum()) < 0.5, off[near], np.pi - off[near])
    lon = rng.uniform(-np.pi, np.pi, k)
    return r_m, colat, lon


def _ppigrf_year(when: datetime) -> float:
    """The decimal year whose IGRF weights are ppigrf's: ppigrf interpolates linearly in
    seconds between its epochs' datetimes, IGRF in decimal years (≤ 0.002 yr apart)."""
    start = datetime(when.year - when.year % 5, 1, 1)
    return start.year + 5 * ((when - start) / (datetime(start.year + 5, 1, 1) - start))


def test_the_field_matches_ppigrf_to_a_nanotesla_at_1000_positions_over_2020_to_2030():
    # 20 random dates with 50 random positions each: ppigrf rereads its file at each call and
    # evaluates every position at every date it is given.
    rng = np.random.default_rng(14)
    start = datetime(2020, 1, 1)
    span_s = (datetime(2030, 1, 1) - start).total_seconds()
    for _ in range(20):
        when = start + timedelta(seconds=float(rng.uniform(0.0, span_s)))
        r_m, colat, lon = _random_positions(rng, 50)
        b_r, b_t, b_p = (c[0] for c in ppigrf.igrf_gc(r_m / 1e3, np.degrees(colat), np.degrees(lon), when))
        expected = _rtp_to_ecef(b_r, b_t, b_p, colat, lon)
        r_ecef = _ecef(r_m, colat, lon)
        got = field_ecef_nt_many(r_ecef, *gauss_coefficients_nt(decimal_year_utc(when)), MAX_DEGREE)
        assert np.abs(got - expected).max() <= 1.0, when
        # the synthesis alone, with ppigrf's weights: to rounding
        same_weights = field_ecef_nt_many(r_ecef, *gauss_coefficients_nt(_ppigrf_year(when)), MAX_DEGREE)
        assert np.abs(same_weights - expected).max() <= 1e-6, when


def test_one_position_many_positions_into_a_workspace_and_spherical_agree():
    rng = np.random.default_rng(1)
    r_m, colat, lon = _random_positions(rng, 20)
    r = _ecef(r_m, colat, lon)
    work = new_field_work(MAX_DEGREE)  # one workspace for every degree up to 13
    for degree in (13, 7, 1):
        g, h = gauss_coefficients_nt(2026.3, degree)
        many = field_ecef_nt_many(r, g, h, degree)
        out = np.full(3, np.nan)
        for i in range(r.shape[0]):
            np.testing.assert_array_equal(field_ecef_nt(r[i], g, h, degree), many[i])
            field_ecef_nt_into(out, r[i], g, h, degree, work)
            np.testing.assert_array_equal(out, many[i])
            b_r, b_t, b_p = field_rtp_nt(r_m[i], colat[i], lon[i], g, h, degree)
            expected = _rtp_to_ecef(np.array(b_r), np.array(b_t), np.array(b_p), colat[i], lon[i])
            np.testing.assert_allclose(many[i], expected, rtol=1e-12, atol=1e-8)


def test_degree_one_is_the_tilted_dipole_of_geomag():
    g, h = gauss_coefficients_nt(2024.0)
    k_ecef, b0_t = igrf_dipole_ecef(g[1, 0], g[1, 1], h[1, 1])
    rng = np.random.default_rng(2)
    r = _ecef(*_random_positions(rng, 200))
    got = field_ecef_nt_many(r, g, h, 1)
    for i in range(r.shape[0]):
        expected = dipole_field(r[i], k_ecef, b0_t, R_GEOMAG_REF_M) * 1e9
        np.testing.assert_allclose(got[i], expected, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_field_on_the_axis_is_finite_and_the_limit_from_every_meridian(sign):
    g, h = gauss_coefficients_nt(2025.5)
    on_axis = field_ecef_nt(np.array([0.0, 0.0, sign * R_LEO_M]), g, h, MAX_DEGREE)
    assert np.all(np.isfinite(on_axis))
    assert np.linalg.norm(on_axis) > 30e3
    colat = 1e-9 if sign > 0 else np.pi - 1e-9  # 6 mm off the axis
    for lon in np.radians([0.0, 73.0, 180.0, -120.0]):
        near = _ecef(np.array(R_LEO_M), np.array(colat), np.array(lon))
        np.testing.assert_allclose(field_ecef_nt(near, g, h, MAX_DEGREE), on_axis, atol=1e-3)


def test_the_field_is_divergence_and_curl_free():
    g, h = gauss_coefficients_nt(2027.0)
    rng = np.random.default_rng(3)
    r_m, colat, lon = _random_positions(rng, 6)
    step = 10.0  # m: the field varies on ~r/13 ≈ 500 km
    for r in _ecef(r_m, colat, lon):
        jac = np.empty((3, 3))
        for j in range(3):
            e = np.zeros(3)
            e[j] = step
            plus, minus = field_ecef_nt(r + e, g, h, MAX_DEGREE), field_ecef_nt(r - e, g, h, MAX_DEGREE)
            jac[:, j] = (plus - minus) / (2 * step)
        scale = np.abs(jac).max()
        assert abs(np.trace(jac)) < 1e-7 * scale
        np.testing.assert_allclose(jac, jac.T, atol=1e-7 * scale)


def test_the_degree_truncates_the_expansion_and_degree_13_adds_little():
    g, h = gauss_coefficients_nt(2026.0)
    rng = np.random.default_rng(4)
    r = _ecef(*_random_positions(rng, 100))
    full = field_ecef_nt_many(r, g, h, 13)
    twelve = field_ecef_nt_many(r, g, h, 12)
    g0, h0 = g.copy(), h.copy()
    g0[13], h0[13] = 0.0, 0.0
    np.testing.assert_allclose(field_ecef_nt_many(r, g0, h0, 13), twelve, rtol=1e-13, atol=1e-9)
    last = np.linalg.norm(full - twelve, axis=1)
    assert np.all(last > 0.0)
    assert np.all(last < 1e-3 * np.linalg.norm(full, axis=1))  # ~a nT of ~40,000 at the surface


def _legendre(theta: float, n_max: int = MAX_DEGREE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p, dp, p_sin = (np.full((n_max + 1, n_max + 1), np.nan) for _ in range(3))
    schmidt_legendre_into(np.cos(theta), np.sin(theta), n_max, p, dp, p_sin)
    return p, dp, p_sin


def test_the_legendre_functions_are_schmidt_s_and_their_derivative_is_d_by_d_theta():
    d = 1e-6
    for theta in (1e-3, 0.4, 1.3, np.pi / 2, 2.9):
        p, dp, p_sin = _legendre(theta)
        dp_numeric = (_legendre(theta + d)[0] - _legendre(theta - d)[0]) / (2 * d)
        for n in range(MAX_DEGREE + 1):
            for m in range(n + 1):
                # scipy's lpmv carries the Condon–Shortley phase (−1)^m; Schmidt's drops it
                norm = np.sqrt((1 if m == 0 else 2) * factorial(n - m) / factorial(n + m))
                expected = (-1) ** m * norm * lpmv(m, n, np.cos(theta))
                assert p[n, m] == pytest.approx(expected, rel=1e-10, abs=1e-14), (n, m)
                assert dp[n, m] == pytest.approx(dp_numeric[n, m], rel=1e-6, abs=1e-7), (n, m)
                if m > 0:
                    assert p_sin[n, m] == pytest.approx(p[n, m] / np.sin(theta), rel=1e-10), (n, m)


def test_coefficients_are_the_file_s_at_the_epochs_and_linear_between():
    model = igrf14()
    assert model.degree == 13 and model.epochs_yr[0] == 1900.0 and model.epochs_yr[-1] == 2030.0
    g, h = gauss_coefficients_nt(2020.0)
    # IGRF-14's DGRF 2020 (Alken et al. 2025, Table 2), as published
    assert (g[1, 0], g[1, 1], h[1, 1]) == (-29403.41, -1451.37, 4653.35)
    assert h[1, 0] == 0.0 and g.shape == (14, 14)
    g_2025 = gauss_coefficients_nt(2025.0)[0][1, 0]
    assert g_2025 == -29350.0
    sv = 12.6  # nT/yr, IGRF-14's predicted g10 SV for 2025–2030
    assert gauss_coefficients_nt(2027.5)[0][1, 0] == pytest.approx(g_2025 + 2.5 * sv, abs=1e-9)
    assert gauss_coefficients_nt(2033.0)[0][1, 0] == pytest.approx(g_2025 + 8 * sv, abs=1e-9)
    assert gauss_coefficients_nt(2022.5, degree=5)[0].shape == (6, 6)


def test_coefficients_refuse_dates_before_1900_and_degrees_beyond_13():
    with pytest.raises(ValueError, match="IGRF starts at 1900"):
        gauss_coefficients_nt(1899.9)
    with pytest.raises(ValueError, match="degree must be 1 to 13"):
        gauss_coefficients_nt(2025.0, degree=14)


def test_the_decimal_year_is_the_inverse_of_ppigrf_s():
    from ppigrf.ppigrf import yearfrac_to_datetime

    assert decimal_year_utc(datetime(2024, 7, 2)) == 2024.5  # day 183 of 366
    assert decimal_year_utc(datetime(2025, 1, 1)) == 2025.0
    assert decimal_year_utc(datetime(2025, 1, 1, 2, tzinfo=timezone(timedelta(hours=2)))) == 2025.0
    assert decimal_year_utc(datetime(2026, 3, 1, tzinfo=UTC)) == 2026 + 59 / 365
    for year in (2023.0, 2024.25, 2027.913, 2029.999):
        (when,) = yearfrac_to_datetime([year])
        assert decimal_year_utc(when) == pytest.approx(year, abs=1e-9)


def test_a_file_that_is_not_shc_is_refused_with_its_name(tmp_path):
    bad = tmp_path / "bad.shc"
    bad.write_text("# comment\n1 1 2 2 1\n2020.0 2025.0\n1 0 -29000\n")
    with pytest.raises(ValueError, match=r"bad\.shc is not a \.shc"):
        read_shc(bad)
    short = tmp_path / "short.shc"
    short.write_text("1 1 2 2 1\n2020.0 2025.0\n1 0 -29000 -28990\n1 1 -1400 -1390\n")
    with pytest.raises(ValueError, match="2 coefficients, 3 expected"):
        read_shc(short)
