"""``hil replay CAPTURE``: the estimator over a recorded capture, with metrics when the truth is known."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from estimator.core import Estimator, WarmStart
from estimator.evaluate import evaluate
from estimator.node import CsvSink, EstimatorNode, RowCollector
from estimator.rerun_log import open_rerun
from hil.app.pipeline import warm_start_near
from hil.app.replay import replay_into
from hil.app.shutdown import StopRequested
from hil.cli.common import add_bus_arguments, positive_float
from hil.config.filter import load_filter
from hil.errors import HilError
from hil.icd.codec import Codec
from hil.io import jsonout
from hil.io.bus import ensure_folder, open_bus, resolve_bus_config
from hil.io.truth_file import read_truth, truth_paths
from hil.resources import DEFAULT_FILTER


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("replay", help="run the estimator over a capture (.log, .blf, .asc, ...)",
                       description=__doc__)  # fmt: skip
    p.add_argument("capture", type=Path, help="python-can capture: candump .log, .blf, .asc, .csv, .trc")
    p.add_argument("-t", "--truth", type=Path,
                   help="truth CSV for error metrics (default: the one beside the capture, if there)")  # fmt: skip
    p.add_argument(
        "-f", "--filter", type=Path, default=DEFAULT_FILTER, help="filter file (default: filters/seed.toml)"
    )
    pace = p.add_mutually_exclusive_group()
    pace.add_argument(
        "--realtime", action="store_true", help="keep the capture's timing (python-can MessageSync)"
    )
    pace.add_argument(
        "--speed", type=positive_float, metavar="X", help="play at X times the capture's timing"
    )
    p.add_argument(
        "--to-bus", action="store_true", help="also play the frames and the estimates onto the bus below"
    )
    add_bus_arguments(p)
    p.add_argument("-o", "--out", type=Path, help="output folder (default: CAPTURE-stem.replay/ beside it)")
    p.add_argument("--rerun", default="file", metavar="TARGET",
                   help="save:PATH, spawn, connect:URL, or none (default: run.rrd in the output folder)")  # fmt: skip
    p.add_argument("--warm-start", action="store_true", help="start from the truth, 10° and 0.05 deg/s off")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = load_filter(args.filter)
    capture: Path = args.capture
    if not capture.is_file():
        raise HilError(f"{capture}: no such capture file")
    truth_csv = args.truth or (truth_paths(capture)[0] if truth_paths(capture)[0].exists() else None)
    truth = read_truth(truth_csv) if truth_csv else None
    if args.warm_start and truth is None:
        raise HilError("--warm-start needs the truth (--truth FILE)")
    out = args.out or capture.with_name(capture.stem + ".replay")
    ensure_folder(out)
    codec = Codec.load()
    rerun = open_rerun(args.rerun, out / "run.rrd")
    collector, csv_sink = RowCollector(), CsvSink(out / "estimates.csv")
    warm = _warm_from_truth(truth) if args.warm_start and truth is not None else None
    estimator = Estimator(cfg, warm_start=warm, sinks=[collector, csv_sink] + ([rerun.rows] if rerun else []))
    bus = (
        open_bus(resolve_bus_config(args.interface, args.channel, bitrate=args.bitrate))
        if args.to_bus
        else None
    )
    node = EstimatorNode(codec, estimator, publish=bus.send if bus else None, rerun=rerun)
    try:
        with StopRequested() as stop:
            frames = replay_into(node, capture, realtime=args.realtime, speed=args.speed, to_bus=bus,
                                 should_stop=stop)  # fmt: skip
        rows = collector.array()
        acc = evaluate(rows, truth, rerun) if truth is not None and len(rows) else None
    finally:
        csv_sink.close()
        if rerun:
            rerun.close()
        if bus:
            bus.shutdown()
    summary = {
        "capture": str(capture),
        "frames": frames,
        "truth": str(truth_csv) if truth_csv else None,
        "filter": cfg.source,
        **(acc.as_dict() if acc else {}),
        "bus": node.stats(),
        "files": {"estimates": str(out / "estimates.csv"), "rrd": str(out / "run.rrd") if rerun else None},
    }
    (out / "summary.json").write_text(jsonout.dumps(summary) + "\n", encoding="utf-8")
    if args.json:
        print(jsonout.dumps(summary))
    else:
        print(f"replayed {frames} frames of {capture}: {len(rows)} filter updates, "
              f"{node.estimator.published} estimates -> {out / 'estimates.csv'}")  # fmt: skip
        if acc:
            e = acc.as_dict()
            print(f"convergence {e['convergence_time_s']:.1f} s, ⟨σ_q⟩ {e['sigma_q']:.5f}, "
                  f"⟨σ_ω⟩ {e['sigma_w_deg_s']:.5f} deg/s, ARMSE {e['armse']:.5f}, attitude error mean "
                  f"{e['attitude_error_deg']['mean']:.3f}° RMS {e['attitude_error_deg']['rms']:.3f}°")  # fmt: skip
    if stop.requested:
        print(f"hil replay: stopped by {stop.signal_name}; files closed", file=sys.stderr)
    return 0


def _warm_from_truth(truth: dict[str, np.ndarray]) -> WarmStart:
    """The demo's warm start, about the truth file's first row."""
    q = np.array([truth[f"q{i}"][0] for i in range(4)])
    w = np.array([truth[f"omega_{a}_rad_s"][0] for a in "xyz"])
    return warm_start_near(float(truth["t_s"][0]), q, w)
