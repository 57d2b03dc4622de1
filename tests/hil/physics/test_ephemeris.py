"""The tabulated SGP4 orbit interpolated at random times against SGP4 itself."""

import json
from pathlib import Path

import numpy as np
import pytest

from hil.physics.ephemeris import DEFAULT_STEP_S, hermite_rv, orbit_table
from hil.physics.epoch import parse_epoch_utc
from hil.physics.tle import omega_orb_teme_orb, parse_tle, propagate_teme

SKY = json.loads((Path(__file__).resolve().parents[2] / "data" / "foreign" / "sky-1200.json").read_text())
SAT = parse_tle(SKY["tle1"], SKY["tle2"])
EPOCH = parse_epoch_utc(SKY["epoch"])
DAY_S = 86400.0


def _interpolated(table, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    out = [table.at(x) for x in t]
    return tuple(np.array([o[k] for o in out]) for k in range(3))  # type: ignore[return-value]


def _worst(table, t: np.ndarray) -> tuple[float, float]:
    r, v, _ = _interpolated(table, t)
    r_ref, v_ref = propagate_teme(SAT, EPOCH, t)
    return float(np.max(np.linalg.norm(r - r_ref, axis=1))), float(np.max(np.linalg.norm(v - v_ref, axis=1)))


def test_the_default_table_holds_a_day_of_orbit_within_10_cm_and_5_cm_per_s():
    table = orbit_table(SAT, EPOCH, 0.0, DAY_S)
    assert table.step_s == DEFAULT_STEP_S and table.t_end_s >= DAY_S
    t = np.random.default_rng(5).uniform(0.0, DAY_S, 1000)
    dr_m, dv_m_s = _worst(table, t)
    assert dr_m < 0.1  # measured 7.2 cm at 30 s; the bound the filter needs is 1 m
    assert dv_m_s < 0.05  # measured 3.6 cm/s: SGP4's own v − dr/dt (≤ 2.4 cm/s) sets the floor


def test_a_coarser_table_is_worse_by_its_truncation_error():
    t = np.random.default_rng(6).uniform(0.0, 20000.0, 300)
    dr_30, _ = _worst(orbit_table(SAT, EPOCH, 0.0, 20000.0, 30.0), t)
    dr_120, dv_120 = _worst(orbit_table(SAT, EPOCH, 0.0, 20000.0, 120.0), t)
    assert dr_120 > 1.0 and dv_120 > 0.1  # measured 5.7 m and 0.15 m/s over a day
    assert dr_120 > 20 * dr_30


def test_the_table_is_sgp4_at_its_nodes_and_nan_outside():
    table = orbit_table(SAT, EPOCH, -100.0, 1000.0, 25.0)
    k = 7
    r, v, _ = table.at(-100.0 + 25.0 * k)
    np.testing.assert_array_equal(r, table.r_teme_m[k])
    np.testing.assert_allclose(v, table.v_teme_m_s[k], rtol=1e-14)
    r_end, _, _ = table.at(table.t_end_s)
    np.testing.assert_array_equal(r_end, table.r_teme_m[-1])
    for t in (-100.001, table.t_end_s + 0.001, float("nan")):
        assert np.all(np.isnan(np.concatenate(table.at(t))))


def test_the_interpolated_velocity_is_the_derivative_of_the_interpolated_position():
    table = orbit_table(SAT, EPOCH, 0.0, 600.0)
    t, dt = 437.3, 1e-3
    r_plus = hermite_rv(
        t + dt, table.t0_s, table.step_s, table.r_teme_m, table.v_teme_m_s, table.a_teme_m_s2
    )[0]
    r_minus = hermite_rv(
        t - dt, table.t0_s, table.step_s, table.r_teme_m, table.v_teme_m_s, table.a_teme_m_s2
    )[0]
    np.testing.assert_allclose(table.at(t)[1], (r_plus - r_minus) / (2 * dt), atol=1e-5)


def test_the_tabulated_acceleration_gives_the_orb_frames_out_of_plane_rate():
    table = orbit_table(SAT, EPOCH, 0.0, DAY_S)
    t = np.random.default_rng(8).uniform(0.0, DAY_S, 300)
    r, v, a = _interpolated(table, t)
    r_ref, v_ref = propagate_teme(SAT, EPOCH, t)
    a_ref = (propagate_teme(SAT, EPOCH, t + 0.5)[1] - propagate_teme(SAT, EPOCH, t - 0.5)[1]) / 1.0
    w = omega_orb_teme_orb(r, v, a)
    w_ref = omega_orb_teme_orb(r_ref, v_ref, a_ref)
    assert np.max(np.abs(w_ref[:, 2])) > 1e-7
    np.testing.assert_allclose(w[:, 2], w_ref[:, 2], atol=2e-9)  # of ~4e-7 rad/s
    # |h|/r² through the interpolated v: its ≤ 4 cm/s over 7,000 km (measured 5e-9 rad/s).
    np.testing.assert_allclose(w[:, 1], w_ref[:, 1], atol=1e-8)


def test_a_table_needs_a_positive_step():
    with pytest.raises(ValueError, match="step_s > 0"):
        orbit_table(SAT, EPOCH, 0.0, 100.0, 0.0)
