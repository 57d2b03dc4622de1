"""The verdict without the truth: its pieces against independent derivations, and on real
captures against what the truth says of them."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import FOREIGN, foreign_filter_file, run_hil

from estimator.verdict import lag1_autocorrelation, last_part


def test_the_lag1_autocorrelation_of_an_ar1_process_is_its_coefficient():
    rng = np.random.default_rng(7)
    for phi in (0.0, 0.5, 0.9):
        e = rng.standard_normal((20_000, 3))
        x = np.zeros_like(e)
        for k in range(1, len(e)):
            x[k] = phi * x[k - 1] + e[k]
        assert lag1_autocorrelation(x) == pytest.approx(phi, abs=0.03)


def test_the_last_part_is_a_quarter_of_a_long_run_and_a_minute_of_a_short_one():
    t = np.arange(0.0, 1200.0, 0.1)
    assert t[last_part(t)][0] == pytest.approx(900.0, abs=0.1)
    t = np.arange(0.0, 100.0, 0.1)
    assert t[last_part(t)][0] == pytest.approx(100.0 - 0.1 - 60.0, abs=0.11)


@pytest.fixture(scope="module")
def bias_runs(tmp_path_factory):
    """bias-1200 replayed with the default filter (the seed scenario's orbit: ~150° off the
    whole run against its truth) and with a filter of its own calibration (converges)."""
    tmp = tmp_path_factory.mktemp("verdict")
    own = foreign_filter_file("bias-1200", tmp / "own.toml")
    runs = {}
    for name, extra in (("default", ()), ("own", ("-f", own))):
        run = run_hil(
            "replay", FOREIGN / "bias-1200.log", *extra, "--rerun", "none", "-o", tmp / name, timeout_s=600
        )
        runs[name] = (run, json.loads((tmp / name / "summary.json").read_text()))
    return runs


def test_a_replay_with_the_wrong_orbit_and_calibration_is_failed_with_its_causes(bias_runs):
    run, summary = bias_runs["default"]
    assert run.rc == 1, run.err
    assert summary["verdict"]["verdict"] == "FAILED"
    assert "Likely causes: calibration" in run.err
    assert not summary["interrupted"]


def test_the_same_capture_with_its_own_filter_is_not_failed(bias_runs):
    run, summary = bias_runs["own"]
    assert run.rc == 0, run.err
    assert summary["verdict"]["verdict"] in ("HEALTHY", "SUSPECT")
    assert summary["verdict"]["tracking_share"] > 0.95
