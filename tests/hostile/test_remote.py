"""Remote services that are not what they are said to be (real ``hil`` processes, real
sockets on 127.0.0.1): ``--scheduler`` aimed at a service that is not Dask, a closed port or a
malformed address, and ``--rerun connect:`` at a viewer that is not there, are each one line
on stderr and exit 2, nothing else (no traceback, no ``Exception ignored`` at exit)."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from helpers import REPO, run_hil

from hil.app.dask_cluster import local_dask_cluster
from hil.app.workers import CONNECT_TIMEOUT_S


class Peer:
    """A TCP server on 127.0.0.1 that is not Dask nor rerun: it sends ``junk`` to each
    connection (None: nothing, ever) and keeps it open. ``accepted`` is set at the first."""

    def __init__(self, junk: bytes | None) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.accepted = threading.Event()
        self._junk = junk
        self._open: list[socket.socket] = []
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.server.accept()
            except OSError:  # closed
                return
            self._open.append(conn)
            self.accepted.set()
            if self._junk is not None:
                with contextlib.suppress(OSError):
                    conn.sendall(self._junk)

    def close(self) -> None:
        self.server.close()
        for conn in self._open:
            conn.close()


# What an HTTP server says first, read by Dask as a length prefix: 3 EiB to allocate.
HTTP_JUNK = b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n" + b"\xff" * 64


@pytest.fixture
def junk_peer():
    peer = Peer(HTTP_JUNK)
    yield peer
    peer.close()


@pytest.fixture
def silent_peer():
    peer = Peer(None)
    yield peer
    peer.close()


def closed_port() -> int:
    """A port on 127.0.0.1 that nothing listens on (it was free a moment ago)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def accuracy_at(scheduler: str, out: Path, timeout_s: float = 90):
    return run_hil(
        "accuracy",
        "--scheduler",
        scheduler,
        "-n",
        "1",
        "-d",
        "5",
        "-r",
        "warm",
        "-o",
        out,
        timeout_s=timeout_s,
    )


@pytest.mark.parametrize(
    ("address", "says"),
    [
        ("junk", "not a Dask scheduler (what it sent first is not Dask's handshake)"),
        ("closed", "cannot connect to the Dask scheduler (Connection refused)"),
        ("http://[::1", "not a Dask scheduler address such as tcp://10.0.0.5:8786"),
        ("tcp://[::1", "not a Dask scheduler address such as tcp://10.0.0.5:8786"),
        ("inproc://x", "Dask's client connects by tcp://"),
    ],
)
def test_a_scheduler_address_that_is_no_dask_scheduler_is_one_line_at_once(
    address, says, junk_peer, tmp_path
):
    """Was: 23 s, then a 3.07 EiB allocation and a TimeoutError traceback (a service that is
    not Dask), or a clean line and then ``Exception ignored in: Client.__del__`` 20 s later."""
    address = {
        "junk": f"tcp://127.0.0.1:{junk_peer.port}",
        "closed": f"tcp://127.0.0.1:{closed_port()}",
    }.get(address, address)
    started = time.monotonic()
    run = accuracy_at(address, tmp_path / "acc")
    took = time.monotonic() - started
    line = run.one_line_error("accuracy", f"{address}: ")  # the whole of stderr: one line
    assert says in line
    assert took < CONNECT_TIMEOUT_S  # said at once, not after Dask's retries


def test_a_scheduler_that_never_answers_is_one_line_after_the_timeout(silent_peer, tmp_path):
    """Was: no end at all (Dask's client waits for the peer's handshake without a timeout)."""
    address = f"tcp://127.0.0.1:{silent_peer.port}"
    started = time.monotonic()
    run = accuracy_at(address, tmp_path / "acc")
    took = time.monotonic() - started
    run.one_line_error("accuracy", f"{address}: no Dask scheduler there (no Dask handshake and answer in")
    assert CONNECT_TIMEOUT_S <= took < CONNECT_TIMEOUT_S + 30


def test_tune_refuses_a_service_that_is_not_dask_in_one_line(junk_peer, tmp_path):
    capture = tmp_path / "cap.log"
    made = run_hil("emulate", "-i", "virtual", "-d", "20", "-r", capture, timeout_s=600)
    assert made.rc == 0, made
    address = f"tcp://127.0.0.1:{junk_peer.port}"
    run = run_hil("tune", capture, "--scheduler", address, "-o", tmp_path / "tuned", timeout_s=600)
    run.one_line_error("tune", f"{address}: not a Dask scheduler")


