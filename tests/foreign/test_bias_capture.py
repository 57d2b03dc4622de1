"""bias-1200.log (tests/data/foreign/, a copy of ../shared/foreign/'s), from an independent
simulator: boards with a gyro bias of 0.1 deg/s per axis (random walk 2e-6 rad/s/√s) and 2 µT
of hard iron per axis that the calibration in its JSON misses. The flight filter, built from
that JSON alone, must find both."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import FOREIGN, assert_gyro_and_field_agree, foreign_filter, foreign_truth

from estimator.metrics import CONVERGED_DEG, convergence_time_s, errors_against_truth
from estimator.rows import (
    GYRO_BIAS,
    MAG_OFFSET,
    ROW,
    SIGMA_GYRO_BIAS,
    SIGMA_MAG_OFFSET,
    read_rows,
)
from hil.app.replay import replay_capture


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    out = tmp_path_factory.mktemp("bias")
    done = replay_capture(FOREIGN / "bias-1200.log", foreign_filter("bias-1200"), out=out, rerun_target=None)
    return read_rows(out / "estimates.csv"), done.summary["bus"]["estimator"]


def test_the_flight_filter_converges_within_600_s_and_stays_below_2_deg(replayed):
    rows, _ = replayed
    truth = foreign_truth("bias-1200")
    err = errors_against_truth(rows, truth)
    t_conv = convergence_time_s(err.t_s, err.attitude_deg)
    assert t_conv <= 600.0, t_conv
    after = err.t_s > t_conv
    assert err.attitude_deg[after].max() < CONVERGED_DEG


def test_it_finds_the_gyro_bias_and_the_hard_iron_by_the_end(replayed):
    rows, _ = replayed
    truth = foreign_truth("bias-1200")
    last = rows[-1]
    b_g = np.array([np.interp(last[ROW.t_s], truth["t_s"], truth[f"gyro_bias_{a}_rad_s"]) for a in "xyz"])
    b_m = np.array([truth[f"mag_offset_{a}_ut"][-1] for a in "xyz"])
    bias_err_deg_s = np.degrees(np.abs(last[GYRO_BIAS] - b_g))
    offset_err_ut = np.abs(last[MAG_OFFSET] - b_m)
    assert bias_err_deg_s.max() <= 0.01, (bias_err_deg_s, np.degrees(last[SIGMA_GYRO_BIAS]))
    assert offset_err_ut.max() <= 0.1, (offset_err_ut, last[SIGMA_MAG_OFFSET])
    # and the filter's own 1-σ says so: each error within 3σ
    assert (np.radians(bias_err_deg_s) < 3 * last[SIGMA_GYRO_BIAS]).all()
    assert (offset_err_ut < 3 * last[SIGMA_MAG_OFFSET]).all()
    assert math.isfinite(last[ROW.sigma_att_deg])


def test_the_gyro_and_the_field_agree_throughout(replayed):
    """Its gyro's bias of 0.17 deg/s (which the check does not take off) is within the allowance."""
    assert_gyro_and_field_agree(*replayed)
