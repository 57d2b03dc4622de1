"""``hil monitor`` on python-can's virtual bus: real ICD frames, bad ones among them."""

import io
import json
import os
import signal
import subprocess
import sys
import threading
import time

import can
import numpy as np
import pytest
from can.interfaces import virtual
from helpers import REPO

from hil.cli import main
from hil.cli.monitor import Redraw
from hil.icd.records import AttStatus, Flags, GyroHk, GyroRate, HkStatus, MagField, Mode, ObcTime

GYRO_SCALE = 2.0**-14  # rad/s per bit (ICD)
MAG_SCALE = 0.005  # µT per bit


def traffic(codec, t0_s, rng):
    """About a second of the boards and the estimator's status, with a SEQ gap on MAG_FIELD
    (three frames dropped, SEQ wrapping 255 → 0 on the way), three GYRO_RATE frames with a bad
    CRC, a MAG_FIELD with DLC 7, a GYRO_HK repeated and a frame not ours. Returns the frames
    in timestamp order and what was sent, per frame."""
    frames = []
    gyro = [GyroRate(t0_s + k / 40, k, tuple(rng.uniform(-1.5, 1.5, 3))) for k in range(40)]
    mag = [MagField(t0_s + k / 20, (250 + k) & 0xFF, tuple(rng.uniform(-60, 60, 3))) for k in range(20)]
    dropped = mag[7:10]
    mag = mag[:7] + mag[10:]
    obc = [ObcTime(t0_s + k, k, 500.0 + k) for k in range(2)]
    hk = [
        GyroHk(t0_s + 0.05, 17, 21.5, 0),
        GyroHk(t0_s + 1.05, 18, 41.25, HkStatus.SATURATED | HkStatus.OVERTEMP),
    ]
    status = [AttStatus(t0_s + k / 10, k, 0.5 / (k + 1), 2e-5, Mode.CONVERGING, 0) for k in range(9)]
    status.append(AttStatus(t0_s + 0.9, 9, 0.04, 3e-6, Mode.TRACKING, Flags.MAG_STALE))
    for record in gyro + mag + obc + hk + status:
        frames.append(codec.to_message(record)[0])
    for k in (5, 15, 25):  # copies between the regular frames, CRC spoilt
        good = codec.to_message(gyro[k])[0]
        data = bytearray(good.data)
        data[7] ^= 0x5A
        frames.append(
            can.Message(
                timestamp=good.timestamp + 0.0125, arbitration_id=0x0A0, is_extended_id=False, data=data
            )
        )
    short = codec.to_message(mag[3])[0]
    frames.append(
        can.Message(
            timestamp=short.timestamp + 0.02, arbitration_id=0x0B0, is_extended_id=False, data=short.data[:7]
        )
    )
    again = codec.to_message(hk[0])[0]
    again.timestamp += 0.01
    frames.append(again)
    frames.append(
        can.Message(timestamp=t0_s + 0.5, arbitration_id=0x123, is_extended_id=False, data=bytes(8))
    )
    frames.sort(key=lambda m: m.timestamp)
    sent = {"GYRO_RATE": gyro, "MAG_FIELD": mag, "OBC_TIME": obc, "GYRO_HK": hk, "ATT_STATUS": status}
    return frames, sent, len(dropped)


def expected_rate_hz(frames, frame_id):
    """(n − 1) / span of every frame sent on the identifier, the rejected ones included."""
    stamps = [m.timestamp for m in frames if m.arbitration_id == frame_id]
    return (len(stamps) - 1) / (max(stamps) - min(stamps))


def run_monitor_while(channel, argv, send):
    """``hil monitor`` (``argv``) in a thread, ``send(bus)`` once its bus is open; its exit status."""
    status = []
    thread = threading.Thread(
        target=lambda: status.append(main(["monitor", "-i", "virtual", "-c", channel, *argv]))
    )
    with can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) as bus:
        thread.start()
        deadline = time.monotonic() + 120  # the decoder's first compile on a cold cache
        while len(virtual.channels.get(channel, ())) < 2:
            assert thread.is_alive() and time.monotonic() < deadline, "the monitor never opened the bus"
            time.sleep(0.01)
        send(bus)
        thread.join(timeout=60)
    assert not thread.is_alive()
    return status[0]