def worker_address(scheduler: str) -> str:
    """The address of the one worker a real scheduler has, as the scheduler gives it."""
    import distributed

    with distributed.Client(scheduler, timeout=30, set_as_default=False) as client:
        [address] = client.scheduler_info()["workers"]
    return address


def test_a_dask_worker_s_address_is_refused_as_not_the_scheduler_s(tmp_path):
    """A real Dask peer that is not a scheduler: its handshake is Dask's, its identity is not."""
    with local_dask_cluster(1) as scheduler:
        address = worker_address(scheduler)
        run = accuracy_at(address, tmp_path / "acc")
    run.one_line_error("accuracy", f"{address}: a Dask worker, not a scheduler")


def test_a_scheduler_with_no_worker_is_one_line_and_the_client_let_go(tmp_path):
    """The line after the wait for a worker, and the client closed: no ``Exception ignored``
    from its ``__del__`` at exit (one_line_error's one line)."""
    with local_dask_cluster(0) as address:
        started = time.monotonic()
        run = accuracy_at(address, tmp_path / "acc")
        took = time.monotonic() - started
    run.one_line_error(
        "accuracy", f"{address}: the Dask scheduler has no workers after {CONNECT_TIMEOUT_S:g} s"
    )
    assert CONNECT_TIMEOUT_S <= took < CONNECT_TIMEOUT_S + 30


# ----------------------------------------------------------------------------- rerun connect:


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    path = tmp_path_factory.mktemp("cap") / "run.log"
    made = run_hil("emulate", "-i", "virtual", "-d", "20", "-r", path, timeout_s=600)
    assert made.rc == 0, made
    return path


def rerun_exe() -> str:
    return shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))


@pytest.fixture(scope="module")
def viewer(tmp_path_factory):
    """rerun's own server on 127.0.0.1, saving what it is sent: a viewer without a window."""
    subprocess.run([rerun_exe(), "analytics", "disable"], capture_output=True, check=False)
    saved = tmp_path_factory.mktemp("viewer") / "received.rrd"
    port = closed_port()
    proc = subprocess.Popen(
        [rerun_exe(), "--save", str(saved), "--bind", "127.0.0.1", "--port", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # `rerun` is a launcher of the real binary: the group ends both
    )
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        with socket.socket() as probe:
            if probe.connect_ex(("127.0.0.1", port)) == 0:
                break
        time.sleep(0.1)
    yield f"rerun+http://127.0.0.1:{port}/proxy", saved
    os.killpg(proc.pid, signal.SIGTERM)
    proc.wait(timeout=30)


def replay_to(capture, url, out, timeout_s=300):
    return run_hil("replay", capture, "--rerun", f"connect:{url}", "-o", out, timeout_s=timeout_s)


@pytest.mark.parametrize(
    ("where", "says"),
    [
        ("closed", "no viewer there (Connection refused)"),
        ("junk", "not a rerun viewer (it does not answer as gRPC)"),
        ("silent", "no viewer answers there in 5 s"),
        ("rerun+http://[::1/proxy", "not a viewer's URL"),
        ("http://127.0.0.1:9876/proxy", "not a viewer's URL such as rerun+http://127.0.0.1:9876/proxy"),
    ],
)
def test_a_rerun_viewer_that_is_not_there_is_one_line_before_the_run(
    where, says, capture, junk_peer, silent_peer, tmp_path
):
    """Was: the whole run, then a gRPC RuntimeError traceback from the last flush, 15 s on."""
    url = {
        "closed": f"rerun+http://127.0.0.1:{closed_port()}/proxy",
        "junk": f"rerun+http://127.0.0.1:{junk_peer.port}/proxy",
        "silent": f"rerun+http://127.0.0.1:{silent_peer.port}/proxy",
    }.get(where, where)
    run = replay_to(capture, url, tmp_path / "out")
    line = run.one_line_error("replay", f"--rerun connect:{url}: ")
    assert says in line


def test_a_viewer_that_answers_gets_the_run(capture, viewer, tmp_path):
    url, saved = viewer
    # Not run_hil: rerun's gRPC sink reserves more address space than its limit allows.
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "hil",
            "replay",
            str(capture),
            "--rerun",
            f"connect:{url}",
            "-o",
            str(tmp_path / "out"),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "HIL_NO_JIT": "1"},  # interpreted: a 20 s capture, no minutes of compiling
    )
    assert run.returncode == 0 and "Traceback" not in run.stderr, run.stderr
    deadline = time.monotonic() + 30  # the server writes what it received as it comes
    while not (saved.exists() and saved.stat().st_size > 10_000) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert saved.stat().st_size > 10_000
