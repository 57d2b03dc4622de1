"""SIGTERM and SIGINT end a wait that nothing else would end (real ``hil`` processes, real
FIFOs and sockets on 127.0.0.1): a FIFO no one writes, a FIFO whose writer is silent, a bus
whose server never greets, a scheduler that never answers or has no workers. Each ends
within a second or so of the signal, exit 143 or 130, its files closed."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
from helpers import REPO, being_written, run_hil

from hil.app.dask_cluster import local_dask_cluster

STATUS = {signal.SIGTERM: 143, signal.SIGINT: 130}
# From the signal to the process's end: the wait ends within 0.05 s; the rest is closing and
# writing the outputs (summary.png) on a machine the test shares.
ENDED_WITHIN_S = 5.0


def start(*args: object) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "hil", *map(str, args)],
        cwd=REPO,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        env={**os.environ, "HIL_NO_JIT": "1"},  # interpreted: short runs, no minutes of compiling
    )


def wait_for(condition, proc: subprocess.Popen, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "never got there"
        time.sleep(0.05)


def ended_by(proc: subprocess.Popen, sig: signal.Signals) -> tuple[float, int | None, str]:
    """Seconds from ``sig`` to the end (inf: killed after 60 s), the exit status, stderr."""
    sent = time.monotonic()
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
        return float("inf"), proc.returncode, err
    return time.monotonic() - sent, proc.returncode, err


def assert_interrupted(proc, sig, *, settle_s: float = 1.0) -> str:
    time.sleep(settle_s)  # well inside the wait, its handlers set
    took, rc, err = ended_by(proc, sig)
    assert took < ENDED_WITHIN_S and rc == STATUS[sig], (took, rc, err)
    assert "Traceback" not in err and "Exception ignored" not in err, err
    return err


@pytest.fixture
def fifo(tmp_path):
    path = tmp_path / "fifo.log"
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stream_replay_waiting_for_a_fifo_s_writer_ends_at_a_signal(fifo, tmp_path, sig):
    """Was: blocked in the FIFO's open, deaf to SIGTERM (the handler only sets a flag)."""
    out = tmp_path / "out"
    proc = start("replay", "--stream", fifo, "--rerun", "none", "-o", out)
    wait_for(lambda: being_written(out / "estimates.csv"), proc)
    err = assert_interrupted(proc, sig)
    assert f"stopped by {sig.name}; files closed" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and summary["stopped_by"] == sig.name and summary["error"] is None


def test_a_stream_replay_whose_writer_is_silent_ends_at_sigterm(fifo, tmp_path):
    """A writer that opened the FIFO and sends nothing: the read waits, and a signal ends it."""
    out = tmp_path / "out"
    proc = start("replay", "--stream", fifo, "--rerun", "none", "-o", out)
    wait_for(lambda: being_written(out / "estimates.csv"), proc)
    writer = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)  # the replay has it open to read
    try:
        assert_interrupted(proc, signal.SIGTERM)
    finally:
        os.close(writer)


def test_a_stream_replay_still_reads_every_frame_its_writer_sends(fifo, tmp_path):
    made = run_hil("emulate", "-i", "virtual", "-d", "10", "-r", tmp_path / "cap.log", timeout_s=600)
    assert made.rc == 0, made
    data = (tmp_path / "cap.log").read_bytes()
    frames = data.count(b"\n")
    out = tmp_path / "out"
    proc = start("replay", "--stream", fifo, "--rerun", "none", "-o", out)
    wait_for(lambda: being_written(out / "estimates.csv"), proc)
    time.sleep(0.5)  # the writer comes late, as a live pipe's may
    with open(fifo, "wb") as writer:
        for i in range(0, len(data), 4096):
            writer.write(data[i : i + 4096])
            writer.flush()
    stdout, err = proc.communicate(timeout=300)
    assert proc.returncode in (0, 1) and "Traceback" not in err, err
    assert f"replayed {frames} frames" in stdout


class SilentServer:
    """A TCP server on 127.0.0.1 that accepts and never says a word; ``accepted`` set at the first."""

    def __init__(self) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.accepted = threading.Event()
        self._open: list[socket.socket] = []
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        with contextlib.suppress(OSError):
            while True:
                self._open.append(self.server.accept()[0])
                self.accepted.set()

    def close(self) -> None:
        self.server.close()
        for conn in self._open:
            conn.close()


@pytest.fixture
def silent():
    server = SilentServer()
    yield server
    server.close()


def test_a_bus_whose_server_never_greets_ends_at_sigterm(silent, tmp_path):
    """socketcand's bus waits in its open for the server's greeting, forever: was deaf to SIGTERM."""
    out = tmp_path / "out"
    proc = start(
        "estimate", "-i", "socketcand", "-c", "can0", "--bus-kwargs", "host=127.0.0.1", f"port={silent.port}",
        "--rerun", "none", "-o", out,
    )  # fmt: skip
    wait_for(silent.accepted.is_set, proc)
    assert_interrupted(proc, signal.SIGTERM)


@pytest.mark.parametrize("command", ["accuracy", "tune"])
def test_a_scheduler_that_never_answers_is_left_at_sigterm(silent, tmp_path, command):
    address = f"tcp://127.0.0.1:{silent.port}"
    if command == "accuracy":
        args = ("accuracy", "-n", "1", "-d", "5", "-r", "warm")
    else:
        made = run_hil("emulate", "-i", "virtual", "-d", "20", "-r", tmp_path / "cap.log", timeout_s=600)
        assert made.rc == 0, made
        args = ("tune", tmp_path / "cap.log")
    proc = start(*args, "--scheduler", address, "-o", tmp_path / "out")
    wait_for(silent.accepted.is_set, proc, timeout_s=600)
    err = assert_interrupted(proc, signal.SIGTERM, settle_s=0.5)
    assert "SIGTERM" in err


def test_a_scheduler_without_workers_is_left_at_sigterm(tmp_path):
    """A real Dask scheduler, no worker: the wait for one (10 s) ends at the signal, the
    client closed (no ``Exception ignored`` from its ``__del__``)."""
    with local_dask_cluster(0) as address:
        proc = start(
            "accuracy", "-n", "1", "-d", "5", "-r", "warm", "--scheduler", address, "-o", tmp_path / "out"
        )
        err = assert_interrupted(proc, signal.SIGTERM, settle_s=5.0)
    assert err.strip() == "hil accuracy: interrupted by SIGTERM", err
