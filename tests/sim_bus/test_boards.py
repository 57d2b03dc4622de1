"""Both boards on a real python-can virtual bus, checked against the truth file.

The expected readings are computed here from the scenario's numbers with plain
numpy (the sensor equations of MODEL.md), independently of the board classes.
"""

import math
import time

import can
import numpy as np
import pytest
from helpers import emulate_to_capture

from hil.config.scenario import with_overrides
from hil.icd.receiver import Receiver
from hil.icd.records import GyroHk, GyroRate, HkStatus, MagField, MagHk, ObcTime
from hil.io.bus import open_bus, resolve_bus_config
from sim_bus.emulator import Emulator, run_on_bus


def run_capture(sc, codec, tmp_path, name, speed=None):
    """Run the emulator on a fresh virtual channel, recording it; return decoded records, truth."""
    summary, capture, truth = emulate_to_capture(sc, codec, tmp_path, name, speed=speed)
    rx = Receiver(codec)
    records = [r for r in map(rx.accept, can.LogReader(capture)) if r is not None]
    return summary, rx, records, truth


def by_type(records, cls):
    return [r for r in records if isinstance(r, cls)]


def mission_time(records):
    """Map frame timestamps to mission time through the OBC_TIME frames, as the ICD says."""
    clock = by_type(records, ObcTime)
    offset = np.median([c.timestamp_s - c.mission_time_s for c in clock])
    return lambda r: r.timestamp_s - offset


@pytest.fixture(scope="module")
def noiseless_run(noiseless, codec, tmp_path_factory):
    return run_capture(noiseless, codec, tmp_path_factory.mktemp("noiseless"), "noiseless")


def test_frames_arrive_at_the_configured_rates_with_consecutive_seq_and_valid_crc(noiseless, noiseless_run):
    summary, rx, records, _ = noiseless_run
    assert rx.stats.received == summary.frames_sent
    assert not rx.stats.rejected and not rx.stats.lost
    duration = noiseless.simulation.duration_s
    expected = {
        ObcTime: 1.0,
        GyroRate: noiseless.gyro.rate_hz,
        GyroHk: 1.0,
        MagField: noiseless.mag.rate_hz,
        MagHk: 1.0,
    }
    for cls, rate in expected.items():
        frames = by_type(records, cls)
        assert abs(len(frames) - duration * rate) <= 1, cls.FRAME
        stamps = np.array([f.timestamp_s for f in frames])
        np.testing.assert_allclose(np.diff(stamps), 1.0 / rate, atol=1e-5, err_msg=cls.FRAME)
        seqs = np.array([f.seq for f in frames])
        assert np.all(np.diff(seqs) % 256 == 1), cls.FRAME


def test_the_virtual_bus_keeps_sim_timestamps_faster_than_real_time(noiseless, noiseless_run):
    summary, _, records, _ = noiseless_run
    assert summary.wall_time_s < noiseless.simulation.duration_s  # (includes any numba compile)
    t = mission_time(records)
    assert t(by_type(records, GyroRate)[-1]) == pytest.approx(noiseless.simulation.duration_s, abs=1e-5)


def _truth_at(truth, t_s):
    i = int(np.argmin(np.abs(truth["t_s"] - t_s)))
    assert abs(truth["t_s"][i] - t_s) < 1e-4, f"no truth row at {t_s}"  # log stamps are µs
    return {k: v[i] for k, v in truth.items()}


def _vec(row, fmt):
    return np.array([row[fmt.format(a)] for a in "xyz"])


