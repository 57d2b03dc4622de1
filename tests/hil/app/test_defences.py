"""The estimator's defences against faults on the bus, each against the clean run of the
same scenario (the emulator's faults draw from their own random stream, so every other
frame is the clean run's)."""

import dataclasses
import math

import numpy as np
import pytest

from estimator.metrics import errors_against_truth
from estimator.rows import ROW, csv_columns
from hil.app.robustness import compare, fuzz, garbage_case, out_of_contract, run, run_case
from hil.config.faults import Fault
from hil.config.filter import load_filter
from hil.config.scenario import with_overrides
from hil.icd.profile import icd_codec
from hil.icd.records import AttQuat, AttRate, AttStatus, Flags, Mode

MODE, FLAGS = ROW.mode, ROW.flags
DEGRADED = Mode.DEGRADED
GYRO_STALE, MAG_STALE, MEAS_REJECTED, RESET = (
    Flags.GYRO_STALE,
    Flags.MAG_STALE,
    Flags.MEAS_REJECTED,
    Flags.RESET,
)


@pytest.fixture(scope="module")
def base(seed):
    return with_overrides(seed, simulation={"duration_s": 600.0})


@pytest.fixture(scope="module")
def clean(base):
    return run_case(base, load_filter(), icd_codec())


@pytest.fixture(scope="module")
def long_base(seed):
    """Long enough for a stuck sensor's slowest recovery (the control's cold restart)."""
    return with_overrides(seed, simulation={"duration_s": 900.0})


@pytest.fixture(scope="module")
def long_clean(long_base):
    return run_case(long_base, load_filter(), icd_codec())


def faulted(base, *faults):
    return run_case(dataclasses.replace(base, faults=faults), load_filter(), icd_codec())


def test_live_sensors_never_trip_the_repeat_check(base, clean):
    """The clean run's 12,000 readings of noisy boards: none taken for stuck, each used."""
    counts = clean[2]
    assert counts.get("stuck_gyro", 0) == counts.get("stuck_mag", 0) == 0
    assert counts["gyro_updates"] + counts["mag_updates"] >= 2 * 10 * 600 - 2


def test_a_frame_run_again_when_the_filter_starts_is_not_taken_for_a_repeat(seed):
    """The frame that starts the filter goes through the loop twice (before and after the
    start); with ``stuck_after = 1`` one repeat is enough to be stuck, so that second pass
    would drop it, and the readings after, if it counted."""
    cfg = load_filter()
    cfg = dataclasses.replace(cfg, service=dataclasses.replace(cfg.service, stuck_after=1))
    _, _, counts = run_case(with_overrides(seed, simulation={"duration_s": 30.0}), cfg, icd_codec())
    assert counts["initialisations"] == 1
    assert counts.get("stuck_gyro", 0) == counts.get("stuck_mag", 0) == 0
    assert counts["gyro_updates"] + counts["mag_updates"] >= 2 * 10 * 30 - 2


def test_gyro_spikes_are_gated_one_for_one_and_leave_the_attitude_as_clean(base, clean):
    """0.2 rad/s spikes on 5 % of the gyro frames: each is turned away by the χ² gate
    (MEAS_REJECTED), none is used, and the attitude stays the clean run's."""
    run = faulted(
        base, Fault(kind="spike", sensor="gyro", start_s=200, end_s=400, probability=0.05, magnitude=0.2)
    )
    r = compare("spikes", run, clean, 200, 400, 600)
    rows, _, counts = run
    assert 60 < counts["gated_gyro"] < 140  # 2,000 gyro frames in the window at 5 %
    assert counts.get("divergence_resets", 0) == 0
    assert r.max_error_in_fault_deg < r.clean_error_after_deg + 0.5 and r.recovery_s == 0.0
    flagged = (rows[:, FLAGS].astype(int) & MEAS_REJECTED) != 0
    assert flagged.sum() >= 0.9 * counts["gated_gyro"]  # on the rows after each


def test_without_the_gate_the_same_spikes_pull_the_attitude_off(base, clean):
    """The control: the gate off (gate_nis = 0), the spikes are used and the error grows."""
    cfg = load_filter()
    cfg = dataclasses.replace(cfg, service=dataclasses.replace(cfg.service, gate_nis=0.0))
    spikes = Fault(kind="spike", sensor="gyro", start_s=200, end_s=400, probability=0.05, magnitude=0.2)
    run = run_case(dataclasses.replace(base, faults=(spikes,)), cfg, icd_codec())
    r = compare("spikes, no gate", run, clean, 200, 400, 600)
    assert run[2].get("gated_gyro", 0) == 0
    assert r.max_error_in_fault_deg > r.clean_error_after_deg + 1.0


