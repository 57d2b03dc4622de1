"""The boards' wandering residuals: the random walk's statistics, and the emulator's truth
file and readings following it."""

from __future__ import annotations

import numpy as np
from helpers import decoded_instants
from scipy import stats

from hil.config.scenario import with_overrides
from hil.icd.profile import icd_codec
from hil.icd.records import GyroRate
from hil.io.truth_file import TruthInMemory
from sim_bus.residuals import WALK_STEP_S, RandomWalk


def test_the_walk_s_increments_have_variance_sigma_squared_dt_and_times_need_not_repeat():
    sigma, dt = 2e-6, 1.0
    walk = RandomWalk(np.array([1e-3, -1e-3, 0.0]), sigma, np.random.default_rng(5))
    t = np.arange(0.0, 20_000.0, dt)
    b = np.concatenate(
        [walk.at(t[i : i + 1000]) for i in range(0, len(t), 1000)]
    )  # in chunks, as the emulator asks
    assert np.allclose(b[0], [1e-3, -1e-3, 0.0])
    inc = np.diff(b, axis=0).ravel()
    n = len(inc)
    # n (s²/σ²dt) ~ χ²(n): the two-sided 99.9 % band
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], n) / n
    assert lo < np.var(inc) / (sigma**2 * dt) < hi
    assert abs(np.mean(inc)) < 4 * sigma * np.sqrt(dt / n)
    # the same walk asked at other times agrees on the grid points
    again = RandomWalk(np.array([1e-3, -1e-3, 0.0]), sigma, np.random.default_rng(5))
    grid = np.arange(0.0, 100.0, WALK_STEP_S)
    np.testing.assert_allclose(again.at(grid[::20]), b[:100], rtol=0, atol=1e-15)  # t = 0…99 s


def test_a_constant_residual_draws_nothing():
    rng = np.random.default_rng(1)
    walk = RandomWalk(np.array([1.0, 2.0, 3.0]), 0.0, rng)
    assert (walk.at(np.array([0.0, 5.0, 1e4])) == [1.0, 2.0, 3.0]).all()
    assert rng.standard_normal() == np.random.default_rng(1).standard_normal()


def test_the_truth_and_the_gyro_follow_the_walk_and_the_boards_noise_is_unchanged(seed):
    """A bias walk fast enough to see in 60 s: the truth's bias column wanders, the drift column
    includes it, and each gyro reading minus its no-walk twin is the walk at its time (the
    boards' noise draws are the same with or without it)."""
    codec = icd_codec()
    base = with_overrides(seed, simulation={"duration_s": 60.0})
    walking = with_overrides(base, residuals={"gyro_bias_rw_rad_s_sqrt_s": 1e-4})
    runs = {}
    for name, sc in (("still", base), ("walking", walking)):
        tap = TruthInMemory()
        rates = [
            (t, rec.rate_rad_s)
            for t, recs in decoded_instants(sc, codec, truth_writer=tap)
            for rec in recs
            if isinstance(rec, GyroRate)
        ]
        runs[name] = (tap.truth(), rates)
    still_truth, still_rates = runs["still"]
    walk_truth, walk_rates = runs["walking"]
    bias = np.column_stack([walk_truth[f"gyro_bias_{a}_rad_s"] for a in "xyz"])
    assert (np.column_stack([still_truth[f"gyro_bias_{a}_rad_s"] for a in "xyz"]) == 0).all()
    assert np.std(bias, axis=0).min() > 1e-5  # it wandered (σ√t ≈ 8e-4 rad/s at 60 s)
    drift_moved = np.column_stack(
        [walk_truth[f"gyro_drift_{a}_rad_s"] - still_truth[f"gyro_drift_{a}_rad_s"] for a in "xyz"]
    )
    np.testing.assert_allclose(drift_moved, bias, atol=1e-15)
    t = np.array([r[0] for r in walk_rates])
    moved = np.array([w[1] for w in walk_rates]) - np.array([s[1] for s in still_rates])
    expected = np.column_stack([np.interp(t, walk_truth["t_s"], bias[:, i]) for i in range(3)])
    np.testing.assert_allclose(moved, expected, atol=2**-14 + 2e-6)  # the frame's quantum, the truth's 10 Hz
