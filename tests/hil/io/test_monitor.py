"""The bus monitor's per-identifier counts, rates and last values, fed frames without a bus."""

import math
import time

import can
import pytest

from hil.icd.records import GyroRate, MagField
from hil.io.monitor import BusMonitor


def gyro_frames(codec, rate_hz, t0_s, t1_s, first_seq=0):
    n = round((t1_s - t0_s) * rate_hz)
    return [
        codec.to_message(GyroRate(t0_s + k / rate_hz, (first_seq + k) & 0xFF, (0.01 * k, -0.02, 0.5)))[0]
        for k in range(n)
    ]


def test_the_rate_is_the_recent_window_s_and_the_mean_rate_the_whole_run_s(codec, monkeypatch):
    monitor = BusMonitor(codec, window_s=5.0)
    slow = gyro_frames(codec, 10.0, 1000.0, 1020.0)  # 10 Hz for 20 s, then 50 Hz for 6 s
    fast = gyro_frames(codec, 50.0, 1020.0, 1026.0, first_seq=len(slow))
    mag = [codec.to_message(MagField(1000.0 + k / 10, k, (1.0, 2.0, 3.0)))[0] for k in range(10)]
    for msg in sorted(slow + fast + mag, key=lambda m: m.timestamp):
        monitor.on_message_received(msg)
    snap = monitor.snapshot()
    gyro = next(f for f in snap.frames if f.frame == "GYRO_RATE")
    assert gyro.rate_hz == pytest.approx(50.0, rel=1e-9)
    span = fast[-1].timestamp - slow[0].timestamp
    assert gyro.mean_rate_hz == pytest.approx((len(slow) + len(fast) - 1) / span, rel=1e-9)
    assert gyro.received == gyro.accepted == len(slow) + len(fast) and gyro.lost == 0
    assert gyro.last == GyroRate(fast[-1].timestamp, gyro.last.seq, gyro.last.rate_rad_s)
    assert gyro.last.seq == (len(slow) + len(fast) - 1) & 0xFF
    # The magnetometer stopped 25 s before the newest frame: out of the window, still counted.
    field = next(f for f in snap.frames if f.frame == "MAG_FIELD")
    assert math.isnan(field.rate_hz) and field.mean_rate_hz == pytest.approx(10.0)
    assert field.received == 10 and field.last.field_ut == pytest.approx((1.0, 2.0, 3.0), abs=0.003)
    # A bus silent for longer than the window: every stream has aged out of it, counts stay.
    later = time.monotonic() + 5.5
    monkeypatch.setattr(time, "monotonic", lambda: later)
    quiet = next(f for f in monitor.snapshot().frames if f.frame == "GYRO_RATE")
    assert math.isnan(quiet.rate_hz) and quiet.received == gyro.received and quiet.last == gyro.last


def test_rejections_are_counted_on_their_identifier_and_foreign_frames_apart(codec):
    monitor = BusMonitor(codec)
    good = gyro_frames(codec, 10.0, 0.0, 1.0)
    bad_crc = can.Message(
        timestamp=0.55,
        arbitration_id=0x0A0,
        is_extended_id=False,
        data=bytes(good[5].data[:7]) + bytes([good[5].data[7] ^ 0xFF]),
    )
    short = can.Message(timestamp=0.6, arbitration_id=0x0B0, is_extended_id=False, data=bytes(7))
    foreign = can.Message(timestamp=0.7, arbitration_id=0x123, is_extended_id=False, data=bytes(8))
    for msg in [*good[:5], good[4], bad_crc, short, *good[7:], foreign]:  # good[4] twice, 5 and 6 lost
        monitor.on_message_received(msg)
    snap = monitor.snapshot()
    by_name = {f.frame: f for f in snap.frames}
    assert by_name["GYRO_RATE"].received == 5 + 1 + 1 + 3
    assert by_name["GYRO_RATE"].accepted == 8 and by_name["GYRO_RATE"].lost == 2
    assert by_name["GYRO_RATE"].rejected == {"repeated_seq": 1, "bad_crc": 1}
    assert by_name["MAG_FIELD"].rejected == {"wrong_dlc": 1} and by_name["MAG_FIELD"].last is None
    assert snap.foreign == 1 and snap.received == 12