def test_gyro_frames_decode_to_the_gyro_model_applied_to_the_truth(noiseless, noiseless_run):
    _, _, records, truth = noiseless_run
    g, th = noiseless.gyro, noiseless.thermal
    a = np.array(g.misalignment)
    c = np.array(g.alpha_coeffs_rad_s)
    t_of = mission_time(records)
    for frame in by_type(records, GyroRate):
        t = t_of(frame)
        row = _truth_at(truth, t)
        t = row["t_s"]
        temp = th.mean_degc + th.amplitude_degc * math.sin(2 * math.pi * t / noiseless.orbit.period_s) + 3.0
        assert row["temp_gyro_degc"] == pytest.approx(temp, abs=1e-9)
        d = temp - g.alpha_ref_temp_degc
        expected = np.linalg.solve(a, _vec(row, "omega_{}_rad_s")) + c[0] + c[1] * d + c[2] * d * d
        np.testing.assert_allclose(frame.rate_rad_s, expected, atol=2**-15 + 1e-12)


def test_magnetometer_frames_decode_to_the_magnetometer_model_applied_to_the_truth(noiseless, noiseless_run):
    _, _, records, truth = noiseless_run
    m = np.array(noiseless.mag.calibration)
    t_of = mission_time(records)
    frames = by_type(records, MagField)
    for frame in frames:
        row = _truth_at(truth, t_of(frame))
        expected = np.linalg.solve(m, _vec(row, "b_b_{}_t") * 1e6) + np.array(noiseless.mag.offset_ut)
        np.testing.assert_allclose(frame.field_ut, expected, atol=0.0025 + 1e-9)
    assert 15 < np.linalg.norm(frames[0].field_ut) < 60  # µT: a LEO field


def test_the_truth_field_in_body_axes_follows_from_position_and_attitude(noiseless, noiseless_run):
    """B_B = A_orb2b A_in2orb B_ECI, with every piece rebuilt here from the truth columns."""
    truth = noiseless_run[3]
    for i in range(0, len(truth["t_s"]), 37):
        q0, q1, q2, q3 = (truth[f"q{k}"][i] for k in range(4))
        r = np.array([truth[f"r_eci_{a}_m"][i] for a in "xyz"])
        v = np.array([truth[f"v_eci_{a}_m_s"][i] for a in "xyz"])
        z = r / np.linalg.norm(r)
        y = np.cross(r, v) / np.linalg.norm(np.cross(r, v))
        a_in2orb = np.array([np.cross(y, z), y, z])
        # R(q) of a scalar-first Hamilton quaternion; the attitude matrix is its transpose.
        rq = np.array(
            [
                [q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3, 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)],
                [2 * (q1 * q2 + q0 * q3), q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3, 2 * (q2 * q3 - q0 * q1)],
                [2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3],
            ]
        )
        b0 = 29404.8e-9 * 6371.2e3**3
        k = np.array([0.0, 0.0, -1.0])
        rn = np.linalg.norm(r)
        b_eci = -(b0 / rn**5) * (k * rn**2 - 3 * np.dot(k, r) * r)
        np.testing.assert_allclose([truth[f"b_eci_{a}_t"][i] for a in "xyz"], b_eci, rtol=1e-9)
        np.testing.assert_allclose(
            [truth[f"b_b_{a}_t"][i] for a in "xyz"], rq.T @ a_in2orb @ b_eci, rtol=1e-8, atol=1e-15
        )


def test_housekeeping_reports_the_board_temperatures(noiseless, noiseless_run):
    _, _, records, truth = noiseless_run
    t_of = mission_time(records)
    for cls, column in ((GyroHk, "temp_gyro_degc"), (MagHk, "temp_mag_degc")):
        for hk in by_type(records, cls):
            assert hk.temp_degc == pytest.approx(_truth_at(truth, t_of(hk))[column], abs=0.005 + 1e-9)
            assert hk.status == 0


def test_saturation_and_overtemperature_set_the_next_housekeeping_status(noiseless, codec, tmp_path):
    sc = with_overrides(
        noiseless,
        simulation={"duration_s": 3.0},
        initial={"omega_b_rad_s": (2.5, 0.0, 0.0)},
        gyro={"overtemp_degc": 10.0},
    )
    _, rx, records, _ = run_capture(sc, codec, tmp_path, "saturated")
    rates = by_type(records, GyroRate)
    assert all(r.rate_rad_s[0] == pytest.approx(2.0, abs=2**-14) for r in rates[1:])
    hk = by_type(records, GyroHk)
    assert hk[0].status & HkStatus.OVERTEMP  # the gyro board sits at 18 °C at the epoch
    assert all(h.status & HkStatus.SATURATED for h in hk[1:])
    assert not any(h.status & HkStatus.SATURATED for h in by_type(records, MagHk))
    assert not rx.stats.rejected


