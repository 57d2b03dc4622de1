"""``hil emulate``: play the gyro board, the magnetometer board and the OBC clock on a bus."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from hil.cli.common import (
    add_bus_arguments,
    add_profile_argument,
    add_scenario_arguments,
    bus_config_from_args,
    progress_bar,
    scenario_from_args,
    speed_arg,
)

if TYPE_CHECKING:
    from sim_bus.emulator import RunSummary


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "emulate",
        help="run the sensor boards on a CAN bus",
        description="Run both sensor boards and the OBC clock on a CAN bus from a scenario. "
        "The truth goes to a file beside the capture, never onto the bus.",
    )
    add_bus_arguments(p)
    add_scenario_arguments(p)
    p.add_argument(
        "--speed",
        type=speed_arg,
        default=None,
        metavar="X",
        help="X times real time, or 'max' for as fast as the bus takes the frames "
        "(default: max on the virtual bus, 1 elsewhere)",
    )
    p.add_argument(
        "-r",
        "--record",
        type=Path,
        metavar="PATH",
        help="record the bus with python-can's writer for the extension (.log candump, .blf, .asc, .mf4, "
        "...; an .mf4 is written when the run ends, so a SIGKILL loses it whole); the truth goes beside "
        "it as PATH.truth.csv/.json (default: not recorded)",
    )
    p.add_argument("--truth", type=Path, metavar="CSV", help="truth file when not recording (default: none)")
    p.add_argument(
        "--force",
        action="store_true",
        help="replace a capture (and its truth) already at --record's PATH, or the --truth file; "
        "without, an existing one is refused",
    )
    add_profile_argument(p, with_filter=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.app.bus_profile import profile_for
    from hil.app.emulate import emulate  # in-function, for start-up time: the run imports numba

    sc = scenario_from_args(args)
    config = bus_config_from_args(args)
    say = lambda note: print(f"hil emulate: {note}", file=sys.stderr)  # noqa: E731
    profile = profile_for(args.profile, epoch_utc=sc.simulation.epoch_utc, say=say)
    with progress_bar(sc.simulation.duration_s, "emulate") as update:
        result = emulate(
            sc,
            config,
            speed=args.speed,
            record=args.record,
            truth_csv=args.truth,
            on_progress=update,
            profile=profile,
            force=args.force,
        )
    if result.stopped_by:
        print(f"hil emulate: stopped by {result.stopped_by}; files closed", file=sys.stderr)
    print(format_summary(result.summary, result.capture, result.truth))
    return 0


def format_summary(s: RunSummary, record: Path | None, truth_csv: Path | None) -> str:
    ratio = s.mission_time_s / s.wall_time_s if s.wall_time_s > 0 else float("inf")
    lines = [
        f"emulated {s.mission_time_s:.1f} s of mission time in {s.wall_time_s:.2f} s "
        f"({ratio:.1f}× real time)",
        "frames sent: "
        + ", ".join(f"{k} {v}" for k, v in sorted(s.sent.items()))
        + f" (total {s.frames_sent})",
    ]
    if s.send_errors:
        lines.append(f"send errors: {s.send_errors}")
    if s.withheld:
        lines.append(
            "withheld while the CANopen node was not OPERATIONAL: "
            + ", ".join(f"{k} {v}" for k, v in sorted(s.withheld.items()))
        )
    if s.stalls:
        lines.append(
            f"pacing stalled {s.stalls} times ({s.stalled_s:.2f} s in all): resumed from there, no burst"
        )
    if record:
        errors = f"; its bus was down or errored {s.record_errors} times" if s.record_errors else ""
        lines.append(f"capture: {record} ({s.recorded} frames{errors})")
    if truth_csv:
        lines.append(f"truth:   {truth_csv}")
    return "\n".join(lines)
