"""A real Dask cluster on this machine: a ``dask scheduler`` process and ``dask worker``
processes on 127.0.0.1, for the tests and ``hil bench`` to run :class:`hil.app.workers.Workers`
against what a team's cluster is, not an in-process imitation of one.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import hil
from hil.errors import HilError

START_TIMEOUT_S = 60.0  # a scheduler and its workers up and joined (each imports Dask: ~2 s)
STOP_TIMEOUT_S = 10.0  # after SIGTERM, then SIGKILL
WORKER_DEATH_TIMEOUT_S = 30  # a worker whose scheduler is gone ends itself after this


@contextlib.contextmanager
def local_dask_cluster(
    n_workers: int, *, nthreads: int = 1, start_timeout_s: float = START_TIMEOUT_S
) -> Iterator[str]:
    """A scheduler and ``n_workers`` workers of ``nthreads`` threads each, as processes of
    this interpreter and environment (NUMBA_CACHE_DIR and the rest); yields the scheduler's
    address once it sees every worker. On exit every process is ended (SIGTERM, then SIGKILL
    after STOP_TIMEOUT_S), and their logs and scratch files removed."""
    with tempfile.TemporaryDirectory(prefix="hil-dask-") as tmp, contextlib.ExitStack() as stack:
        folder = Path(tmp)
        deadline = time.monotonic() + start_timeout_s
        procs: list[subprocess.Popen[bytes]] = []
        stack.callback(_stop_all, procs)
        scheduler_file = folder / "scheduler.json"
        procs.append(
            _start(
                folder,
                "scheduler",
                "dask_scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--scheduler-file",
                str(scheduler_file),
                "--no-dashboard",
            )
        )
        address = _scheduler_address(scheduler_file, procs[0], folder, deadline)
        for i in range(n_workers):
            procs.append(
                _start(
                    folder,
                    f"worker-{i}",
                    "dask_worker",
                    "--scheduler-file",
                    str(scheduler_file),
                    "--host",
                    "127.0.0.1",
                    "--nthreads",
                    str(nthreads),
                    "--nworkers",
                    "1",
                    "--no-dashboard",
                    "--local-directory",
                    str(folder),
                    "--death-timeout",
                    str(WORKER_DEATH_TIMEOUT_S),
                )
            )
        _wait_for_workers(address, n_workers, procs, folder, deadline)
        yield address


def _start(folder: Path, name: str, cli: str, *args: str) -> subprocess.Popen[bytes]:
    """``python -m distributed.cli.<cli> ARGS`` with its output in ``folder/<name>.log``, in a
    process group of its own: a worker's nanny starts the worker as a child, which is ended
    with it."""
    with open(folder / f"{name}.log", "wb") as log:
        return subprocess.Popen(
            [sys.executable, "-m", f"distributed.cli.{cli}", *args],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env=_environment(),
            start_new_session=True,
        )


def _environment() -> dict[str, str]:
    """This process's environment, with the folder this ``hil`` was imported from first on
    the path: from a checkout (or a worktree beside an editable install of another one) the
    workers must run the code the caller runs."""
    root = str(Path(hil.__file__).resolve().parent.parent)
    path = os.environ.get("PYTHONPATH")
    return {**os.environ, "PYTHONPATH": root + (os.pathsep + path if path else "")}


def _scheduler_address(
    scheduler_file: Path, scheduler: subprocess.Popen[bytes], folder: Path, deadline: float
) -> str:
    """The address the scheduler wrote in its file (port 0: it chose one)."""
    while time.monotonic() < deadline:
        if scheduler.poll() is not None:
            raise HilError(f"a local Dask scheduler ended at start ({_last_line(folder / 'scheduler.log')})")
        with contextlib.suppress(FileNotFoundError, json.JSONDecodeError, KeyError):
            return str(json.loads(scheduler_file.read_text())["address"])  # half-written: again
        time.sleep(0.05)
    raise HilError(
        f"a local Dask scheduler wrote no address in time ({_last_line(folder / 'scheduler.log')})"
    )


def _wait_for_workers(
    address: str, n_workers: int, procs: list[subprocess.Popen[bytes]], folder: Path, deadline: float
) -> None:
    import distributed  # in-function, for start-up time

    try:
        client = distributed.Client(
            address, timeout=max(1.0, deadline - time.monotonic()), set_as_default=False
        )
    except OSError as exc:
        raise HilError(f"a local Dask scheduler at {address}: cannot connect ({exc})") from None
    with client:
        while (joined := len(client.nthreads())) < n_workers:
            ended = [i for i, p in enumerate(procs[1:]) if p.poll() is not None]
            if ended or time.monotonic() > deadline:
                why = f"worker {ended[0]} ended" if ended else f"{joined} of {n_workers} joined in time"
                log = folder / f"worker-{ended[0] if ended else joined}.log"
                raise HilError(f"a local Dask cluster at {address}: {why} ({_last_line(log)})")
            time.sleep(0.1)


def _last_line(log: Path) -> str:
    try:
        lines = log.read_text(errors="replace").strip().splitlines()
    except OSError:
        return "no log"
    return lines[-1].strip() if lines else "its log is empty"


def _stop_all(procs: list[subprocess.Popen[bytes]]) -> None:
    """SIGTERM to each process group, the workers first (a scheduler gone first makes them
    retry); SIGKILL to what is left after STOP_TIMEOUT_S, and to a group whose leader ended
    before its children (a worker a nanny started, orphaned)."""
    for p in reversed(procs):
        _signal_group(p, signal.SIGTERM)
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for p in reversed(procs):
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        _signal_group(p, signal.SIGKILL)
        p.wait()


def _signal_group(p: subprocess.Popen[bytes], sig: signal.Signals) -> None:
    # The group is the leader's own pid (start_new_session), and Linux does not give that
    # number to another process while any of the group lives.
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(p.pid, sig)