def test_a_stuck_magnetometer_is_caught_by_its_repeats_and_not_used(seed, long_base, long_clean):
    """A magnetometer stuck for 100 s sends valid frames of one reading. From its
    ``stuck_after``-th repeat it is not used: MAG_STALE and DEGRADED once the stale timeout
    passes, the filter propagates on the gyro and the model meanwhile, nothing is reset, and
    its first fresh reading after brings the attitude back to the clean run's."""
    cfg = load_filter()
    run = faulted(long_base, Fault(kind="stuck", sensor="mag", start_s=150, end_s=250))
    r = compare("mag stuck", run, long_clean, 150, 250, 900)
    rows, _, counts = run
    window = 100 * int(seed.mag.rate_hz)  # the frames in [150, 250)
    assert counts["stuck_mag"] == window - cfg.service.stuck_after  # all but the first 20 of one reading
    assert counts.get("divergence_resets", 0) == 0  # none of it used long enough to pull the estimate off
    t, mode, flags = rows[:, ROW.t_s], rows[:, MODE].astype(int), rows[:, FLAGS].astype(int)
    caught = (t > 150 + cfg.service.stuck_after / seed.mag.rate_hz + cfg.service.stale_timeout_s + 0.2) & (
        t < 250
    )
    assert np.all(mode[caught] == DEGRADED) and np.all(flags[caught] & MAG_STALE)
    assert np.all(mode[t > 252] != DEGRADED)
    assert r.recovery_s < 15.0 and r.error_after_deg < r.clean_error_after_deg + 0.5, r


def test_without_the_repeat_check_a_stuck_magnetometer_resets_the_filter_which_converges_again(
    long_base, long_clean
):
    """The control, ``stuck_after = 0``: the stuck readings are used, soon disagree with the
    estimate beyond the gate, the filter is declared diverged and reset (FLAGS RESET; from
    cold once resets of P alone do not bring it back), and only minutes after the sensor
    recovers is the attitude back to the clean run's (the clean run's readings never repeat,
    so it is the same run with or without the check)."""
    cfg = load_filter()
    cfg = dataclasses.replace(cfg, service=dataclasses.replace(cfg.service, stuck_after=0))
    stuck = Fault(kind="stuck", sensor="mag", start_s=150, end_s=250)
    run = run_case(dataclasses.replace(long_base, faults=(stuck,)), cfg, icd_codec())
    assert long_clean[2].get("stuck_gyro", 0) == long_clean[2].get("stuck_mag", 0) == 0
    r = compare("mag stuck, no repeat check", run, long_clean, 150, 250, 900)
    rows, _, counts = run
    assert counts.get("stuck_mag", 0) == 0
    assert counts["divergence_resets"] >= 1 and counts["gated_mag"] >= 20
    assert not math.isnan(r.recovery_s) and 30 < r.recovery_s < 450, r
    assert r.error_after_deg < r.clean_error_after_deg + 0.5
    assert np.all(np.isfinite(rows[:, csv_columns()]))  # the study filter's columns (it has no others)
    assert np.any(rows[:, FLAGS].astype(int) & RESET)


def test_a_silent_sensor_degrades_the_mode_and_the_filter_propagates_meanwhile(base, clean):
    run = faulted(base, Fault(kind="silent", sensor="gyro", start_s=200, end_s=230))
    rows = run[0]
    t, mode, flags = rows[:, ROW.t_s], rows[:, MODE].astype(int), rows[:, FLAGS].astype(int)
    silent = (t > 201.5) & (t < 230)  # the stale timeout is 1 s
    assert np.all(mode[silent] == DEGRADED) and np.all(flags[silent] & GYRO_STALE)
    assert np.all(mode[t > 232] != DEGRADED)
    r = compare("gyro silent", run, clean, 200, 230, 600)
    assert r.max_error_in_fault_deg < 5.0 and r.error_after_deg < r.clean_error_after_deg + 0.5


