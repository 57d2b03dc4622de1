"""The whole chain in one process on python-can's virtual bus: emulator → estimator → bus.

Two nodes share one virtual channel: the emulator's boards, and the estimator (which
publishes ATT_* back onto the channel). The recorder and an independent listener that
decodes everything ride on the boards' node. The nodes are drained synchronously
after each instant, so the run is deterministic and as fast as the code allows.
"""

from __future__ import annotations

import contextlib
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from estimator.core import Estimator, WarmStart
from estimator.evaluate import evaluate
from estimator.metrics import Accuracy
from estimator.node import CsvSink, EstimatorNode, RowCollector
from estimator.rerun_log import open_rerun
from hil.config.filter import FilterConfig
from hil.config.scenario import Scenario
from hil.icd.profile import icd_codec
from hil.icd.receiver import frames_to_block
from hil.icd.records import AttQuat, AttRate, AttStatus
from hil.io import jsonout
from hil.io.bus import Recorder, open_bus, resolve_bus_config
from hil.io.folders import ensure_folder, write_output
from hil.io.monitor import BusMonitor
from hil.io.truth_file import TruthWriter, read_truth, truth_metadata, truth_paths
from hil.physics.quaternion import quat_from_axis_angle, quat_mul
from sim_bus.emulator import Emulator, RunSummary, run_on_bus

BLOCK_INSTANTS = 32  # about 1.6 s of mission time at the seed scenario's rates
# What a run writes into its folder (RunFiles, summary.png), and a truth named the old way:
# replaced with --force (hil.io.folders).
RUN_WRITES = (
    "capture.log",
    "capture.log.truth.csv",
    "capture.log.truth.json",
    "capture.truth.csv",
    "capture.truth.json",
    "estimates.csv",
    "run.rrd",
    "summary.json",
    "summary.png",
)


@dataclass
class RunFiles:
    folder: Path
    capture: Path
    truth: Path
    estimates: Path
    rrd: Path
    summary: Path

    @classmethod
    def in_folder(cls, folder: Path, capture_name: str = "capture.log") -> RunFiles:
        capture = folder / capture_name
        return cls(
            folder,
            capture,
            truth_paths(capture)[0],
            folder / "estimates.csv",
            folder / "run.rrd",
            folder / "summary.json",
        )


@dataclass
class RunResult:
    files: RunFiles
    emulation: RunSummary
    accuracy: Accuracy | None
    node_stats: dict[str, object]
    monitor: BusMonitor
    rows: np.ndarray
    extra: dict[str, object] = field(default_factory=dict)
    truth: dict[str, np.ndarray] | None = None  # the truth file as read back (hil.io.truth_file)


def warm_start_near(
    t_s: float,
    q_true: np.ndarray,
    omega_true_rad_s: np.ndarray,
    offset_deg: float = 10.0,
    rate_offset_deg_s: float = 0.05,
    seed: int = 0,
) -> WarmStart:
    """An estimate ``offset_deg`` from the truth at ``t_s`` about a random axis, and the rate
    ``rate_offset_deg_s`` off on every axis, with a covariance to match."""
    rng = np.random.default_rng(seed)
    q = quat_mul(np.asarray(q_true), quat_from_axis_angle(rng.standard_normal(3), np.radians(offset_deg)))
    signs = rng.choice([-1.0, 1.0], 3)
    w = np.asarray(omega_true_rad_s) + signs * np.radians(rate_offset_deg_s)
    return WarmStart(t_s, q, w, offset_deg, np.radians(rate_offset_deg_s))


def warm_start_from_truth(sc: Scenario, seed: int = 0) -> WarmStart:
    """:func:`warm_start_near` the scenario's initial state."""
    return warm_start_near(
        0.0, np.asarray(sc.initial.q_orb2b), np.asarray(sc.initial.omega_b_rad_s), seed=seed
    )


def run_in_process(
    sc: Scenario,
    cfg: FilterConfig,
    folder: Path,
    *,
    warm_start: WarmStart | None = None,
    rerun_target: str | None = "file",
    should_stop: Callable[[], bool] = lambda: False,
    on_progress: Callable[[float], None] | None = None,
) -> RunResult:
    ensure_folder(folder)
    files = RunFiles.in_folder(folder)
    codec = icd_codec()
    config = resolve_bus_config("virtual", f"hil-{uuid.uuid4().hex[:12]}")
    with contextlib.ExitStack() as stack:
        emu_bus = stack.enter_context(open_bus(config, preserve_timestamps=True))
        est_bus = stack.enter_context(open_bus(config, preserve_timestamps=True))
        # Two nodes: the boards' and the estimator's. The recorder and an independent
        # listener ride on the boards' node (on the virtual bus every receiving node costs a
        # deep copy of every frame): they take the boards' frames as sent and the
        # estimates as received.
        monitor = BusMonitor(codec, keep=(AttQuat, AttRate, AttStatus))
        recorder = stack.enter_context(Recorder(config, files.capture, listeners=(monitor,), node=emu_bus))
        truth_writer = stack.enter_context(TruthWriter(files.truth, truth_metadata(sc)))
        rerun = open_rerun(rerun_target, files.rrd, should_stop)
        if rerun is not None:
            stack.enter_context(rerun)
        collector = RowCollector()
        csv_sink = stack.enter_context(CsvSink(files.estimates, cfg.estimate.augmented))
        sinks = [collector, csv_sink] + ([rerun.rows] if rerun else [])
        estimator = Estimator(cfg, warm_start=warm_start, sinks=sinks)
        node = EstimatorNode(codec, estimator, publish=est_bus.send, rerun=rerun)

        # The estimator takes the frames of BLOCK_INSTANTS instants at a time (one compiled
        # call instead of one per frame); the recorder then merges the boards' frames and
        # the estimates in timestamp order.
        pending: list[can.Message] = []
        instants = [0]

        def estimate(final: bool = False) -> None:
            while (msg := est_bus.recv(0.0)) is not None:
                pending.append(msg)
            instants[0] += 1
            if pending and (final or instants[0] % BLOCK_INSTANTS == 0):
                node.on_block(frames_to_block(pending))
                pending.clear()
                recorder.drain()

        emulation = run_on_bus(
            Emulator(sc, codec, truth_writer=truth_writer),
            emu_bus,
            sc.simulation.duration_s,
            should_stop=should_stop,
            on_progress=on_progress,
            after_send=(estimate,),
            on_sent=recorder.sent,
        )
        estimate(final=True)
        recorder.drain()
        emulation.recorded = recorder.count
        truth_writer.close()  # complete before it is read back
        rows = collector.array()
        truth = read_truth(files.truth) if len(rows) else None
        acc = evaluate(rows, truth, rerun) if len(rows) else None
        return RunResult(files, emulation, acc, node.stats(), monitor, rows, truth=truth)


def write_summary(result: RunResult, sc: Scenario, cfg: FilterConfig, regime: str) -> dict[str, object]:
    acc = result.accuracy.as_dict() if result.accuracy else {}
    s = result.monitor.receiver.stats
    summary = {
        "scenario": sc.source,
        "filter": cfg.source,
        "start": regime,
        **acc,
        "mission_time_s": result.emulation.mission_time_s,
        "wall_time_s": round(result.emulation.wall_time_s, 3),
        "bus": {
            "frames_sent_by_boards": result.emulation.frames_sent,
            "listener": s.as_dict(),
            "estimator": result.node_stats,
        },
        "files": {k: str(v) for k, v in vars(result.files).items() if k != "folder"},
        **result.extra,
    }
    write_output(result.files.summary, jsonout.dumps(summary) + "\n")
    return summary