def test_noise_has_the_configured_spread(seed, codec, tmp_path):
    sc = with_overrides(seed, simulation={"duration_s": 60.0, "truth_rate_hz": 20.0})
    _, _, records, truth = run_capture(sc, codec, tmp_path, "noisy")
    t_of = mission_time(records)
    m = np.array(sc.mag.calibration)
    residuals = [
        np.array(f.field_ut)
        - np.linalg.solve(m, _vec(_truth_at(truth, t_of(f)), "b_b_{}_t") * 1e6)
        - np.array(sc.mag.offset_ut)
        for f in by_type(records, MagField)
    ]
    std = np.std(residuals, axis=0)
    np.testing.assert_allclose(std, sc.mag.noise_ut, rtol=0.1)  # 600 samples: ±6 % at 2σ


def paced_arrivals(sc, codec, **run_kwargs):
    """Run ``sc`` at 4× real time on a fresh virtual channel; the run's summary, the wall
    time it started and each frame a listener received with its wall arrival time."""
    config = resolve_bus_config("virtual", f"paced-{time.monotonic_ns()}")
    arrivals = []
    listen = open_bus(config)
    notifier = can.Notifier(listen, [lambda msg: arrivals.append((time.monotonic(), msg))])
    bus = open_bus(config, preserve_timestamps=True)
    try:
        start = time.monotonic()
        summary = run_on_bus(Emulator(sc, codec), bus, sc.simulation.duration_s, speed=4.0, **run_kwargs)
        time.sleep(0.05)
    finally:
        notifier.stop()
        bus.shutdown()
        listen.shutdown()
    return summary, start, arrivals


def test_real_time_pacing_follows_absolute_deadlines(noiseless, codec):
    """At 4× real time, every instant is sent on its deadline: no drift accumulates."""
    _, start, arrivals = paced_arrivals(with_overrides(noiseless, simulation={"duration_s": 4.0}), codec)
    rx = Receiver(codec)
    gyro = [(wall, rx.accept(m)) for wall, m in arrivals if m.arbitration_id == 0x0A0]
    # The clock starts with the first instant (after the emulator's start-up, ``start``).
    first = gyro[0][0]
    lateness = [wall - first - (rec.seq * 0.1) / 4.0 for wall, rec in gyro]
    assert len(gyro) == 41
    assert first > start
    assert min(lateness) > -0.002  # never early
    assert np.median(lateness) < 0.02 and lateness[-1] - lateness[0] < 0.03  # no accumulated drift


def test_a_stalled_paced_run_resumes_its_pace_instead_of_bursting(noiseless, codec):
    """A sender that stalls (a slow start, a paused process) sends the instants it missed
    at the pace of real boards from where it resumes, not in a burst, and counts the stall:
    a burst of frames ms apart would tell the estimator's clock fit that time runs fast."""
    instants = [0]

    def stall_once():  # after the 10th instant's frames, 0.6 s of nothing
        instants[0] += 1
        if instants[0] == 10:
            time.sleep(0.6)

    sc = with_overrides(noiseless, simulation={"duration_s": 4.0})
    summary, _, arrivals = paced_arrivals(sc, codec, after_send=(stall_once,))
    gyro_walls = np.array([wall for wall, m in arrivals if m.arbitration_id == 0x0A0])
    gaps = np.diff(gyro_walls)
    assert summary.stalls == 1 and 0.5 < summary.stalled_s < 0.65
    assert len(gyro_walls) == 41
    assert gaps.max() > 0.55  # the stall itself
    assert np.sort(gaps)[-2] < 0.04 and gaps.min() > 0.015  # elsewhere 0.025 s apart: no burst
