"""The vcan suite's helpers: the live service and the `hil` commands as processes on vcan0."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from estimator.metrics import errors_against_truth
from estimator.rows import N_ROW, ROW, Q, read_rows
from hil.cli import main
from hil.resources import DEFAULT_FILTER

BUS = ("-i", "socketcan", "-c", "vcan0")
# The suite tests the bus, not the filter: the service and replay get the study's filter (the
# demo's, whose minute-long cold start is characterised), not their default, the flight
# filter, whose start-up bank holds several hypotheses for longer than these runs last.
STUDY_FILTER = DEFAULT_FILTER
STUDY_RUN_S = 90.0  # the in-process run the live ones are judged against (conftest.study_run_90s)
VCAN0 = Path("/sys/class/net/vcan0")
# ci/vcan/vm.py sets HIL_VCAN_REQUIRED: there, no vcan0 is a failure (conftest), not a
# suite of skips that would pass.
VCAN0_REQUIRED = bool(os.environ.get("HIL_VCAN_REQUIRED"))
needs_vcan0 = pytest.mark.skipif(
    not VCAN0.exists() and not VCAN0_REQUIRED, reason="needs a real vcan0: make test-vcan"
)
# A process's start in the VM is ~35 s (numba's import and cache load, Python 20-50x slower
# there): this is several times that, so a service that never says it listens fails the
# test, instead of holding the suite until the VM's timeout.
START_TIMEOUT_S = 300.0
# util-linux's setpriv: exec with no capabilities at all, none to gain back (root's are
# otherwise restored at exec). A uid of 0 then grants nothing beyond owning root's files.
NO_CAPABILITIES = (
    "setpriv",
    "--bounding-set",
    "-all",
    "--inh-caps",
    "-all",
    "--ambient-caps",
    "-all",
    "--securebits",
    "+noroot,+noroot_locked",
    "--",
)


def hil(*args: str) -> list[str]:
    return [sys.executable, "-m", "hil", *args]


def hil_here(*args: str) -> str:
    """A ``hil`` command run in this process, by the main the console script calls (as the
    host suite does), for the commands with no peer to be apart from: each process a test
    starts costs the VM ~35 s before it does anything (numba's import and cache load). Its
    standard output; it must exit 0."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(list(args))
    assert rc == 0, (args, out.getvalue())
    return out.getvalue()


def rows_of(folder: Path) -> np.ndarray:
    """The estimate rows a service or replay wrote to ``folder``/estimates.csv."""
    return read_rows(folder / "estimates.csv")


class Service:
    """A running ``hil estimate``: its stderr is drained by a thread as it comes (a full pipe
    would stall the service), and it is listening once it has said so."""

    def __init__(self, cmd: list[str]) -> None:
        self.proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
        self._lines: list[str] = []
        self._listening = threading.Event()
        self._drain = threading.Thread(target=self._read_stderr, daemon=True)
        self._drain.start()

    def _read_stderr(self) -> None:
        for line in self.proc.stderr:
            self._lines.append(line)
            if "listening" in line:
                self._listening.set()
        self._listening.set()  # it has exited without saying so

    def wait_listening(self) -> None:
        self._listening.wait(START_TIMEOUT_S)
        assert any("listening" in line for line in self._lines), f"not listening: {self.said()}"

    def said(self) -> str:
        """What it wrote on stderr so far."""
        return "".join(self._lines)

    def stop(self) -> int:
        """SIGTERM, and its exit status once its stderr is read to the end."""
        self.proc.send_signal(signal.SIGTERM)
        rc = self.proc.wait(120)
        self._drain.join(10)
        return rc


class Live:
    """Processes on vcan0, stopped (SIGTERM, then SIGKILL) if a test leaves them running."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def spawn(self, cmd: list[str], **popen) -> subprocess.Popen:
        """A peer (candump, cangen, ``hil emulate``) that runs beside the test."""
        proc = subprocess.Popen(cmd, **popen)
        self.procs.append(proc)
        return proc

    def start_service(self, out: Path, *extra: str, unprivileged: bool = False) -> Service:
        """``hil estimate`` on vcan0, returned once it says it listens (after its warm-up).
        ``unprivileged``: without any capability when we are root (the VM is)."""
        cmd = hil("estimate", *BUS, "-f", str(STUDY_FILTER), "--rerun", "none", "-o", str(out), *extra)
        if unprivileged and os.geteuid() == 0:
            cmd = [*NO_CAPABILITIES, *cmd]
        service = Service(cmd)
        self.procs.append(service.proc)
        service.wait_listening()
        return service

    def stop_service(self, service: Service, out: Path) -> dict:
        """SIGTERM, as a lab's supervisor would: the service must exit 0 with its stats written."""
        assert service.stop() == 0, service.said()
        return json.loads((out / "stats.json").read_text())

    @staticmethod
    def capabilities_of(service: Service) -> dict[str, int]:
        """A running service's capability sets (CapEff, CapPrm, ...), from /proc."""
        status = Path(f"/proc/{service.proc.pid}/status").read_text().splitlines()
        return {k: int(v, 16) for k, v in (line.split(":\t") for line in status if line.startswith("Cap"))}

    def run(self, *cmd: str, timeout: float = 600) -> subprocess.CompletedProcess:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        assert done.returncode == 0, (cmd, done.stdout, done.stderr)
        return done

    def replay(self, capture: Path, out: Path) -> dict:
        """``hil replay`` of a capture offline; its JSON summary."""
        return json.loads(
            hil_here(
                "replay", str(capture), "-f", str(STUDY_FILTER), "--rerun", "none", "--json", "-o", str(out)
            )
        )

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(30)
                except subprocess.TimeoutExpired:
                    proc.kill()


def attitude_errors_deg(rows: np.ndarray, truth: dict[str, np.ndarray], after_s: float) -> np.ndarray:
    """Each row's attitude error against the truth, for the rows after mission time ``after_s``
    (a cold start of the seed scenario is within a few degrees by 30 s and converges by
    ~160 s: a short run is compared on its errors, not on a convergence time)."""
    return errors_against_truth(rows[rows[:, ROW.t_s] > after_s], truth).attitude_deg


def errors_deg_at(
    t_s: np.ndarray, q_est: np.ndarray, truth: dict[str, np.ndarray], after_s: float
) -> np.ndarray:
    """:func:`attitude_errors_deg` of estimates decoded from the bus: quaternions ``q_est`` at
    mission times ``t_s``, as rows with nothing else known."""
    rows = np.full((len(t_s), N_ROW), np.nan)
    rows[:, ROW.t_s], rows[:, Q] = t_s, q_est
    return attitude_errors_deg(rows, truth, after_s)


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))
