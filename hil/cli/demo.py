"""``hil demo``: the study's scenario for one orbit, emulator and estimator together on
python-can's in-process virtual bus, faster than real time.

Writes a run folder (capture, truth, estimates, run.rrd, summary.json) and prints the
accuracy beside the study's figures.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.cli.common import (
    NEVER,
    NOT_CONVERGED,
    add_out_arguments,
    add_scenario_arguments,
    filter_from_args,
    final_error_lines,
    fmt,
    progress_bar,
    scenario_from_args,
)
from hil.io import jsonout


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "demo",
        help="emulator and estimator together on the in-process virtual bus",
        description=__doc__,
    )
    add_scenario_arguments(p)
    p.add_argument(
        "-f",
        "--filter",
        type=Path,
        help="filter file (default: filters/seed.toml, or for another scenario its own model with that tuning)",
    )
    add_out_arguments(p, "runs/demo-<date>-<time>")
    p.add_argument(
        "--warm-start",
        action="store_true",
        help="start the filter 10° and 0.05 deg/s from the truth instead of from the measurements",
    )
    p.add_argument("--no-rerun", action="store_true", help="do not write run.rrd")
    p.add_argument("--json", action="store_true", help="print the summary as JSON instead of a table")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.app.demo import demo  # in-function, for start-up time: the run imports numba

    sc = scenario_from_args(args)
    cfg = filter_from_args(args)
    with progress_bar(sc.simulation.duration_s, "demo", shown=not args.json) as update:
        result = demo(
            sc,
            cfg,
            out=args.out,
            force=args.force,
            warm_start=args.warm_start,
            rerun=not args.no_rerun,
            on_progress=update,
        )
    summary = result.summary
    print(jsonout.dumps(summary) if args.json else format_table(summary, result.folder))
    if result.stopped_by:
        print(
            f"hil demo: stopped by {result.stopped_by} at {result.mission_time_s:.0f} s; files closed",
            file=sys.stderr,
        )
    word = result.verdict.word
    print(
        f"verdict: {result.verdict.line()}", file=sys.stderr if args.json or word != "HEALTHY" else sys.stdout
    )
    # Frames lost or refused are a failure of the run, unless a fault asked for them.
    lst = summary["bus"]["listener"]
    lost = not sc.faults and (lst["rejected"] or lst["lost"])
    return 1 if lost or (word == "FAILED" and not result.stopped_by) else 0


def format_table(s: dict, out: Path) -> str:
    from estimator.evaluate import STUDY  # in-function, for start-up time: it imports numba

    err = s.get("attitude_error_deg", {})
    est = s["bus"]["estimator"]
    rows = [
        (
            "convergence time (θ < 2° to the end), s",
            fmt(s.get("convergence_time_s"), ".1f", NEVER),
            f"{STUDY['convergence_time_s']:g}",
        ),
        ("⟨σ_q⟩ after convergence", fmt(s.get("sigma_q"), ".5f", NOT_CONVERGED), f"{STUDY['sigma_q']:g}"),
        (
            "⟨σ_ω⟩ after convergence, deg/s",
            fmt(s.get("sigma_w_deg_s"), ".5f", NOT_CONVERGED),
            f"{STUDY['sigma_w_deg_s']:g}",
        ),
        ("attitude error after convergence, mean, deg", fmt(err.get("mean"), ".3f", NOT_CONVERGED), "—"),
        ("attitude error after convergence, RMS, deg", fmt(err.get("rms"), ".3f", NOT_CONVERGED), "—"),
        ("ARMSE (6 states, whole run)", fmt(s.get("armse"), ".5f"), "—"),
        *((label, value, "—") for label, value in final_error_lines(s.get("final_errors", {}))),
    ]
    width = max(len(r[0]) for r in rows)
    lines = [
        f"hil demo: {s['mission_time_s']:.0f} s of mission time in {s['wall_time_s']:.1f} s on the in-process "
        f"virtual bus ({s['start']} start; filter {Path(s['filter']).name})",
        f"{'':<{width}}  {'this run':>10}  {'study':>6}",
        *(f"{name:<{width}}  {ours:>10}  {study:>6}" for name, ours, study in rows),
        f"frames: boards sent {s['bus']['frames_sent_by_boards']}, estimator accepted {est['accepted']}, "
        f"published {est['estimates_published']} estimates; rejected {sum(est['rejected'].values())}, "
        f"lost {sum(est['lost'].values())}",
        f"run folder: {out}   (rerun: `rerun {out}/run.rrd`)",
    ]
    return "\n".join(lines)
