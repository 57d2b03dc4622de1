"""What several tests do the same way: the emulator's frames through the receiver (and into an
estimator), and the emulator on a virtual bus recorded to a capture. Tests only: production
code never imports this."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from pathlib import Path

import can
import numpy as np

from estimator.core import Estimator, WarmStart
from estimator.node import RowCollector
from hil.config.filter import FilterConfig
from hil.config.scenario import Scenario
from hil.icd.codec import Codec
from hil.icd.receiver import Receiver
from hil.icd.records import Record
from hil.io.bus import Recorder, open_bus, resolve_bus_config
from hil.io.truth_file import TruthInMemory, TruthWriter, read_truth, truth_metadata
from sim_bus.emulator import Emulator, RunSummary, run_on_bus

REPO = Path(__file__).resolve().parents[1]


def decoded_instants(
    sc: Scenario,
    codec: Codec,
    *,
    duration_s: float | None = None,
    timestamp_base_s: float = 0.0,
    truth_writer: object | None = None,
    restamp: Callable[[list[can.Message]], None] | None = None,
    rx: Receiver | None = None,
) -> Iterator[tuple[float, list[Record]]]:
    """Each instant of the emulator's frames (no bus; stamped ``timestamp_base_s`` + mission
    time, then changed in place by ``restamp`` if given, as a live bus would stamp them),
    decoded by one receiver: (mission time, the records it accepted)."""
    rx = rx or Receiver(codec)
    duration = sc.simulation.duration_s if duration_s is None else duration_s
    for t_s, frames in Emulator(sc, codec, truth_writer=truth_writer).frames(duration, timestamp_base_s):
        if restamp is not None:
            restamp(frames)
        yield t_s, [rec for rec in map(rx.accept, frames) if rec is not None]


def run_filter(
    sc: Scenario,
    cfg: FilterConfig,
    warm: WarmStart | None = None,
    *,
    on_step: Callable[[Estimator, TruthInMemory], None] | None = None,
) -> tuple[Estimator, np.ndarray, dict[str, np.ndarray]]:
    """The emulator's frames straight into an estimator (the codec in between): the estimator,
    its rows and the truth. ``on_step(est, truth)`` after each instant once the filter runs."""
    codec = Codec.load()
    tap = TruthInMemory()
    rows = RowCollector()
    est = Estimator(cfg, warm_start=warm, sinks=[rows])
    for _, records in decoded_instants(sc, codec, truth_writer=tap):
        for rec in records:
            est.process(rec)
        if on_step is not None and est.bank:
            on_step(est, tap)
    return est, rows.array(), tap.truth()


def emulate_to_capture(
    sc: Scenario, codec: Codec, folder: Path, name: str, **run_kwargs: object
) -> tuple[RunSummary, Path, dict[str, np.ndarray]]:
    """The emulator on a fresh virtual channel, recorded by a separate node to ``name``.log
    with its truth beside it: the run's summary, the capture and the truth."""
    config = resolve_bus_config("virtual", f"test-{name}-{time.monotonic_ns()}")
    capture = folder / f"{name}.log"
    with ExitStack() as stack:
        bus = open_bus(config, preserve_timestamps=True)
        stack.callback(bus.shutdown)
        recorder = stack.enter_context(Recorder(config, capture))
        truth = stack.enter_context(TruthWriter(folder / f"{name}.truth.csv", truth_metadata(sc)))
        summary = run_on_bus(
            Emulator(sc, codec, truth_writer=truth),
            bus,
            sc.simulation.duration_s,
            recorder=recorder,
            **run_kwargs,
        )
    return summary, capture, read_truth(folder / f"{name}.truth.csv")


def start_emulate(capture: Path, **popen: object) -> subprocess.Popen:
    """``hil emulate`` in a process of its own: the virtual bus at real time for up to 600 s,
    recorded to ``capture`` with its truth beside it (``popen``: subprocess.Popen's options)."""
    cmd = [
        sys.executable,
        "-m",
        "hil",
        "emulate",
        "-i",
        "virtual",
        "--speed",
        "1",
        "-d",
        "600",
        "-r",
        str(capture),
    ]
    return subprocess.Popen(cmd, cwd=REPO, **popen)  # type: ignore[call-overload]
