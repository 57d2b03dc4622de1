"""The estimator against the truth: consistency (NEES), the 180° passage, and accuracy."""

import numpy as np
import pytest
from helpers import decoded_instants, feed, run_filter, warm_start_drawn
from scipy import stats

from estimator import kernel, measurement
from estimator.core import ClockMap, Estimator, WarmStart
from estimator.layout import XS
from estimator.metrics import convergence_time_s, errors_against_truth
from estimator.model import FilterModel
from estimator.rows import OMEGA, Q
from hil.app.pipeline import warm_start_from_truth
from hil.config.filter import load_filter
from hil.config.scenario import with_overrides
from hil.icd.profile import icd_codec
from hil.icd.records import AttQuat, AttStatus, Flags, GyroRate, MagField
from hil.physics.quaternion import quat_conj, quat_from_axis_angle, quat_mul


def test_nees_over_monte_carlo_runs_lies_in_its_chi_square_band(seed):
    """The filter's model equals the truth's (the seed scenario has no J2 and the filter takes
    its model from it); initial errors are drawn from P0. Over N runs the mean NEES at a
    given time must lie in the two-sided 99 % band of χ²(6N)/N."""
    n_runs, check_times = 12, (20.0, 60.0, 120.0)
    cfg = load_filter()
    nees = {t: [] for t in check_times}
    for run in range(n_runs):
        rng = np.random.default_rng(100 + run)
        sc = with_overrides(seed, simulation={"duration_s": max(check_times) + 0.2, "seed": 500 + run})
        warm = warm_start_drawn(sc, rng)
        pending = list(check_times)

        def check(est, tap, pending=pending, run_nees=nees):
            if pending and est.t_s >= pending[0]:
                h = est.best
                last = tap.latest()
                q_true = np.array([last[f"q{i}"] for i in range(4)])
                w_true = np.array([last[f"omega_{a}_rad_s"] for a in "xyz"])
                dq = quat_mul(quat_conj(kernel.attitude(h.x, h.q_ref)), q_true)
                dq = dq if dq[0] >= 0 else -dq
                e = np.concatenate([dq[1:], w_true - h.x[XS.rate]])
                run_nees[pending.pop(0)].append(e @ np.linalg.solve(h.p, e))

        run_filter(sc, cfg, warm, on_step=check)
    lo, hi = stats.chi2.ppf([0.005, 0.995], 6 * n_runs) / n_runs
    for t, values in nees.items():
        assert len(values) == n_runs
        assert lo < np.mean(values) < hi, (
            f"mean NEES {np.mean(values):.2f} at {t} s outside [{lo:.2f}, {hi:.2f}]"
        )


def test_an_attitude_through_180_degrees_from_the_orbital_frame_is_tracked(seed):
    """The truth starts 170° from ORB turning at 0.1 deg/s about the same axis, so it passes
    180° (q0 changes sign) about 100 s in; the estimate stays on it through the passage.
    The filter starts as the study's does, its state the attitude's own vector part relative
    to ORB (|qv| = 0.996 here), which has its singularity at 180°: only the reference
    attitude the filter moves after each update carries it through."""
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    q_start = quat_from_axis_angle(axis, np.radians(170.0))
    sc = with_overrides(
        seed,
        simulation={"duration_s": 200.0},
        initial={"q_orb2b": tuple(q_start), "omega_b_rad_s": tuple(axis * np.radians(0.1))},
    )
    warm = WarmStart(
        0.0,
        quat_mul(q_start, quat_from_axis_angle(np.array([1.0, 0, 0]), np.radians(2))),
        np.asarray(sc.initial.omega_b_rad_s),
        3.0,
        np.radians(0.05),
        study_state=True,
    )
    _, rows, truth = run_filter(sc, load_filter(), warm)
    assert truth["q0"].min() < 0 < truth["q0"].max(), "the truth did not pass 180°"
    errors = errors_against_truth(rows, truth)
    t, err = errors.t_s, errors.attitude_deg
    crossing = t[np.argmin(np.abs(np.interp(t, truth["t_s"], truth["q0"])))]
    assert 60 < crossing < 140
    # Never lost: within a few degrees once the first noisy updates are in (the study's
    # parametrisation makes the start uncertainty large this close to 180°), through the
    # passage, and converging on the far side of it.
    assert np.max(err[t > 10]) < 4.0
    assert np.max(err[np.abs(t - crossing) < 20]) < 3.0
    assert np.max(err[t > t[-1] - 5]) < 1.0


