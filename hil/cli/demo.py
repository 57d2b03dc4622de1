"""``hil demo``: the seed scenario for one orbit on python-can's in-process virtual bus.

The emulator plays both boards and the OBC clock; a second node listens through a
python-can Notifier, checks every frame against the bus contract and times each
stream; a third records the bus. Everything lands in a run folder.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import uuid
from pathlib import Path

import can

from hil.bus import open_bus, resolve_bus_config
from hil.cli.common import add_scenario_arguments, scenario_from_args
from hil.cli.emulate import emulate
from hil.codec import Codec
from hil.monitor import BusMonitor
from hil.truth import truth_paths

STREAMS = ("OBC_TIME", "GYRO_RATE", "GYRO_HK", "MAG_FIELD", "MAG_HK")


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "demo",
        help="the whole chain on the in-process virtual bus (the README's main command)",
        description=__doc__,
    )
    add_scenario_arguments(p)
    p.add_argument("-o", "--out", type=Path, help="run folder (default: runs/demo-<date>-<time>)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON instead of a table")
    p.set_defaults(func=run)


def expected_rates_hz(sc) -> dict[str, float]:
    return {
        "OBC_TIME": sc.simulation.obc_time_rate_hz,
        "GYRO_RATE": sc.gyro.rate_hz,
        "GYRO_HK": sc.gyro.hk_rate_hz,
        "MAG_FIELD": sc.mag.rate_hz,
        "MAG_HK": sc.mag.hk_rate_hz,
    }


def run(args: argparse.Namespace) -> int:
    sc = scenario_from_args(args)
    out = args.out or Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    capture = out / "capture.log"
    config = resolve_bus_config("virtual", f"hil-demo-{uuid.uuid4().hex[:8]}")
    codec = Codec.load()
    monitor = BusMonitor(codec)
    listen_bus = open_bus(config)
    notifier = can.Notifier(listen_bus, [monitor])
    try:
        summary = emulate(
            sc,
            config,
            speed=None,
            record=capture,
            truth_csv=truth_paths(capture)[0],
            show_progress=not args.json,
        )
        deadline = time.monotonic() + 5.0  # let the listener's thread take the last frames
        while monitor.received < summary.frames_sent and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        notifier.stop()
        listen_bus.shutdown()
    stats = monitor.receiver.stats
    result = {
        "scenario": sc.source,
        "mission_time_s": summary.mission_time_s,
        "wall_time_s": round(summary.wall_time_s, 3),
        "speedup": round(summary.mission_time_s / summary.wall_time_s, 1) if summary.wall_time_s else None,
        "frames_sent": summary.frames_sent,
        "frames_received": stats.received,
        "rejected": dict(stats.rejected),
        "lost": dict(stats.lost),
        "streams": {
            name: {
                "frames": stats.accepted_by_frame.get(name, 0),
                "rate_hz": round(monitor.rate_hz(name), 4),
                "configured_hz": rate,
            }
            for name, rate in expected_rates_hz(sc).items()
        },
        "files": {"capture": str(capture), "truth": str(truth_paths(capture)[0])},
    }
    (out / "summary.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(format_table(result, out))
    ok = stats.received == summary.frames_sent and not stats.rejected and not stats.lost
    if not ok:
        print("hil demo: the listener did not receive every frame intact", file=sys.stderr)
    return 0 if ok else 1


def format_table(r: dict, out: Path) -> str:
    rows = [f"{'stream':<10} {'frames':>7} {'rate, Hz':>9} {'configured':>10}"]
    for name, s in r["streams"].items():
        rows.append(f"{name:<10} {s['frames']:>7} {s['rate_hz']:>9.3f} {s['configured_hz']:>10.3f}")
    rej = ", ".join(f"{k} {v}" for k, v in r["rejected"].items()) or "none"
    lost = ", ".join(f"{k} {v}" for k, v in r["lost"].items()) or "none"
    return "\n".join(
        [
            f"hil demo: {r['mission_time_s']:.0f} s of mission time in {r['wall_time_s']:.1f} s "
            f"({r['speedup']}× real time) on the in-process virtual bus",
            *rows,
            f"received {r['frames_received']} of {r['frames_sent']} frames; rejected: {rej}; lost: {lost}",
            "(the estimator joins this demo with the estimator issue)",
            f"run folder: {out}",
        ]
    )
