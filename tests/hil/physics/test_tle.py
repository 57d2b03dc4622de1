"""The TLE parser, SGP4 in metres, TEME → ECEF, the ORB frame's rate, and the foreign SGP4 capture."""

import json
from pathlib import Path

import numpy as np
import pytest

from hil.physics.epoch import gmst_rad, gmst_rate_rad_s, julian_date, parse_epoch_utc
from hil.physics.orbit import MU_EARTH_M3_S2, dcm_eci2orb
from hil.physics.tle import (
    omega_orb_teme_orb,
    parse_tle,
    propagate_teme,
    teme_to_ecef,
    teme_to_ecef_one,
    tle_age_s,
    tle_checksum,
)

FOREIGN = Path(__file__).resolve().parents[2] / "data" / "foreign"
SKY = json.loads((FOREIGN / "sky-1200.json").read_text())
LINE1, LINE2 = SKY["tle1"], SKY["tle2"]
EPOCH = parse_epoch_utc(SKY["epoch"])


def _with(line: str, first_col: int, text: str) -> str:
    """``line`` with ``text`` written from 1-based column ``first_col``, its checksum made right."""
    edited = line[: first_col - 1] + text + line[first_col - 1 + len(text) :]
    return edited[:68] + str(tle_checksum(edited))


def test_the_checksum_is_the_one_printed_on_both_lines():
    assert tle_checksum(LINE1) == int(LINE1[68])
    assert tle_checksum(LINE2) == int(LINE2[68])
    # The ISS example of Wikipedia's "Two-line element set" article: checksums 7 and 7.
    iss1 = "1 25544U 98067A   08264.51782528 -.00002182  00000-0 -11606-4 0  2927"
    iss2 = "2 25544  51.6416 247.4627 0006703 130.5360 325.0288 15.72125391563537"
    assert (tle_checksum(iss1), tle_checksum(iss2)) == (7, 7)


def test_a_tle_parses_and_its_epoch_is_the_mission_epoch_minus_its_age():
    sat = parse_tle(LINE1, LINE2)
    assert sat.satnum == 99001 and sat.ecco == pytest.approx(0.0012)
    # TLE epoch 26100.25123456: day 100 of 2026 is 10 April; the mission epoch is 06:02:00.
    tle_seconds_into_day = 0.25123456 * 86400.0
    assert tle_age_s(sat, EPOCH) == pytest.approx((6 * 60 + 2) * 60 - tle_seconds_into_day, abs=1e-6)


@pytest.mark.parametrize(
    ("line1", "line2", "says"),
    [
        (LINE1[:-1] + str((int(LINE1[-1]) + 1) % 10), LINE2, "line 1's checksum is"),
        (LINE1, LINE2[:40] + "1" + LINE2[41:], "line 2's checksum is"),
        (LINE1[:60], LINE2, "line 1 has 60 characters"),
        (LINE2, LINE2, "line 1 must start with '1 '"),
        (LINE1, _with(LINE2, 9, "ninety.7"), "line 2 inclination \\(columns 9-16\\)"),
        (_with(LINE1, 54, " 2500x-3"), LINE2, "line 1 BSTAR drag term"),
        (LINE1, _with(LINE2, 3, "99002"), "name satellites '99001' and '99002'"),
        (LINE1, _with(LINE2, 53, " 0.00000000"), "error 2.*line 2 mean motion"),
        (LINE1, _with(LINE2, 27, "9912000"), "error 4.*eccentricity"),
    ],
)
def test_a_bad_tle_is_refused_in_one_line_naming_the_line_and_field(line1, line2, says):
    with pytest.raises(ValueError, match=says) as info:
        parse_tle(line1, line2)
    assert "\n" not in str(info.value)


def test_sgp4_positions_are_in_metres_on_the_orbit_the_mean_motion_gives():
    sat = parse_tle(LINE1, LINE2)
    t = np.linspace(0.0, 86400.0, 500)
    r, v = propagate_teme(sat, EPOCH, t)
    assert r.shape == v.shape == (500, 3)
    n_rad_s = 15.219 * 2 * np.pi / 86400.0  # line 2's mean motion, rev/day
    a_m = (MU_EARTH_M3_S2 / n_rad_s**2) ** (1 / 3)
    r_norm = np.linalg.norm(r, axis=1)
    np.testing.assert_allclose(r_norm, a_m, rtol=0.005)  # e = 0.0012 and J2's short-period terms
    vis_viva = MU_EARTH_M3_S2 * (2 / r_norm - 1 / a_m)
    np.testing.assert_allclose(np.sum(v**2, axis=1), vis_viva, rtol=0.005)
    incl = np.degrees(np.arccos(np.cross(r, v)[:, 2] / np.linalg.norm(np.cross(r, v), axis=1)))
    np.testing.assert_allclose(incl, 97.415, atol=0.1)


def test_propagating_to_minus_the_age_is_sgp4_at_the_tle_epoch():
    sat = parse_tle(LINE1, LINE2)
    r, v = propagate_teme(sat, EPOCH, -tle_age_s(sat, EPOCH))
    err, r0_km, v0_km_s = sat.sgp4_tsince(0.0)
    assert err == 0 and r.shape == (3,)
    np.testing.assert_allclose(r, np.array(r0_km) * 1e3, atol=1e-4)
    np.testing.assert_allclose(v, np.array(v0_km_s) * 1e3, atol=1e-7)


