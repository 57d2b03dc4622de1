"""What the estimator refuses before the filter and guards before the bus: readings no working
board can produce, a state that is no longer an estimate (published as a FAULT, never
encoded), and timestamps that cannot be real (dropped, not a restart)."""

import dataclasses
import itertools
import math

import numpy as np
import pytest
from helpers import decoded_instants, feed, feed_one

from estimator.core import Estimator
from estimator.metrics import errors_against_truth
from estimator.node import RowCollector
from estimator.rows import ROW, csv_columns
from hil.app.pipeline import warm_start_from_truth
from hil.config.filter import load_filter
from hil.config.scenario import with_overrides
from hil.icd.profile import icd_codec
from hil.icd.records import AttQuat, AttRate, AttStatus, Flags, GyroRate, MagField, Mode, ObcTime
from hil.io.truth_file import TruthInMemory


@pytest.fixture(scope="module")
def records(seed):
    """120 s of the seed scenario's decoded frames, and their truth."""
    tap = TruthInMemory()
    sc = with_overrides(seed, simulation={"duration_s": 120.0})
    recs = [r for _, rs in decoded_instants(sc, icd_codec(), truth_writer=tap) for r in rs]
    return sc, recs, tap.truth()


def run(sc, recs, cfg=None):
    rows = RowCollector()
    est = Estimator(cfg or load_filter(), warm_start=warm_start_from_truth(sc, seed=3), sinks=[rows])
    published = [p for rec in recs for p in feed(est, rec)]
    return est, rows.array(), published


def test_the_encoder_refuses_a_value_that_is_not_finite(codec):
    """NaN used to go on the bus as 0 (identity attitude, σ = 0): a flight computer would trust it."""
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match=r"ATT_QUAT\.QV_Y"):
            codec.encode_many(AttQuat, np.array([0.0, 1.0]), np.array([[0.1, 0.2, 0.3], [0.0, bad, 0.0]]), 7)
        with pytest.raises(ValueError, match="cannot encode"):
            codec.encode(AttStatus(0.0, 1, bad, 1e-3, 2, 0))


def test_readings_no_board_can_produce_are_refused_by_reason_and_flagged(records):
    """A field of 300 µT or 1 µT and a gyro jump of 1 rad/s in 0.1 s (each in a frame with a
    valid CRC) are refused, counted by reason and said in the next estimate's FLAGS; the
    filter goes on as if they had not come."""
    sc, recs, truth = records
    clean_est, clean_rows, _ = run(sc, recs)
    bad, targets = list(recs), {}
    for i, rec in enumerate(recs):
        if rec.timestamp_s > 60.0 and isinstance(rec, MagField) and "field_high" not in targets:
            targets["field_high"] = i
            bad[i] = dataclasses.replace(rec, field_ut=(150.0, 150.0, 150.0))
        elif rec.timestamp_s > 70.0 and isinstance(rec, MagField) and "field_low" not in targets:
            targets["field_low"] = i
            bad[i] = dataclasses.replace(rec, field_ut=(0.5, -0.5, 0.2))
        elif rec.timestamp_s > 80.0 and isinstance(rec, GyroRate) and "gyro" not in targets:
            targets["gyro"] = i
            bad[i] = dataclasses.replace(rec, rate_rad_s=tuple(v + 1.0 for v in rec.rate_rad_s))
    est, rows, published = run(sc, bad)
    assert est.counts["implausible_field"] == 2
    assert est.counts["implausible_gyro_step"] == 1
    assert est.counts["gyro_updates"] + est.counts["mag_updates"] == (
        clean_est.counts["gyro_updates"] + clean_est.counts["mag_updates"] - 3
    )
    flagged = [p for p in published if isinstance(p, AttStatus) and p.flags & Flags.MEAS_IMPLAUSIBLE]
    assert 1 <= len(flagged) <= 3 and all(p.mode != Mode.FAULT for p in flagged)
    err, err_clean = errors_against_truth(rows, truth), errors_against_truth(clean_rows, truth)
    late, late_clean = err.attitude_deg[-100:].mean(), err_clean.attitude_deg[-100:].mean()
    assert abs(late - late_clean) < 0.05 * late_clean  # three readings fewer of 2,400


def test_a_reading_that_repeats_a_jump_is_real_and_taken_one_frame_late(records):
    """The gyro's reference is the last reading used *or* the last one seen: a step the next
    reading confirms is taken, so one bad reading the filter used cannot lock the good out."""
    sc, recs, _ = records
    moved = [
        dataclasses.replace(r, rate_rad_s=tuple(v + 0.8 for v in r.rate_rad_s))
        if isinstance(r, GyroRate) and r.timestamp_s > 60.0
        else r
        for r in recs
    ]
    est, _, _ = run(sc, moved)
    assert est.counts["implausible_gyro_step"] == 1
    assert est.counts["gyro_updates"] > 500


