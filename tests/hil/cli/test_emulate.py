"""``hil emulate`` and ``hil demo`` from the command line, with real files and signals."""

import json
import os
import signal
import subprocess
import time

import can
import pytest
from helpers import start_emulate

from hil.cli import main
from hil.icd.profile import icd_codec
from hil.icd.receiver import Receiver
from hil.io.truth_file import TRUTH_COLUMNS, read_truth


def read_capture(path):
    rx = Receiver(icd_codec())
    with can.LogReader(path) as reader:
        records = [r for r in map(rx.accept, reader) if r is not None]
    return rx, records


@pytest.mark.parametrize("suffix", [".log", ".blf", ".asc"])
def test_record_writes_a_readable_capture_and_a_truth_file_beside_it(tmp_path, capsys, suffix):
    capture = tmp_path / f"run{suffix}"
    assert main(["emulate", "--interface", "virtual", "--duration", "20", "--record", str(capture)]) == 0
    out = capsys.readouterr().out
    rx, _ = read_capture(capture)
    assert f"(total {rx.stats.received})" in out
    assert rx.stats.received == 21 + 201 + 21 + 200 + 20
    assert not rx.stats.rejected and not rx.stats.lost
    truth = read_truth(tmp_path / f"run{suffix}.truth.csv")
    assert tuple(truth) == TRUTH_COLUMNS and len(truth["t_s"]) == 201
    meta = json.loads((tmp_path / f"run{suffix}.truth.json").read_text())
    assert meta["scenario"]["mag"]["offset_ut"] == [3.2, -1.8, 2.5]
    # The truth never goes onto the sensor bus: only ICD identifiers were sent.
    with can.LogReader(capture) as reader:
        assert {m.arbitration_id for m in reader} == {0x010, 0x0A0, 0x0A1, 0x0B0, 0x0B1}


def test_an_unknown_capture_format_is_one_line(tmp_path, capsys):
    assert main(["emulate", "-i", "virtual", "-d", "1", "-r", str(tmp_path / "x.pcap")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown capture format '.pcap'" in err


def frames_heard_on(channel: str, command: list[str]) -> int:
    """How many frames a listener on the virtual bus ``channel`` hears while ``command`` runs."""
    with can.Bus(interface="virtual", channel=channel) as listener:
        assert main(command) == 0
        return sum(1 for _ in iter(lambda: listener.recv(0.0), None))


def test_the_interface_falls_back_to_python_can_s_environment(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.canrc but the one written below
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    assert frames_heard_on("from-env", ["emulate", "-d", "2"]) > 40  # 2 s of both boards
    monkeypatch.delenv("CAN_INTERFACE")
    monkeypatch.delenv("CAN_CHANNEL")
    assert main(["emulate", "-d", "2"]) == 2
    assert "no CAN interface given" in capsys.readouterr().err
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nchannel = from-canrc\n")
    assert frames_heard_on("from-canrc", ["emulate", "-d", "2"]) > 40


@pytest.mark.parametrize(("sig", "suffix"), [(signal.SIGTERM, ".blf"), (signal.SIGINT, ".log")])
def test_a_signal_stops_the_emulator_with_every_file_complete(tmp_path, sig, suffix):
    capture = tmp_path / f"cut{suffix}"
    proc = start_emulate(
        capture,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    truth_csv = tmp_path / f"cut{suffix}.truth.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not truth_csv.exists() or truth_csv.stat().st_size < 20_000):
        time.sleep(0.1)  # wait for a few seconds of mission time to be written
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert f"stopped by {signal.Signals(sig).name}" in err
    rx, records = read_capture(capture)
    assert rx.stats.received > 50 and not rx.stats.rejected and not rx.stats.lost
    assert f"({rx.stats.received} frames)" in out
    lines = truth_csv.read_text().splitlines()
    assert all(line.count(",") == len(TRUTH_COLUMNS) - 1 for line in lines)  # no half-written row
    last_frame_t = records[-1].timestamp_s - records[0].timestamp_s
    assert read_truth(truth_csv)["t_s"][-1] == pytest.approx(last_frame_t, abs=0.2)


def test_demo_writes_a_run_folder_and_prints_the_summary_as_json(tmp_path, capsys):
    assert main(["demo", "--duration", "60", "--out", str(tmp_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary == json.loads((tmp_path / "summary.json").read_text())
    assert isinstance(summary["armse"], float)
    for key in ("convergence_time_s", "sigma_q", "sigma_w_deg_s"):  # null until the error stays under 2°
        assert summary[key] is None or isinstance(summary[key], float), key
    assert set(summary["attitude_error_deg"]) >= {"mean", "rms"}
    bus = summary["bus"]
    sent = 61 + 601 + 61 + 600 + 60
    assert bus["frames_sent_by_boards"] == bus["estimator"]["accepted"] == sent
    assert bus["listener"]["accepted"] == sent + 3 * bus["estimator"]["estimates_published"]
    for name in ("capture.log", "capture.log.truth.csv", "estimates.csv", "run.rrd"):
        assert (tmp_path / name).stat().st_size > 0, name


def test_demo_prints_the_table_beside_the_study_s_figures(tmp_path, capsys):
    assert main(["demo", "--duration", "30", "--out", str(tmp_path), "--no-rerun"]) == 0
    out = capsys.readouterr().out
    assert "convergence time" in out and "250" in out and "0.008" in out and "0.039" in out