def test_a_decayed_orbit_fails_with_the_mission_time_and_sgp4s_reason():
    sat = parse_tle(LINE1, LINE2)
    with pytest.raises(ValueError, match=r"SGP4 fails at mission time 1000000000.000 s \(error 6"):
        propagate_teme(sat, EPOCH, np.array([0.0, 1.0e9]))


def test_teme_to_ecef_puts_the_direction_of_gmst_on_the_greenwich_meridian():
    t = np.array([0.0, 1234.5, 86400.0 * 3])
    theta = gmst_rad(EPOCH, t)
    r_teme = 7.0e6 * np.stack([np.cos(theta), np.sin(theta), np.full(3, 0.3)], axis=1)
    r_ecef, _ = teme_to_ecef(r_teme, np.zeros_like(r_teme), EPOCH, t)
    np.testing.assert_allclose(r_ecef, np.tile([7.0e6, 0.0, 2.1e6], (3, 1)), atol=1e-6)
    for k in range(3):
        np.testing.assert_allclose(teme_to_ecef_one(r_teme[k], float(theta[k])), r_ecef[k], atol=1e-6)


def test_the_ecef_velocity_is_the_time_derivative_of_the_ecef_position():
    # A point fixed in TEME seen from the turning Earth: v_ecef = d/dt (R3(θ(t)) r), here by
    # central differences (dt = 1 s: the truncation ω² dt² / 6 is ~1e-9 of |v|).
    r_teme = np.array([5.0e6, -4.0e6, 2.0e6])
    t, dt = 5000.0, 1.0
    r_plus, _ = teme_to_ecef(r_teme, np.zeros(3), EPOCH, t + dt)
    r_minus, _ = teme_to_ecef(r_teme, np.zeros(3), EPOCH, t - dt)
    _, v_ecef = teme_to_ecef(r_teme, np.zeros(3), EPOCH, t)
    np.testing.assert_allclose(v_ecef, (r_plus - r_minus) / (2 * dt), rtol=1e-8, atol=1e-7)
    assert np.linalg.norm(v_ecef) == pytest.approx(float(gmst_rate_rad_s(EPOCH, t)) * np.hypot(5e6, 4e6))


def _frame_rate_by_differences(sat, t: np.ndarray, dt: float = 0.1) -> np.ndarray:
    """ω of ORB in ORB axes from dA/dt = −[ω×] A, A built from SGP4's r, v at t ± dt."""

    def dcm(tt):
        r, v = propagate_teme(sat, EPOCH, tt)
        return np.array([dcm_eci2orb(a, b) for a, b in zip(r, v, strict=True)])

    a = dcm(t)
    w = -((dcm(t + dt) - dcm(t - dt)) / (2 * dt)) @ a.transpose(0, 2, 1)
    return np.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], axis=1)


def test_the_orb_frames_rate_is_its_rate_by_differences_with_the_out_of_plane_part():
    sat = parse_tle(LINE1, LINE2)
    t = np.linspace(0.0, 6000.0, 40)
    r, v = propagate_teme(sat, EPOCH, t)
    a = (propagate_teme(sat, EPOCH, t + 0.5)[1] - propagate_teme(sat, EPOCH, t - 0.5)[1]) / 1.0
    ours = omega_orb_teme_orb(r, v, a)
    numeric = _frame_rate_by_differences(sat, t)
    assert np.max(np.abs(ours[:, 2])) > 1e-7  # J2 turns the plane: the z part is there to be checked
    # They differ by SGP4's own v − dr/dt (≤ 2.4 cm/s over 7,000 km: ≤ 3.5e-9 rad/s).
    np.testing.assert_allclose(ours, numeric, atol=5e-9)
    np.testing.assert_allclose(ours[:, 2], numeric[:, 2], atol=2e-11)


# ------------------------------------------------------------------------- the foreign capture


def test_the_foreign_sgp4_capture_is_reproduced_from_its_tle_and_utc_epoch():
    truth = np.load(FOREIGN / "sky-1200-truth.npz")
    sat = parse_tle(LINE1, LINE2)
    r, v = propagate_teme(sat, EPOCH, truth["t"])
    assert np.max(np.linalg.norm(r - truth["r_teme"], axis=1)) < 1e-3  # measured: 0 (bit for bit)
    assert np.max(np.linalg.norm(v - truth["v_teme"], axis=1)) < 1e-6


def test_the_foreign_captures_orb_rate_is_the_exact_rate_of_the_r_v_frame():
    truth = np.load(FOREIGN / "sky-1200-truth.npz")
    sat = parse_tle(LINE1, LINE2)
    t = truth["t"][::200]
    r, v = propagate_teme(sat, EPOCH, t)
    a = (propagate_teme(sat, EPOCH, t + 0.5)[1] - propagate_teme(sat, EPOCH, t - 0.5)[1]) / 1.0
    w_foreign = truth["w_orb_frame"][::200]
    np.testing.assert_allclose(omega_orb_teme_orb(r, v, a), w_foreign, atol=3e-9)
    np.testing.assert_allclose(_frame_rate_by_differences(sat, t), w_foreign, atol=3e-10)


def test_the_epoch_goes_to_sgp4_as_a_whole_day_and_a_fraction():
    jd, fr = julian_date(EPOCH)
    assert jd == 2461140.5 and fr == pytest.approx((6 * 60 + 2) / 1440.0, abs=1e-16)