def test_a_warm_start_converges_within_the_study_s_time_and_accuracy(seed):
    sc = with_overrides(seed, simulation={"duration_s": 400.0, "seed": 7})
    _, rows, truth = run_filter(sc, load_filter(), warm_start_from_truth(sc, seed=3))
    errors = errors_against_truth(rows, truth)
    t, q_true, w_true = errors.t_s, errors.q_true, errors.omega_true_rad_s
    t_conv = convergence_time_s(t, errors.attitude_deg)
    assert t_conv <= 250.0
    # ⟨σ_q⟩ and ⟨σ_ω⟩ derived here again from MODEL.md, not by estimator.metrics
    after = t >= t_conv
    q_est, w_est = rows[:, Q], rows[:, OMEGA]
    sign = np.sign(np.sum(q_true * q_est, axis=1))[:, None]
    sigma_q = np.mean(np.sqrt(np.mean((q_true[:, 1:] - sign * q_est[:, 1:]) ** 2, axis=1))[after])
    sigma_w = np.mean(np.degrees(np.sqrt(np.mean((w_true - w_est) ** 2, axis=1)))[after])
    assert sigma_q <= 0.008 and sigma_w <= 0.039


def test_a_cold_start_finds_the_attitude_from_the_measurements_alone(seed):
    q_true0 = quat_from_axis_angle(np.array([-0.4, 0.9, 0.2]), np.radians(135.0))
    sc = with_overrides(
        seed, simulation={"duration_s": 400.0, "seed": 9}, initial={"q_orb2b": tuple(q_true0)}
    )
    est, rows, truth = run_filter(sc, load_filter(), None)
    assert len(est.bank) == 1 and est.counts["hypothesis_selected"] == 1
    errors = errors_against_truth(rows, truth)
    t, err = errors.t_s, errors.attitude_deg
    assert err[0] > 5  # it really did start far off
    assert convergence_time_s(t, err) < 300


def test_the_clock_map_follows_a_bus_that_runs_at_another_rate_and_offset():
    clock = ClockMap(window=8)
    for k in range(20):  # OBC_TIME every mission second, stamped by a bus clock running 2.5× fast
        clock.add(1.7e9 + 2.5 * k, float(k))
        if k >= 1:
            assert clock.mission_time(1.7e9 + 2.5 * (k + 0.4)) == pytest.approx(k + 0.4, abs=1e-6)


def test_a_saturated_reading_is_not_used_and_flags_meas_rejected(seed):
    """A gyro frame at the end of its range says only that the rate is beyond it."""
    sc = with_overrides(seed, simulation={"duration_s": 30.0})
    est = Estimator(load_filter())
    statuses = []
    for _, records in decoded_instants(sc, icd_codec()):
        for rec in records:
            if isinstance(rec, GyroRate) and rec.seq == 200:
                rec = GyroRate(rec.timestamp_s, rec.seq, (2.0, rec.rate_rad_s[1], rec.rate_rad_s[2]))
            statuses += [r for r in feed(est, rec) if isinstance(r, AttStatus)]
    assert est.counts["saturated_rejected"] == 1
    flagged = [s for s in statuses if s.flags & Flags.MEAS_REJECTED]
    assert len(flagged) == 1


def test_a_restart_of_the_boards_restarts_the_estimate(seed):
    """Mission time going back (the boards or the OBC restarted) starts the filter afresh
    instead of calling every later frame late."""
    sc = with_overrides(seed, simulation={"duration_s": 40.0})
    codec = icd_codec()
    est = Estimator(load_filter())
    published_per_run = []
    for run in range(2):
        before = est.published
        run_sc = with_overrides(sc, simulation={"seed": 10 + run})
        for _, records in decoded_instants(run_sc, codec, duration_s=40.0, timestamp_base_s=1000.0 * run):
            for rec in records:
                feed(est, rec)
        published_per_run.append(est.published - before)
    assert est.counts["restarts"] == 1
    assert est.counts["late"] < 5
    assert all(n > 350 for n in published_per_run)


def test_calibration_inverts_the_sensor_models_row_by_row_and_in_blocks():
    """The calibrated readings the service logs are the sensor models run backwards: for
    readings made by the filter's own h (gyro at several temperatures, magnetometer), the
    block form returns the body vectors that made them, and each row as the single form does."""
    m = FilterModel.from_config(load_filter())
    rng = np.random.default_rng(7)
    omega_b = rng.normal(0.0, 0.02, (5, 3))
    temps = np.array([-20.0, 0.0, 20.0, 45.0, 70.0])
    x = np.zeros(6)
    raw = np.empty((5, 3))
    for i in range(5):
        x[3:] = omega_b[i]
        drift = kernel.gyro_drift_rad_s(temps[i], m.gyro_alpha, m.gyro_ref_temp_degc)
        raw[i], _ = measurement.gyro_model(x, m.gyro_a_inv, drift)
    block = m.calibrated_gyro_rad_s(raw, temps)
    np.testing.assert_allclose(block, omega_b, atol=1e-15)
    for i in range(5):
        np.testing.assert_allclose(
            m.calibrated_gyro_rad_s(raw[i], temps[i]), block[i], rtol=1e-14, atol=1e-18
        )

    b_body = rng.normal(0.0, 30.0, (4, 3))
    raw_mag = b_body @ m.mag_m_inv.T + m.mag_x0_ut
    np.testing.assert_allclose(m.calibrated_mag_ut(raw_mag), b_body, atol=1e-12)
    np.testing.assert_allclose(m.calibrated_mag_ut(raw_mag[2]), b_body[2], atol=1e-12)


