"""Replay (``hil replay``): the estimator's code path over a python-can capture, as fast as
possible or paced, with metrics when the truth is known."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from estimator.core import Estimator, WarmStart
from estimator.evaluate import evaluate
from estimator.node import CsvSink, EstimatorNode, RowCollector
from estimator.rerun_log import open_rerun
from estimator.summary_figure import write_summary_png
from hil.app.pipeline import warm_start_near
from hil.app.shutdown import StopRequested
from hil.config.filter import FilterConfig
from hil.errors import HilError
from hil.icd.codec import Codec
from hil.io import jsonout
from hil.io.bus import open_bus
from hil.io.capture import paced, read_blocks, read_capture
from hil.io.folders import ensure_folder
from hil.io.truth_file import read_truth, truth_paths


def replay_into(
    node: EstimatorNode,
    capture: str | Path,
    *,
    realtime: bool = False,
    speed: float | None = None,
    to_bus: can.BusABC | None = None,
    should_stop: Callable[[], bool] = lambda: False,
    on_progress: Callable[[int], None] | None = None,
) -> int:
    """Feed a capture to ``node`` (and onto ``to_bus``); returns the number of frames read."""
    n = 0
    if not realtime and speed is None and to_bus is None:
        for block in read_blocks(capture):
            if should_stop():
                break
            node.on_block(block)
            n += len(block)
            if on_progress is not None:
                on_progress(n)
        return n
    for msg in paced(read_capture(capture), realtime=realtime, speed=speed):
        if should_stop():
            break
        if to_bus is not None:
            try:
                to_bus.send(msg)
            except can.CanError:
                node.publish_errors += 1
        node.on_message_received(msg)
        n += 1
        if on_progress is not None and n % 10000 == 0:
            on_progress(n)
    return n


@dataclass(frozen=True)
class Replay:
    summary: dict[str, Any]  # as in summary.json
    frames: int  # read from the capture
    updates: int  # filter updates: rows of estimates.csv
    estimates_published: int
    accuracy: dict[str, Any] | None  # the metrics against the truth, when it is known
    folder: Path
    stopped_by: str | None  # the signal that ended the replay early (SIGINT, SIGTERM), if one did


def replay_capture(
    capture: Path,
    cfg: FilterConfig,
    *,
    truth_csv: Path | None = None,
    out: Path | None = None,
    realtime: bool = False,
    speed: float | None = None,
    bus_config: dict[str, Any] | None = None,
    rerun_target: str | None = "file",
    warm_start: bool = False,
) -> Replay:
    """The estimator over ``capture`` into ``out`` (default ``CAPTURE-stem.replay/`` beside it):
    estimates.csv, run.rrd (by default), summary.json and summary.png.

    ``truth_csv``: the truth for metrics (default: the one beside the capture, if there);
    ``realtime``/``speed``: keep the capture's timing, or X times it; ``bus_config``: also
    play the frames and the estimates onto that bus; ``warm_start``: start 10° and
    0.05 deg/s from the truth's first row.
    """
    if not capture.is_file():
        raise HilError(f"{capture}: no such capture file")
    beside = truth_paths(capture)[0]
    truth_csv = truth_csv or (beside if beside.exists() else None)
    truth = read_truth(truth_csv) if truth_csv else None
    if warm_start and truth is None:
        raise HilError("--warm-start needs the truth (--truth FILE)")
    out = out or capture.with_name(capture.stem + ".replay")
    ensure_folder(out)
    codec = Codec.load()
    with contextlib.ExitStack() as stack:
        rerun = open_rerun(rerun_target, out / "run.rrd")
        if rerun is not None:
            stack.enter_context(rerun)
        collector = RowCollector()
        csv_sink = stack.enter_context(CsvSink(out / "estimates.csv", cfg.estimate.augmented))
        warm = _warm_from_truth(truth) if warm_start and truth is not None else None
        estimator = Estimator(
            cfg, warm_start=warm, sinks=[collector, csv_sink] + ([rerun.rows] if rerun else [])
        )
        bus = stack.enter_context(open_bus(bus_config)) if bus_config is not None else None
        node = EstimatorNode(codec, estimator, publish=bus.send if bus else None, rerun=rerun)
        with StopRequested() as stop:
            frames = replay_into(node, capture, realtime=realtime, speed=speed, to_bus=bus, should_stop=stop)
        rows = collector.array()
        acc = evaluate(rows, truth, rerun) if truth is not None and len(rows) else None
    summary = {
        "capture": str(capture),
        "frames": frames,
        "truth": str(truth_csv) if truth_csv else None,
        "filter": cfg.source,
        **(acc.as_dict() if acc else {}),
        "bus": node.stats(),
        "files": {
            "estimates": str(out / "estimates.csv"),
            "rrd": str(out / "run.rrd") if rerun else None,
            "summary_png": str(out / "summary.png"),
        },
    }
    (out / "summary.json").write_text(jsonout.dumps(summary) + "\n", encoding="utf-8")
    write_summary_png(
        out / "summary.png", rows, truth, f"hil replay {capture.name} ({Path(cfg.source).name})"
    )
    return Replay(
        summary,
        frames,
        len(rows),
        node.estimator.published,
        acc.as_dict() if acc else None,
        out,
        stop.signal_name if stop.requested else None,
    )


def _warm_from_truth(truth: dict[str, np.ndarray]) -> WarmStart:
    """The demo's warm start, about the truth file's first row."""
    q = np.array([truth[f"q{i}"][0] for i in range(4)])
    w = np.array([truth[f"omega_{a}_rad_s"][0] for a in "xyz"])
    return warm_start_near(float(truth["t_s"][0]), q, w)
