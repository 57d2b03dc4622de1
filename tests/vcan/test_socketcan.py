"""The vcan suite: the real SocketCAN path, on a kernel vcan0 (here inside ci/vcan/vm.py's VM).

python3 ci/vcan/vm.py -- python -m pytest -p no:cacheprovider tests/vcan
"""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from estimator.config import load_filter
from estimator.core import ROW_FIELDS
from estimator.evaluate import evaluate
from estimator.node import read_estimates
from estimator.pipeline import run_in_process
from hil.codec import AttStatus, Codec
from hil.monitor import BusMonitor
from hil.scenario import with_overrides
from hil.truth import read_truth

pytestmark = pytest.mark.skipif(
    not Path("/sys/class/net/vcan0").exists(),
    reason="needs a real vcan0: python3 ci/vcan/vm.py -- python -m pytest tests/vcan",
)


def hil(*args):
    return [sys.executable, "-m", "hil", *args]


def test_emulate_and_estimate_as_separate_processes_match_the_in_process_run(seed, tmp_path):
    """``hil emulate`` and ``hil estimate`` on vcan0 with kernel timestamps, a third python-can
    listener decoding the estimates: the accuracy is the in-process run's."""
    duration, speed = 90.0, 1.5
    est = subprocess.Popen(hil("estimate", "-i", "socketcan", "-c", "vcan0", "--rerun", "none", "-o",
                               str(tmp_path / "est")), stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        line = est.stderr.readline()  # after its warm-up, the service says it listens
        assert "listening" in line, line
        bus = can.Bus(interface="socketcan", channel="vcan0")
        monitor = BusMonitor(Codec.load(), keep=(AttStatus,))
        notifier = can.Notifier(bus, [monitor])
        try:
            emu = subprocess.run(hil("emulate", "-i", "socketcan", "-c", "vcan0", "-d", str(duration), "--speed",
                                     str(speed), "--record", str(tmp_path / "cap.log")),
                                 capture_output=True, text=True, timeout=600)  # fmt: skip
            assert emu.returncode == 0, emu.stderr
            time.sleep(2.0)
        finally:
            notifier.stop()
            bus.shutdown()
    finally:
        est.send_signal(signal.SIGTERM)
        est.wait(120)
    assert est.returncode == 0
    stats = json.loads((tmp_path / "est" / "stats.json").read_text())
    # The estimates at 10 Hz, decoded by an independent node (the service's own count beside).
    assert len(monitor.kept) > 0.9 * duration * 10, {k: stats[k] for k in ("received", "estimates_published")}
    rows_dict = read_estimates(tmp_path / "est" / "estimates.csv")
    rows = np.column_stack([rows_dict[name] for name in ROW_FIELDS])
    live = evaluate(rows, read_truth(tmp_path / "cap.truth.csv"))
    inproc = run_in_process(with_overrides(seed, simulation={"duration_s": duration}), load_filter(),
                            tmp_path / "inproc", rerun_target=None).accuracy  # fmt: skip
    assert inproc is not None
    assert abs(live.convergence_time_s - inproc.convergence_time_s) < 10.0
    assert live.attitude_error_rms_deg < 1.5 * inproc.attitude_error_rms_deg