def test_a_state_that_is_no_estimate_is_published_as_a_fault_and_the_filter_starts_again(records):
    """A covariance that is no longer positive definite (as NaN or an overflow would leave it):
    the next estimate due is ATT_STATUS alone (ICD: MODE FAULT, σ unknown, STATE_INVALID), its
    SEQ taken so a receiver sees the gap; the filter starts again and publishes estimates."""
    sc, recs, _ = records
    codec = icd_codec()
    est = Estimator(load_filter(), warm_start=warm_start_from_truth(sc, seed=3))
    half = len(recs) // 2
    before = [p for rec in recs[:half] for p in feed(est, rec)]
    p = est.bank[0].p
    p[0, 1] = p[1, 0] = 2.0 * math.sqrt(p[0, 0] * p[1, 1])  # symmetric, finite, not positive definite
    frames = []
    for rec in recs[half:]:
        out = feed_one(est, rec)
        frames += out.messages(codec)
    after = [codec.decode(m.arbitration_id, m.data, m.timestamp) for m in frames]
    assert est.counts["invalid_state_resets"] == 1 and est.counts["faults_published"] >= 1
    faults = [r for r in after if isinstance(r, AttStatus) and r.mode == Mode.FAULT]
    assert len(faults) == est.counts["faults_published"]
    fault = faults[0]
    assert fault.flags & Flags.STATE_INVALID and fault.sigma_att_deg == pytest.approx(65.535)
    assert fault.sigma_rate_rad_s == pytest.approx(0.065535)
    at = after.index(fault)
    assert not isinstance(after[at - 1], AttQuat | AttRate) or after[at - 1].seq != fault.seq  # alone
    statuses = [before[-1]] + [r for r in after if isinstance(r, AttStatus)]
    assert all((b.seq - a.seq) % 256 == 1 for a, b in itertools.pairwise(statuses))  # one SEQ each
    assert any(isinstance(r, AttStatus) and r.mode != Mode.FAULT and r.flags & Flags.RESET for r in after)
    assert isinstance(after[-1], AttStatus) and after[-1].mode in (Mode.CONVERGING, Mode.TRACKING)


@pytest.mark.parametrize("stamp", [math.nan, math.inf, 1e300, -1e9])
def test_one_frame_with_an_impossible_stamp_is_dropped_not_a_restart(records, stamp):
    """One valid frame stamped NaN, inf, 1e300 or −1e9 used to start the filter again (and
    NaN reached the rows' t_s): it is dropped and counted, and the filter runs on."""
    sc, recs, truth = records
    clean_est, clean_rows, _ = run(sc, recs)
    i = next(i for i, r in enumerate(recs) if isinstance(r, MagField) and r.timestamp_s > 60.0)
    bad = list(recs)
    bad[i] = dataclasses.replace(recs[i], timestamp_s=stamp)
    est, rows, _ = run(sc, bad)
    assert est.counts["bad_stamps"] + est.counts["off_stamps"] == 1
    assert est.counts.get("initialisations", 0) == clean_est.counts.get("initialisations", 0)
    assert est.counts.get("gap_resets", 0) == est.counts.get("restarts", 0) == 0
    assert np.isfinite(rows[:, csv_columns()]).all() and len(rows) == len(clean_rows) - 1
    err, err_clean = errors_against_truth(rows, truth), errors_against_truth(clean_rows, truth)
    assert err.attitude_deg[-100:].mean() < 1.1 * err_clean.attitude_deg[-100:].mean()


def test_a_real_pause_in_the_stamps_is_confirmed_by_the_next_frame_and_starts_again(records):
    """Every stamp and mission time 120 s later from the middle on (a capture paused beyond
    max_gap_s): the first frame after the pause is held, the next confirms it, and the filter
    starts again."""
    sc, recs, _ = records
    half = len(recs) // 2
    shifted = recs[:half] + [
        dataclasses.replace(r, timestamp_s=r.timestamp_s + 120.0, mission_time_s=r.mission_time_s + 120.0)
        if isinstance(r, ObcTime)
        else dataclasses.replace(r, timestamp_s=r.timestamp_s + 120.0)
        for r in recs[half:]
    ]
    est, rows, _ = run(sc, shifted)
    assert est.counts["gap_resets"] == 1
    assert rows[-1, ROW.t_s] > 200.0
