"""The augmented states one at a time: boards with a constant residual the calibration misses
(drawn from the filter's own prior, so that P0 is true), everything else exact. Each estimate
must end within its 3-σ of the truth, far inside where it started, and over a Monte Carlo its
NEES (3 dof) must sit in the χ² band."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import run_filter, warm_start_drawn
from scipy import stats

from estimator.metrics import errors_against_truth
from hil.app.pipeline import warm_start_from_truth
from hil.config.filter import Estimate, load_filter
from hil.config.scenario import with_overrides
from hil.resources import FLIGHT_FILTER

N_RUNS, CHECK_TIMES_S = 12, (60.0, 240.0)


def filter_estimating(state: str):
    """The flight filter with only ``state`` on, as a constant (no random walk: the truth's is not)."""
    cfg = load_filter(FLIGHT_FILTER)
    noise = dataclasses.replace(cfg.noise, q_gyro_bias_per_s=0.0, q_mag_offset_per_s=0.0)
    return dataclasses.replace(cfg, estimate=Estimate(**{state: True}), noise=noise)


@pytest.mark.parametrize(
    ("state", "residual", "sigma0"),
    [
        ("gyro_bias", "gyro_bias_rad_s", "sigma_gyro_bias_rad_s"),
        ("mag_offset", "mag_offset_ut", "sigma_mag_offset_ut"),
    ],
)
def test_a_constant_residual_is_found_within_3_sigma_with_consistent_nees(seed, state, residual, sigma0):
    cfg = filter_estimating(state)
    s0 = getattr(cfg.init, sigma0)
    nees = {t: [] for t in CHECK_TIMES_S}
    for run in range(N_RUNS):
        rng = np.random.default_rng(700 + run)
        truth_b = rng.standard_normal(3) * s0
        sc = with_overrides(
            seed,
            simulation={"duration_s": max(CHECK_TIMES_S) + 0.2, "seed": 900 + run},
            residuals={residual: tuple(truth_b)},
        )
        warm = warm_start_drawn(sc, rng)
        pending = list(CHECK_TIMES_S)
        last = {}

        def check(est, tap, pending=pending, last=last, truth_b=truth_b):
            part = est.model.layout.part(state)
            h = est.best
            e = h.x[part] - truth_b
            last["e"], last["sigma"] = e, np.sqrt(np.diag(h.p)[part])
            if pending and est.t_s >= pending[0]:
                nees[pending.pop(0)].append(e @ np.linalg.solve(h.p[part, part], e))

        run_filter(sc, cfg, warm, on_step=check)
        assert (np.abs(last["e"]) < 3 * last["sigma"]).all(), (state, run, last)
        assert (last["sigma"] < 0.1 * s0).all(), (state, run, last["sigma"], s0)  # learnt, not the prior
    lo, hi = stats.chi2.ppf([0.005, 0.995], 3 * N_RUNS) / N_RUNS
    for t, values in nees.items():
        assert len(values) == N_RUNS
        assert lo < np.mean(values) < hi, (
            f"{state}: mean NEES {np.mean(values):.2f} at {t} s outside [{lo:.2f}, {hi:.2f}]"
        )


def test_on_exact_boards_the_flight_filter_is_within_1_5_times_the_study_filter_s_error(seed):
    """The study's scenario with no residuals: the flight filter estimates two states that are
    zero, and must not pay more than 1.5× the study filter's attitude error RMS for it (the
    same frames, the same warm start 10° and 0.05 deg/s off, errors after 300 s of 1200)."""
    sc = with_overrides(seed, simulation={"duration_s": 1200.0})
    warm = warm_start_from_truth(sc, seed=3)
    rms = {}
    for name, cfg in (("study", load_filter()), ("flight", load_filter(FLIGHT_FILTER))):
        _, rows, truth = run_filter(sc, cfg, warm)
        err = errors_against_truth(rows, truth)
        rms[name] = float(np.sqrt(np.mean(err.attitude_deg[err.t_s > 300.0] ** 2)))
    assert rms["flight"] <= 1.5 * rms["study"], rms
