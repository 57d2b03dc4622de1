"""``hil estimate``: the estimator service on a live CAN bus.

Receives and decodes the sensor frames with the DBC, runs the filter, and publishes
ATT_QUAT, ATT_RATE and ATT_STATUS at the configured rate. Counts of received,
rejected (by reason) and lost frames are printed on exit and written as JSON.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import can

from estimator.core import Estimator
from estimator.node import CsvSink, EstimatorNode
from estimator.rerun_log import open_rerun
from hil.app.shutdown import StopRequested
from hil.cli.common import add_bus_arguments, positive_float
from hil.config.filter import load_filter
from hil.icd.codec import Codec
from hil.io import jsonout
from hil.io.bus import ReopeningBus, SafeWriter, check_record_path, ensure_folder, resolve_bus_config
from hil.resources import DEFAULT_FILTER


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("estimate", help="run the estimator service on a CAN bus", description=__doc__)
    add_bus_arguments(p)
    p.add_argument(
        "-f", "--filter", type=Path, default=DEFAULT_FILTER, help="filter file (default: filters/seed.toml)"
    )
    p.add_argument("--rerun", default="file", metavar="TARGET",
                   help="save:PATH, spawn, connect:URL or none (default: run.rrd in the output folder)")  # fmt: skip
    p.add_argument(
        "-r", "--record", type=Path, metavar="PATH", help="record the traffic (by extension: .log, .blf, ...)"
    )
    p.add_argument("-o", "--out", type=Path, help="output folder (default: runs/estimate-<date>-<time>)")
    p.add_argument(
        "--duration",
        type=positive_float,
        metavar="S",
        help="stop after S seconds (default: run until stopped)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = load_filter(args.filter)
    config = resolve_bus_config(args.interface, args.channel, bitrate=args.bitrate)
    out = args.out or Path("runs") / time.strftime("estimate-%Y%m%d-%H%M%S")
    ensure_folder(out)
    if args.record:
        check_record_path(args.record)
    codec = Codec.load()
    writer = rerun = csv_sink = live = None
    # Signals are taken from here on: a SIGTERM during the warm-up still ends with every
    # file complete and the stats written.
    with StopRequested() as stop:
        try:
            writer = SafeWriter(args.record) if args.record else None
            rerun = open_rerun(args.rerun, out / "run.rrd")
            csv_sink = CsvSink(out / "estimates.csv")
            estimator = Estimator(cfg, sinks=[csv_sink] + ([rerun.rows] if rerun else []))

            def publish(msg: can.Message) -> None:
                assert live is not None
                live.send(msg)
                if writer is not None:
                    writer.on_message_received(msg)

            node = EstimatorNode(codec, estimator, publish=publish, rerun=rerun)
            node.warm_up()
            listeners: list[can.Listener] = [node] + ([writer] if writer else [])
            sys.setswitchinterval(0.0005)  # the Notifier thread gets the GIL within 0.5 ms of a frame
            live = ReopeningBus(
                config, listeners, say=lambda text: print(f"hil estimate: {text}", file=sys.stderr)
            )
            print(f"hil estimate: listening on {config['interface']}:{config.get('channel')} "
                  f"(filter {cfg.source}); Ctrl-C to stop", file=sys.stderr)  # fmt: skip
            started = time.monotonic()

            def done() -> bool:
                return stop.requested or (
                    args.duration is not None and time.monotonic() - started >= args.duration
                )

            while not done():
                live.check(done)  # a bus that failed is reopened (said once), not idled on
                time.sleep(0.05)
        finally:
            if live is not None:
                live.close()
            for closer in (writer.stop if writer else None, rerun.close if rerun else None,
                           csv_sink.close if csv_sink else None):  # fmt: skip
                if closer is not None:
                    closer()
    stats = {**node.stats(), "bus_reopens": live.reopens}
    (out / "stats.json").write_text(jsonout.dumps(stats) + "\n", encoding="utf-8")
    rejected = ", ".join(f"{k} {v}" for k, v in stats["rejected"].items()) or "none"
    lost = ", ".join(f"{k} {v}" for k, v in stats["lost"].items()) or "none"
    print(f"received {stats['received']} frames, accepted {stats['accepted']}, rejected: {rejected}; lost: {lost}; "
          f"published {stats['estimates_published']} estimates -> {out}/stats.json")  # fmt: skip
    return 0
