"""Signals end every wait (real ``hil`` processes): a paced replay and a slow emulation stop at
SIGTERM however long their next frame is due, and a frame stamped 1e300 is not waited for."""

import json
import signal
import subprocess
import sys
import threading
import time

import can
import pytest
from helpers import REPO, being_written

from hil.cli import main
from hil.io.bus import ReopeningBus, resolve_bus_config
from hil.io.capture import MAX_PACED_GAP_S, paced
from hil.io.waiting import wait_until


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    path = tmp_path_factory.mktemp("cap") / "run.log"
    assert main(["emulate", "-i", "virtual", "-d", "10", "-r", str(path)]) == 0
    return path


def with_a_stamp_far_ahead(capture, path, at=5, stretch=1.0):
    """``capture`` with its frame number ``at`` stamped 1e300, its time ``stretch`` times as long."""
    with can.LogReader(str(capture)) as reader, can.Logger(str(path)) as writer:
        messages = list(reader)
        t0 = messages[0].timestamp
        for i, msg in enumerate(messages):
            msg.timestamp = 1e300 if i == at else t0 + stretch * (msg.timestamp - t0)
            writer.on_message_received(msg)
    return path


def start(*args, until_file, then_s=1.0):
    """``hil ARGS`` in a process of its own, ``then_s`` after ``until_file`` is being written
    (its signal handlers are set by then)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil", *map(str, args)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 240
    while not being_written(until_file) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(then_s)
    return proc


def stopped_within(proc, sig=signal.SIGTERM):
    """Seconds from ``sig`` to the process's end (it is killed after 60 s), its exit status and stderr."""
    sent = time.monotonic()
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        return float("inf"), proc.returncode, err
    return time.monotonic() - sent, proc.returncode, err


def test_a_realtime_replay_waiting_on_a_frame_stamped_1e300_stops_at_sigterm(capture, tmp_path):
    """Its second frame stamped 1e300 (python-can's MessageSync slept 60 s there, deaf to
    SIGTERM), the rest 100 s long: stopped 10 s in, it ends with its files closed."""
    far = with_a_stamp_far_ahead(capture, tmp_path / "far.log", at=1, stretch=10.0)
    proc = start(
        "replay",
        far,
        "--realtime",
        "--rerun",
        "none",
        "-o",
        tmp_path / "out",
        until_file=tmp_path / "out" / "estimates.csv",
        then_s=10.0,
    )
    took, rc, err = stopped_within(proc)
    assert took < 20 and rc == 143, (took, rc, err)  # interrupted (docs/cli.md, exit statuses)
    assert "stopped by SIGTERM; files closed" in err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["interrupted"] and summary["stopped_by"] == "SIGTERM"


@pytest.mark.parametrize("pace", [("--realtime",), ("--speed", "4")])
def test_a_frame_stamped_1e300_is_not_waited_for_and_the_rest_keeps_its_timing(capture, tmp_path, pace):
    far = with_a_stamp_far_ahead(capture, tmp_path / "far.log")
    started = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "hil", "replay", far, *pace, "--rerun", "none", "-o", tmp_path / "out"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=240,
    )
    took = time.monotonic() - started
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    with can.LogReader(str(capture)) as reader:
        frames = sum(1 for _ in reader)
    assert f"replayed {frames} frames" in done.stdout
    assert took >= 10.0 / float(pace[-1] if pace[0] == "--speed" else 1) - 0.5  # the gaps kept
    assert took < 50  # python-can's MessageSync waited 60 s at the far stamp


def test_paced_frames_keep_their_gaps_and_skip_one_longer_than_the_bound():
    stamps = [
        100.0,
        100.2,
        100.2 + 2 * MAX_PACED_GAP_S,
        100.2 + 2 * MAX_PACED_GAP_S + 0.2,
        float("nan"),
        1e300,
        100.0,
    ]
    msgs = [can.Message(timestamp=t) for t in stamps]
    started = time.monotonic()
    at = [time.monotonic() - started for _ in paced(iter(msgs), speed=1.0)]
    assert [round(a, 1) for a in at] == [0.0, 0.2, 0.2, 0.4, 0.4, 0.4, 0.4], at


def test_a_wait_ends_at_its_deadline_or_as_soon_as_it_is_stopped():
    flag = threading.Event()
    threading.Timer(0.3, flag.set).start()
    started = time.monotonic()
    assert wait_until(started + 1e300, flag.is_set)  # an overflowing sleep otherwise
    assert time.monotonic() - started < 1.0
    assert not wait_until(time.monotonic() + 0.1, lambda: False)
    assert not wait_until(float("nan"), lambda: False)


def test_a_slow_emulation_stops_at_sigterm_between_its_instants(tmp_path):
    rec = tmp_path / "slow.log"
    proc = start(
        "emulate", "-i", "virtual", "-d", "10", "--speed", "0.001", "-r", rec, until_file=rec, then_s=5.0
    )
    took, rc, err = stopped_within(proc)  # its next instant is due in 100 s
    assert took < 20 and rc == 0, (took, rc, err)
    assert "stopped by SIGTERM; files closed" in err


def test_an_emulation_paced_at_its_slowest_stops_at_sigterm(tmp_path):
    """--speed 0.001 (the slowest; 1e-300 is refused as an argument): an instant every 100 s."""
    proc = start(
        "emulate",
        "-i",
        "virtual",
        "-d",
        "10",
        "--speed",
        "0.001",
        "-r",
        tmp_path / "s.log",
        until_file=tmp_path / "s.log",
        then_s=5.0,
    )
    took, rc, err = stopped_within(proc)
    assert took < 20 and rc == 0 and "Traceback" not in err, (took, rc, err)


def test_sigint_also_ends_a_replay_s_wait(capture, tmp_path):
    far = with_a_stamp_far_ahead(capture, tmp_path / "far.log", at=1)
    proc = start(
        "replay",
        far,
        "--speed",
        "0.001",
        "--rerun",
        "none",
        "-o",
        tmp_path / "out",
        until_file=tmp_path / "out" / "estimates.csv",
    )
    took, rc, err = stopped_within(proc, signal.SIGINT)
    assert took < 20 and rc == 130, (took, rc, err)
    assert "stopped by SIGINT" in err


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # the failure it reopens
def test_a_stop_ends_the_bus_back_off_at_once():
    """A bus that failed and will not open again: the back-off (0.1 s doubling to 5 s) ends as
    soon as a stop is asked for, here within its 3.2 s sleep."""
    said = []
    live = ReopeningBus(resolve_bus_config("virtual", f"backoff-{time.monotonic_ns()}"), [], say=said.append)
    live.bus.shutdown()  # the receive thread fails at its next read
    deadline = time.monotonic() + 5
    while live.notifier.exception is None and time.monotonic() < deadline:
        time.sleep(0.01)
    live.config = {"interface": "socketcan", "channel": "no-such-can9"}  # never opens again
    stop, stopped_at = threading.Event(), []

    def stop_now():
        stopped_at.append(time.monotonic())
        stop.set()

    threading.Timer(3.5, stop_now).start()  # after 0.1 + 0.2 + 0.4 + 0.8 + 1.6 s of back-off
    live.check(stop.is_set)
    late_s = time.monotonic() - stopped_at[0]
    live.close()
    assert said and "reopening it, with back-off" in said[0], said
    assert late_s < 0.5, late_s  # not the rest of the 3.2 s sleep
