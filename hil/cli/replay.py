"""``hil replay CAPTURE``: the estimator over a recorded capture, with metrics when the truth is known."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from hil.cli.common import (
    StatusLine,
    add_bus_arguments,
    add_flight_arguments,
    add_out_arguments,
    add_profile_argument,
    bus_config_from_args,
    final_error_lines,
    flight_filter_from_args,
    fmt,
    paced_speed,
    verdict_exit,
)
from hil.cli.rerun_arg import rerun_target
from hil.errors import HilError
from hil.io import jsonout


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "replay", help="run the estimator over a capture (.log, .blf, .asc, ...)", description=__doc__
    )
    p.add_argument(
        "capture", type=Path, help="python-can capture: candump .log, .blf, .asc, .csv, .trc, .db, .mf4"
    )
    p.add_argument(
        "--stream",
        action="store_true",
        help="the capture may be a FIFO or device (a pipe from candump or zcat: read once, as it "
        "comes; not .mf4 or .db); without it only a regular file is read",
    )
    p.add_argument(
        "-t",
        "--truth",
        type=Path,
        help="the truth for error metrics: a truth CSV, or a numpy .npz of t, q, w (docs/cli.md) "
        "(default: the CSV beside the capture, if there)",
    )
    add_flight_arguments(p)
    pace = p.add_mutually_exclusive_group()
    pace.add_argument(
        "--realtime",
        action="store_true",
        help="keep the capture's timing (a gap over 60 s is not waited for; a signal ends any wait)",
    )
    pace.add_argument(
        "--speed",
        type=paced_speed,
        metavar="X",
        help="play at X times the capture's timing, 0.001 to 1e6 (default: as fast as possible)",
    )
    p.add_argument(
        "--to-bus",
        action="store_true",
        help="also play the capture's frames and the new estimates onto the bus below "
        "(the capture's own ATT_* frames only with --echo-estimates)",
    )
    p.add_argument(
        "--echo-estimates",
        action="store_true",
        help="with --to-bus, play the capture's recorded ATT_* frames too (a flight computer then "
        "sees two estimates per instant)",
    )
    p.add_argument(
        "--map",
        action="append",
        type=channel_pair,
        metavar="REC=BUS",
        help="with --to-bus, as canplayer's vcan0=can0: play only the frames recorded on channel "
        "REC, onto channel BUS of the bus (repeatable; default: every frame, as recorded)",
    )
    add_bus_arguments(p)
    add_out_arguments(p, "CAPTURE.replay/ beside the capture, or a fresh CAPTURE.replay-2/, -3/, … if taken")
    p.add_argument(
        "--rerun",
        type=rerun_target,
        default="file",
        metavar="TARGET",
        help="save:PATH, spawn, connect:URL, or none (default: run.rrd in the output folder)",
    )
    p.add_argument("--warm-start", action="store_true", help="start from the truth, 10° and 0.05 deg/s off")
    add_profile_argument(p)
    p.add_argument(
        "--to-profile",
        type=Path,
        default=None,
        metavar="FILE",
        help="with --to-bus: play the frames and the estimates re-encoded into this bus profile, "
        "e.g. a vendor capture to a flight computer that speaks profiles/icd.toml (default: as recorded)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def accuracy_line(e: dict) -> str:
    """The replay's metrics against the truth in one line, in words where a figure is missing."""
    if not e.get("samples"):
        return "no metrics: the truth does not cover the capture's mission times"
    late = e.get("armse_after_burn_in", {})
    armse = (  # the study's, and the one `hil tune` scores, each by its name
        f"ARMSE {fmt(e['armse'], '.5f')} (six states, whole run), "
        f"ARMSE after {late.get('burn_in_s', 0):g} s {fmt(late.get('armse'), '.5f')} (hil tune's score)"
    )
    if e["convergence_time_s"] is None or e["convergence_time_s"] != e["convergence_time_s"]:
        return f"never converged (θ < 2° to the end); {armse}"
    err = e["attitude_error_deg"]
    return (
        f"convergence {e['convergence_time_s']:.1f} s, ⟨σ_q⟩ {fmt(e['sigma_q'], '.5f')}, "
        f"⟨σ_ω⟩ {fmt(e['sigma_w_deg_s'], '.5f')} deg/s, {armse}, attitude error "
        f"mean {fmt(err['mean'], '.3f')}° RMS {fmt(err['rms'], '.3f')}°"
    )


def channel_pair(text: str) -> tuple[str, str]:
    recorded, sep, bus = text.partition("=")
    if not sep or not recorded or not bus:
        raise argparse.ArgumentTypeError(f"expected REC=BUS (as canplayer's vcan0=can0), got {text!r}")
    return recorded, bus


def run(args: argparse.Namespace) -> int:
    from hil.app.replay import replay_capture  # in-function, for start-up time: the replay imports numba

    if (args.echo_estimates or args.map or args.to_profile) and not args.to_bus:
        raise HilError("--echo-estimates, --map and --to-profile go with --to-bus")
    if args.can_filter:
        raise HilError(
            "--can-filter chooses what a bus receives; replay only sends (filter the capture instead)"
        )
    from hil.app.bus_profile import profile_for

    cfg = flight_filter_from_args(args)
    say = lambda note: print(f"hil replay: {note}", file=sys.stderr)  # noqa: E731
    profile = profile_for(args.profile, cfg, say=say)
    first: list[tuple[float, int]] = []  # (wall time, frames) at the first report: the rate from there

    def progress(frames: int, t_s: float | None) -> None:
        first[:] = first or [(time.monotonic(), frames)]
        t0, n0 = first[0]
        dt = time.monotonic() - t0
        rate = (frames - n0) / dt if dt > 0 else 0.0
        status(f"{frames:,} frames, mission time {fmt(t_s, '.0f', 'not started')} s, {rate:,.0f} frames/s")

    clock: list[str] = []  # said once the replay is done: an error stays the only line
    with StatusLine("hil replay: ") as status:
        done = replay_capture(
            args.capture,
            cfg,
            truth_csv=args.truth,
            out=args.out,
            force=args.force,
            realtime=args.realtime,
            speed=args.speed,
            bus_config=bus_config_from_args(args) if args.to_bus else None,
            echo_estimates=args.echo_estimates,
            channel_map=dict(args.map) if args.map else None,
            rerun_target=args.rerun,
            warm_start=args.warm_start,
            on_clock=clock.append,
            on_progress=progress,
            stream=args.stream,
            profile=profile,
            to_profile=profile_for(args.to_profile, cfg, say=say) if args.to_profile else None,
        )
    for note in clock + done.notes:
        print(f"hil replay: {note}", file=sys.stderr)
    if args.json:
        print(jsonout.dumps(done.summary))
    else:
        faults = done.summary.get("bus", {}).get("estimator", {}).get("faults_published", 0)
        said = f" ({faults} of them FAULT: no valid state)" if faults else ""
        print(
            f"replayed {done.frames} frames of {args.capture}: {done.updates} filter updates, "
            f"{done.estimates_published} estimates{said} -> {done.folder / 'estimates.csv'}"
        )
        if done.accuracy:
            e = done.accuracy
            print(accuracy_line(e))
            for label, value in final_error_lines(e.get("final_errors", {})):
                print(f"{label}: {value}")
    return verdict_exit("hil replay", done.verdict, done.stopped_by, stdout=not args.json)