def test_a_million_random_frames_crash_nothing_and_are_all_counted(seed):
    """Random identifiers, lengths and payloads (half on the ICD's identifiers) among the
    boards' frames: no exception, no non-finite value anywhere, every frame counted."""
    fz = fuzz(with_overrides(seed, simulation={"duration_s": 120.0}), load_filter(), n_random=1_000_000)
    assert fz.crashes == 0 and fz.non_finite_rows == 0 and fz.state_finite
    assert fz.received == fz.random_frames + fz.sensor_frames
    assert fz.accepted + sum(fz.rejected.values()) == fz.received
    assert fz.accepted >= fz.sensor_frames  # the boards' frames all pass (a random one rarely does)


def test_the_flight_filter_s_gate_and_resets_work_on_its_12_states(seed):
    """The same control on the flight filter: the stuck readings pass the repeat check, fall
    beyond the gate, and the 12-state filter is reset (P to every state's start-up variance,
    the augmented estimates to zero) until the sensor recovers; nothing goes non-finite, and
    the attitude, the gyro bias and the hard iron come back (the boards have none: zero). It
    takes longer than the study's filter: the hard iron first absorbs part of the stuck field,
    and the attitude slides with it (measured: 120° off when the sensor recovers at 250 s,
    180° at 300 s, below 2° from ~1300 s; the path is chaotic: one reading refused as a step
    where the sensor recovers moved it from ~1000 s)."""
    from hil.resources import FLIGHT_FILTER

    cfg = load_filter(FLIGHT_FILTER)
    cfg = dataclasses.replace(cfg, service=dataclasses.replace(cfg.service, stuck_after=0))
    stuck = Fault(kind="stuck", sensor="mag", start_s=150, end_s=250)
    sc = dataclasses.replace(with_overrides(seed, simulation={"duration_s": 1500.0}), faults=(stuck,))
    rows, truth, counts = run_case(sc, cfg, icd_codec())
    assert (
        counts["gated_mag"] >= 20 and counts["divergence_resets"] + counts.get("divergence_restarts", 0) >= 1
    )
    assert np.all(np.isfinite(rows))  # every column: the flight filter has them all
    assert np.any(rows[:, FLAGS].astype(int) & RESET)
    err = errors_against_truth(rows, truth)
    assert err.attitude_deg[err.t_s > 1300].max() < 2.0
    last = rows[-1]
    assert np.abs(np.degrees(last[ROW.gyro_bias_x_rad_s : ROW.gyro_bias_z_rad_s + 1])).max() < 0.01
    assert np.abs(last[ROW.mag_offset_x_ut : ROW.mag_offset_z_ut + 1]).max() < 0.2


@pytest.fixture(scope="module")
def long_clean_run(long_base):
    return run(long_base, load_filter(), icd_codec())


@pytest.mark.parametrize("share", [0.2, 1.0])
def test_valid_crc_garbage_never_reaches_the_rows_or_the_bus_and_the_filter_recovers(
    long_base, long_clean_run, share
):
    """Random payloads with a valid CRC and SEQ on a share of the sensor frames for 120 s: they
    pass every check of the bus contract, so only plausibility stands between them and the
    filter. It used to make 60–79 % of the rows non-finite at 20 % and publish |qv| > 1.
    Now: no row non-finite, no frame out of the contract, at 20 % nearly every valid reading
    used and the error within 2× the clean run's; at 100 % the estimate coasts on the model and
    is back within 2× of the clean run's error within 60 s of the end (the `hil faults` case)."""
    g = garbage_case(long_base, load_filter(), icd_codec(), long_clean_run, share, 300.0, 420.0)
    assert g.garbage_frames > 0.9 * share * 2 * 10 * 120
    assert g.non_finite_rows == 0 and g.invalid_published == 0
    if share < 1.0:
        assert g.valid_used >= 0.95
        assert g.error_during_deg <= 2.0 * g.clean_error_during_deg
    assert g.recovery_s <= 60.0


def test_out_of_contract_counts_what_a_flight_computer_must_not_get():
    """The check behind the figures, on frames made by hand: it can fail."""
    quat, rate = AttQuat(0.0, 5, (0.8, 0.6, 0.1)), AttRate(0.0, 5, (0.0, 0.0, 0.0))
    fault = AttStatus(0.0, 5, 65.535, 0.065535, Mode.FAULT, 0x20)
    ok = AttStatus(0.0, 6, 1.0, 1e-3, Mode.TRACKING, 0)
    assert out_of_contract([quat]) == 1  # |qv|² = 1.01
    assert out_of_contract([AttQuat(0.0, 5, (0.6, 0.6, 0.1)), rate, fault]) == 2
    assert out_of_contract([fault, AttQuat(0.0, 6, (0.6, 0.6, 0.1)), rate, ok]) == 0
