"""Recordings reach their file every RECORD_FLUSH_S, so a SIGKILL (which leaves no chance to
close a file) loses only the last moments of one, in every format but MF4: for BLF the frames
gathered for its next container are packed at each flush, for SQLite its rows are written.
The kill tests record ``hil emulate`` at real time in a process of its own, kill it, and read
what is left with the project's capture reader.
"""

import subprocess
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest
from helpers import start_emulate

from hil.app.service import run_service
from hil.config.filter import load_filter
from hil.io.bus import RECORD_FLUSH_S, SafeWriter
from hil.io.capture import read_capture
from hil.io.truth_file import truth_paths
from hil.resources import FLIGHT_FILTER

MAX_MISSING_S = 1.0  # a kill may lose the last flush interval (0.5 s) and no more than a second
POLL_S = 0.005


def key(m: can.Message) -> tuple[float, int, bytes]:
    return m.timestamp, m.arbitration_id, bytes(m.data)


def _truth_flush(truth: Path, deadline: float) -> tuple[float, float]:
    """Wait for the truth file to grow (it is flushed once a second, after the row of the
    instant being handed out): that row's mission time, and the monotonic time it was seen."""
    size = truth.stat().st_size if truth.exists() else 0
    while time.monotonic() < deadline:
        now = truth.stat().st_size if truth.exists() else 0
        if now > size:
            seen = time.monotonic()
            last = truth.read_bytes()[:now].rstrip(b"\n").rsplit(b"\n", 1)[-1]
            return float(last.split(b",", 1)[0]), seen
        time.sleep(POLL_S)
    raise AssertionError(f"{truth}: no flush before the deadline: the emulator did not run")


def kill_while_recording(capture: Path, after_flush_s: float) -> float:
    """Record with ``hil emulate`` at real time and SIGKILL it ``after_flush_s`` after its
    truth file's second flush (about 2 s into the run): the mission time it was killed at,
    as the truth file dates it."""
    proc = start_emulate(capture, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    truth = truth_paths(capture)[0]
    try:
        deadline = time.monotonic() + 180  # a cold numba cache compiles first
        _truth_flush(truth, deadline)  # its first second (the header with it)
        t_row, seen = _truth_flush(truth, deadline)
        time.sleep(after_flush_s)
        killed = time.monotonic()
        proc.kill()
    finally:
        proc.kill()
        proc.wait(10)
    return t_row + (killed - seen)  # paced at real time


@pytest.mark.parametrize("suffix", [".log", ".asc", ".csv", ".trc", ".blf", ".db"])
def test_a_recording_killed_by_sigkill_loses_at_most_its_last_second(tmp_path, suffix):
    capture = tmp_path / f"killed{suffix}"
    # Just before the recorder's next flush (in step with the truth's): about the most a kill loses.
    t_killed = kill_while_recording(capture, after_flush_s=0.9 * RECORD_FLUSH_S)
    stamps = np.array([m.timestamp for m in read_capture(capture)])
    t_last = stamps[-1] - stamps[0]  # mission time: the first frame is sent at 0
    missing = t_killed - t_last
    print(f"{suffix}: killed at {t_killed:.2f} s of mission time, frames to {t_last:.2f} s")
    assert missing <= MAX_MISSING_S, missing
    assert np.diff(stamps).max() <= 0.1  # and none between: the boards send every 50 ms


def test_the_services_recording_reaches_its_file_when_the_bus_falls_quiet(tmp_path):
    """``hil estimate --record``: the frames before the bus falls quiet (boards switched off)
    are in the file within a flush interval, not held until a next frame that never comes
    (a SIGKILL meanwhile would lose them)."""
    capture = tmp_path / "quiet.blf"
    config = {"interface": "virtual", "channel": "rec-quiet"}
    listening = threading.Event()
    sent = [
        can.Message(timestamp=1797320000.0 + 0.05 * i, arbitration_id=0x7F0, data=bytes([i] * 8))
        for i in range(20)
    ]
    in_file: list[can.Message] = []

    def boards() -> None:
        assert listening.wait(120)
        with can.Bus(**config, preserve_timestamps=True) as bus:
            for msg in sent:
                bus.send(msg)
            time.sleep(4 * RECORD_FLUSH_S)  # quiet; the service's loop flushes
            in_file.extend(read_capture(capture))  # what a SIGKILL now would leave

    thread = threading.Thread(target=boards)
    thread.start()
    run_service(
        load_filter(FLIGHT_FILTER),
        config,
        out=tmp_path / "out",
        record=capture,
        rerun_target=None,
        duration_s=6 * RECORD_FLUSH_S,
        say=lambda text: listening.set() if text.startswith("listening") else None,
    )
    thread.join()
    assert [key(m) for m in in_file] == [key(m) for m in sent]


def test_the_recorders_blf_writer_puts_its_frames_in_the_file_at_each_flush(tmp_path):
    """python-can packs a container when 128 KiB have gathered: a flush of the file alone
    left them in memory (a SIGKILL lost them all)."""
    path = tmp_path / "live.blf"
    sent = [
        can.Message(timestamp=1797320000.0 + 0.05 * i, arbitration_id=0x0A0, data=bytes([i % 256] * 8))
        for i in range(100)
    ]
    with SafeWriter(path, flush_interval_s=0.0) as writer:
        for m in sent:
            writer.on_message_received(m)
        # still open: what a SIGKILL now would leave
        assert [key(m) for m in read_capture(path)] == [key(m) for m in sent]
        with can.BLFReader(str(path)) as header:  # brought up to date as well
            assert header.file_size == path.stat().st_size and header.object_count == 100
    assert [key(m) for m in read_capture(path)] == [key(m) for m in sent]


def test_a_db_recording_starts_a_fresh_database(tmp_path):
    """python-can's SQLite writer adds its rows to a database already there: a second run
    recorded to the same name would replay as both. Every other format starts afresh."""
    path = tmp_path / "run.db"
    for run in range(2):
        with SafeWriter(path) as writer:
            for i in range(5):
                writer.on_message_received(
                    can.Message(timestamp=1797320000.0 + i, arbitration_id=0x0A0 + run, data=bytes(8))
                )
    assert [m.arbitration_id for m in read_capture(path)] == [0x0A1] * 5
