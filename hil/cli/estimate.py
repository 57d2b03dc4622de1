"""``hil estimate``: the estimator service on a live CAN bus.

Receives and decodes the sensor frames by the bus profile (the ICD's by default), runs the
filter, and publishes the estimates at the configured rate: ATT_QUAT, ATT_RATE and ATT_STATUS
on the ICD, the profile's [estimate] messages otherwise (none if it has none). Counts of received,
rejected (by reason) and lost frames are printed on exit and written as JSON.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.cli.common import (
    StatusLine,
    add_bus_arguments,
    add_flight_arguments,
    add_out_arguments,
    add_profile_argument,
    bus_config_from_args,
    flight_filter_from_args,
    positive_float,
    verdict_exit,
)
from hil.cli.rerun_arg import rerun_target


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("estimate", help="run the estimator service on a CAN bus", description=__doc__)
    add_bus_arguments(p)
    add_flight_arguments(p)
    p.add_argument(
        "--rerun",
        type=rerun_target,
        default="file",
        metavar="TARGET",
        help="save:PATH, spawn, connect:URL or none (default: run.rrd in the output folder)",
    )
    p.add_argument(
        "-r",
        "--record",
        type=Path,
        metavar="PATH",
        help="record the traffic (by extension: .log, .blf, .mf4, ...; an .mf4 is written when the "
        "service stops, so a SIGKILL loses it whole; default: not recorded)",
    )
    add_out_arguments(p, "runs/estimate-<date>-<time>")
    p.add_argument(
        "-d",
        "--duration",
        type=positive_float,
        metavar="S",
        help="stop after S seconds (default: run until stopped)",
    )
    add_profile_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.app.bus_profile import profile_for
    from hil.app.service import run_service  # in-function, for start-up time: the service imports numba

    cfg = flight_filter_from_args(args)
    config = bus_config_from_args(args)
    with StatusLine("hil estimate: ") as status:

        def say(text: str) -> None:
            status.clear()
            print(f"hil estimate: {text}", file=sys.stderr)

        profile = profile_for(args.profile, cfg, say=say)

        served = run_service(
            cfg,
            config,
            out=args.out,
            force=args.force,
            record=args.record,
            rerun_target=args.rerun,
            duration_s=args.duration,
            say=say,
            on_status=lambda text: status(text, now=True),
            profile=profile,
        )
    stats = served.stats
    rejected = ", ".join(f"{k} {v}" for k, v in stats["rejected"].items()) or "none"
    lost = ", ".join(f"{k} {v}" for k, v in stats["lost"].items()) or "none"
    print(
        f"received {stats['received']} frames, accepted {stats['accepted']}, rejected: {rejected}; lost: {lost}; "
        + (
            f"published {stats['estimates_published']} estimates"
            if profile.publishes
            else f"made {stats['estimates_published']} estimates (none on the bus: the profile has no [estimate])"
        )
        + f" -> {served.folder}/stats.json"
    )
    return verdict_exit("hil estimate", served.verdict, None, why=served.why)