def test_the_json_counts_rates_last_values_gaps_and_rejections_of_each_frame(codec, capsys):
    rng = np.random.default_rng(7)
    frames, sent, n_dropped = traffic(codec, time.time(), rng)
    channel = f"test-monitor-{time.monotonic_ns()}"
    status = run_monitor_while(channel, ["-d", "2", "--json"], lambda bus: [bus.send(m) for m in frames])
    assert status == 0
    out = json.loads(capsys.readouterr().out)

    ids = {name: codec.frame_id(records[0].__class__) for name, records in sent.items()}
    on_id = {name: sum(m.arbitration_id == fid for m in frames) for name, fid in ids.items()}
    assert out["received"] == len(frames) and out["foreign_frames"] == 1
    assert out["rejected"] == {"bad_crc": 3, "repeated_seq": 1, "unknown_id": 1, "wrong_dlc": 1}
    for name, records in sent.items():
        got = out["frames"][name]
        assert got["id"] == f"0x{ids[name]:03X}"
        assert got["received"] == on_id[name]
        assert got["accepted"] == len(records)
        assert got["rate_hz"] == pytest.approx(expected_rate_hz(frames, ids[name]), rel=1e-6)
        assert got["mean_rate_hz"] == pytest.approx(got["rate_hz"], rel=1e-6)  # all in the window
        assert got["last"]["seq"] == records[-1].seq and got["last"]["timestamp_s"] == records[-1].timestamp_s
    gyro, mag = out["frames"]["GYRO_RATE"], out["frames"]["MAG_FIELD"]
    assert gyro["rejected"] == {"bad_crc": 3} and gyro["lost"] == 0
    assert mag["rejected"] == {"wrong_dlc": 1} and mag["lost"] == n_dropped
    assert out["frames"]["GYRO_HK"]["rejected"] == {"repeated_seq": 1}
    last_rate = [gyro["last"]["signals"][f"RATE_{a}"] for a in "XYZ"]
    assert last_rate == pytest.approx(sent["GYRO_RATE"][-1].rate_rad_s, abs=GYRO_SCALE / 2)
    last_field = [mag["last"]["signals"][f"FIELD_{a}"] for a in "XYZ"]
    assert last_field == pytest.approx(sent["MAG_FIELD"][-1].field_ut, abs=MAG_SCALE / 2)
    assert gyro["units"] == {"RATE_X": "rad/s", "RATE_Y": "rad/s", "RATE_Z": "rad/s"}
    assert out["frames"]["OBC_TIME"]["last"]["signals"]["MISSION_TIME"] == pytest.approx(501.0)
    assert out["frames"]["GYRO_HK"]["last"]["labels"] == {"STATUS": "SATURATED|OVERTEMP"}
    assert out["frames"]["GYRO_HK"]["last"]["text"] == "TEMP 41.25 °C  STATUS SATURATED|OVERTEMP"
    assert out["frames"]["ATT_STATUS"]["last"]["labels"] == {"MODE": "TRACKING", "FLAGS": "MAG_STALE"}
    for silent in ("MAG_HK", "ATT_QUAT", "ATT_RATE"):
        assert out["frames"][silent]["received"] == 0 and out["frames"][silent]["last"] is None
        assert out["frames"][silent]["rate_hz"] is None


def test_with_an_interval_a_pipe_gets_the_table_every_interval_and_at_the_end(capsys):
    channel = f"test-monitor-{time.monotonic_ns()}"
    assert run_monitor_while(channel, ["-d", "1.3", "--interval", "0.5"], lambda bus: None) == 0
    out = capsys.readouterr().out
    assert out.count(f"hil monitor: virtual:{channel}") == 3  # at 0.5 s, 1.0 s, and the end
    assert out.rstrip().endswith("total: received 0, accepted 0, lost 0, rejected: none")
    assert run_monitor_while(channel, ["-d", "1.3", "--interval", "0.5", "--json"], lambda bus: None) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and [json.loads(line)["bus"] for line in lines] == [f"virtual:{channel}"] * 3


def test_a_bus_that_cannot_be_used_is_one_line_and_exit_status_2(capsys):
    # an interface python-can knows but cannot open here
    assert main(["monitor", "-i", "socketcan", "-c", "no-such-can9", "-d", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("hil monitor: error: ") and "no-such-can9" in err


def test_an_interface_python_can_does_not_know_is_refused_by_its_own_choices(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["monitor", "-i", "no-such-interface", "-d", "1"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "argument -i/--interface: invalid choice: 'no-such-interface'" in err and "Traceback" not in err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_ends_it_with_the_final_table_and_exit_status_0(sig):
    cmd = [sys.executable, "-m", "hil", "monitor", "-i", "virtual", "-c", "alone"]
    proc = subprocess.Popen(
        cmd,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert "listening on virtual:alone" in proc.stderr.readline()
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0
    assert f"stopped by {sig.name}" in err
    lines = out.splitlines()
    assert lines[0].startswith("hil monitor: virtual:alone") and lines[1].startswith("FRAME")
    assert len(lines) == 2 + 8 + 1 and lines[-1].startswith("total: received 0")


def test_a_redraw_writes_over_the_lines_it_wrote_cut_to_the_terminal_s_width(monkeypatch):
    monkeypatch.setenv("COLUMNS", "12")
    out = io.StringIO()
    redraw = Redraw(out)
    redraw("first line, long enough to be cut\nsecond\nthird")
    redraw("again")
    first, second = out.getvalue().split("\x1b[J")[:2]
    assert first == "first line, \x1b[K\nsecond\x1b[K\nthird\x1b[K\n"
    assert second == "\x1b[3A\ragain\x1b[K\n"
