"""The UTC epoch, its Julian date and GMST against Vallado's worked example and sgp4's own gstime."""

from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from sgp4.api import jday
from sgp4.propagation import gstime

from hil.physics.epoch import (
    GMST_EXAMPLE,
    gmst_iau82_rad,
    gmst_rad,
    gmst_rate_rad_s,
    julian_date,
    parse_epoch_utc,
)


def _wrap(angle_rad: np.ndarray) -> np.ndarray:
    return (np.asarray(angle_rad) + np.pi) % (2 * np.pi) - np.pi


def test_an_iso_utc_epoch_parses_with_z_or_a_zero_offset():
    want = datetime(2026, 3, 20, 12, 0, tzinfo=UTC)
    assert parse_epoch_utc("2026-03-20T12:00:00Z") == want
    assert parse_epoch_utc("2026-03-20T12:00:00+00:00") == want
    assert parse_epoch_utc("2026-04-10T06:02:00.000000Z") == datetime(2026, 4, 10, 6, 2, tzinfo=UTC)
    assert parse_epoch_utc("2026-03-20T12:00:00Z").utcoffset() == timedelta(0)


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("2026-03-20T12:00:00", "has no time zone"),
        ("2026-03-20T12:00:00+02:00", "is not UTC"),
        ("2026-03-20", "has no time of day"),
        ("2026-13-01T00:00:00Z", "month must be in 1..12"),
        ("20 March 2026 noon", "is not an ISO 8601 date and time"),
    ],
)
def test_a_bad_epoch_is_refused_in_one_line_that_names_the_problem(text, says):
    with pytest.raises(ValueError, match=says) as info:
        parse_epoch_utc(text, what="scenario epoch_utc")
    assert "\n" not in str(info.value)
    assert str(info.value).startswith("scenario epoch_utc")


def test_the_julian_date_matches_sgp4s_jday_in_two_parts():
    rng = np.random.default_rng(3)
    for _ in range(200):
        when = datetime(1950, 1, 1, tzinfo=UTC) + timedelta(seconds=float(rng.uniform(0, 3.2e9)))
        jd, fr = julian_date(when)
        ref_jd, ref_fr = jday(
            when.year, when.month, when.day, when.hour, when.minute, when.second + when.microsecond * 1e-6
        )
        assert jd == ref_jd and jd % 1 == 0.5
        assert fr == pytest.approx(ref_fr, abs=1e-15)


def test_gmst_reproduces_vallados_example_3_5():
    when, gmst_deg = GMST_EXAMPLE  # 1992-08-20 12:14 UT1 → 152.578787886°
    assert float(np.degrees(gmst_rad(when))) == pytest.approx(gmst_deg, abs=1e-7)


def test_gmst_agrees_with_sgp4s_independent_gstime_at_random_dates():
    rng = np.random.default_rng(11)
    jd = rng.uniform(2415020.5, 2488069.5, 2000)  # 1900 to 2100
    ours = gmst_iau82_rad(jd)
    theirs = np.array([gstime(x) for x in jd])
    assert np.max(np.abs(_wrap(ours - theirs))) < 1e-9
    assert np.all((ours >= 0) & (ours < 2 * np.pi))


def test_gmst_is_vectorised_over_mission_time_and_splits_the_date_without_loss():
    epoch = parse_epoch_utc("2026-04-10T06:02:00Z")
    t = np.linspace(0.0, 7 * 86400.0, 1001)
    jd, fr = julian_date(epoch)
    one_by_one = np.array([gmst_iau82_rad(jd, fr + x / 86400.0) for x in t])
    np.testing.assert_array_equal(gmst_rad(epoch, t), one_by_one)
    # sgp4's gstime takes a single float (~40 µs of resolution, 3e-9 rad): agreement to that.
    assert np.max(np.abs(_wrap(gmst_rad(epoch, t) - [gstime(jd + fr + x / 86400) for x in t]))) < 1e-8


def test_the_gmst_rate_is_the_derivative_of_gmst_and_one_sidereal_turn_per_sidereal_day():
    epoch = parse_epoch_utc("2026-04-10T06:02:00Z")
    t = np.array([0.0, 3.0e5, 3.0e7])
    dt = 10.0
    numeric = _wrap(gmst_rad(epoch, t + dt) - gmst_rad(epoch, t - dt)) / (2 * dt)
    np.testing.assert_allclose(gmst_rate_rad_s(epoch, t), numeric, rtol=1e-9)
    assert float(gmst_rate_rad_s(epoch)) == pytest.approx(2 * np.pi / 86164.0905, rel=1e-8)