def run_restamped(seed, duration, restamp):
    """The seed scenario's frames, each instant's stamps changed in place by
    ``restamp(frames)`` (as a live bus would stamp them), through the receiver into an
    estimator: it, and each accepted record with what the estimator made of it."""
    sc = with_overrides(seed, simulation={"duration_s": duration})
    est = Estimator(load_filter())
    accepted = []
    for _, records in decoded_instants(sc, icd_codec(), duration_s=duration, restamp=restamp):
        for rec in records:
            accepted.append((rec, feed(est, rec)))
    return est, accepted


def test_estimates_keep_their_rate_when_the_bus_stamps_jitter(seed):
    """On a live bus the frames of each instant arrive late by a varying few ms (the boards'
    node wakes late, the kernel stamps on receipt), so the mission times of the steps
    jitter about the publish grid: still one estimate per 0.1 s slot, none lost, no burst."""
    rng = np.random.default_rng(3)

    def wake_late(frames):
        delay_s = rng.uniform(0.0, 0.03)  # the whole instant late by the same wake-up delay
        for msg in frames:
            msg.timestamp += delay_s

    est, accepted = run_restamped(seed, 60.0, wake_late)
    stamps = [r.timestamp_s for _, out in accepted for r in out if isinstance(r, AttQuat)]
    gaps = np.diff(stamps)
    assert est.counts["late"] == 0
    assert len(stamps) == pytest.approx(10 * (stamps[-1] - stamps[0]) + 1, abs=1)
    assert gaps.min() > 0.02 and gaps.max() < 0.18, (gaps.min(), gaps.max())  # the jitter, not a slot


def test_frames_delayed_one_by_one_are_used_and_only_a_stamp_that_runs_back_is_late(seed):
    """A slow node (the VM, a loaded lab PC) delays each frame by its own few ms and now and
    then stalls up to 0.2 s; the bus keeps their order. The clock fit then moves mission time
    back a few ms at some OBC_TIME frames, which is no fault of the next frame: every
    measurement is used. A frame stamped before the last one used (a capture whose time runs
    back) is late: counted and not used; one stamped beyond max_gap_s back is off the others."""
    rng = np.random.default_rng(5)
    last_s = -np.inf

    def slow_node(frames):
        nonlocal last_s
        for msg in frames:
            stall_s = rng.uniform(0.0, 0.2) if rng.random() < 0.02 else 0.0
            last_s = msg.timestamp = max(last_s + 1e-6, msg.timestamp + rng.exponential(0.01) + stall_s)

    est, accepted = run_restamped(seed, 120.0, slow_node)
    sensor = [rec for rec, _ in accepted if isinstance(rec, (GyroRate, MagField))]
    counts = est.counts
    assert counts["clock_frames_held"] > 0  # the stalls did move the fit
    assert counts["late"] == 0
    unused = counts["awaiting_temperature"] + counts["awaiting_both_sensors"]  # before the start
    assert counts["gyro_updates"] + counts["mag_updates"] == len(sensor) - unused
    t_before = est.t_s
    feed(est, sensor[-30])  # stamped 1.5 s back
    assert est.counts["late"] == 1 and est.t_s == t_before
    feed(est, sensor[0])  # stamped two minutes back
    assert est.counts["late"] == 1 and est.counts["off_stamps"] == 1 and est.t_s == t_before


def test_the_clock_map_starts_again_when_the_boards_clock_jumps_and_drops_a_lone_outlier():
    """OBC_TIME that jumps against the bus clock (a stalled sender resuming 3 s later) starts
    a new fit once a second frame confirms the new line, keeping the rate: from then the
    frames are mapped right at once, not after a window of frames that mixes both sides.
    A single frame that arrived late (an outlier) changes nothing."""
    clock = ClockMap(window=8)
    for k in range(10):  # 1.5× real time: mission = 1.5 (stamp − t0)
        clock.add(1.7e9 + k / 1.5, float(k))
    clock.add(1.7e9 + 10 / 1.5 + 0.3, 10.0)  # one frame 0.3 s late
    assert clock.mission_time(1.7e9 + 10.2 / 1.5) == pytest.approx(10.2, abs=1e-6)
    for k in range(11, 16):  # the sender stalled 3 s of bus time before mission second 11
        stamp = 1.7e9 + 3.0 + k / 1.5
        clock.add(stamp, float(k))
        if k > 11:
            assert clock.mission_time(stamp + 0.2 / 1.5) == pytest.approx(k + 0.2, abs=1e-6)
