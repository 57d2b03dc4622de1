"""``hil tune CAPTURE...``: the filter's noise (Q's densities, the boards' σ) from recorded frames.

``--objective armse`` minimises MODEL.md's ARMSE against the truth (beside each capture,
or ``--truth``), as the study did; ``nll`` the innovations' negative log-likelihood and
``nis`` their consistency with S, both from the frames alone. ``--method`` picks the log
grid (up to two parameters), a quasi-random design (more), Nelder–Mead or the manual
choice; ``all`` (the default) runs the grid or design, Nelder–Mead from its best, and the
manual choice, and compares them. Candidates run on this machine's cores, or on a Dask
cluster's workers with ``--scheduler``. Writes a filter file that ``hil estimate --filter``
and ``hil replay --filter`` take, and a report. Every evaluation is logged as it finishes
(evaluations.jsonl): an interrupted run is continued by the same command with ``--resume``.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
from pathlib import Path
from types import TracebackType
from typing import Any

from estimator.tune_params import DESIGNS, METHODS, OBJECTIVES, help_text
from hil.cli.common import add_out_arguments, add_profile_argument, fmt, integer_in, number_in
from hil.icd.records import MAX_MISSION_S
from hil.resources import DEFAULT_FILTER


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "tune",
        help="tune the filter's noise (Q, R) from captures",
        description=__doc__,
    )
    p.add_argument("captures", type=Path, nargs="+", metavar="CAPTURE", help="python-can captures")
    p.add_argument(
        "-t",
        "--truth",
        type=Path,
        action="append",
        metavar="FILE",
        help="a capture's truth (CSV, or numpy .npz); repeat it, once per capture, in the "
        "captures' order (default: the truth beside each capture, if there)",
    )
    p.add_argument(
        "--objective",
        choices=OBJECTIVES,
        default="armse",
        help="armse: MODEL.md's ARMSE against the truth (after --burn-in; 0 for the study's "
        "whole-run definition); nll: the innovations' negative log-likelihood; nis: "
        "|log(mean NIS / 3)|, the innovations' consistency (Chen et al. 2018); nll and nis "
        "from the frames alone (default: armse)",
    )
    p.add_argument(
        "--params",
        metavar="P,P,...",
        help="what to tune, searched in log10 within these bounds: "
        + help_text()
        + " (default: qq,qw, qb and qm where the filter has those states, r_gyro,r_mag)",
    )
    p.add_argument(
        "--method",
        choices=("all", *METHODS),
        default="all",
        help="grid: a log grid (one or two parameters); design: a quasi-random design over the "
        "bounds; nelder-mead; manual: the study's Qq = Qω = 1e-10 and the filter's own values; "
        "all (the default): the grid (two parameters) or the design (more), Nelder–Mead from its "
        "best, and manual",
    )
    p.add_argument(
        "--design",
        choices=DESIGNS,
        default="sobol",
        help="the quasi-random design: scrambled Sobol (default) or Latin hypercube (scipy.stats.qmc)",
    )
    p.add_argument(
        "--design-points",
        type=integer_in(4, 4096),
        default=32,
        metavar="N",
        help="the design's points, 4 to 4,096 (default 32; Sobol rounds up to a power of two)",
    )
    p.add_argument(
        "-f",
        "--filter",
        type=Path,
        default=DEFAULT_FILTER,
        help="the filter to tune (default: filters/seed.toml); everything not tuned is kept",
    )
    p.add_argument(
        "--grid-points",
        type=integer_in(2, 64, why=" (64² replays of each capture)"),
        default=9,
        help="points per axis of the log grid, 2 to 64 (default 9)",
    )
    p.add_argument(
        "--max-evals",
        type=integer_in(3, 10_000),
        default=None,
        help="Nelder–Mead's evaluation budget, 3 to 10,000 (default 60 for up to two "
        "parameters, 30 a parameter for more)",
    )
    p.add_argument(
        "--burn-in",
        type=number_in(0.0, MAX_MISSION_S, why=" (OBC_TIME's range)"),
        default=300.0,
        metavar="S",
        help="the first S seconds of each capture are not scored, by any objective (default 300)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a Dask scheduler, e.g. tcp://10.0.0.5:8786: candidates go to its workers "
        "(default: this machine's cores)",
    )
    p.add_argument(
        "--workers",
        type=integer_in(1, 256),
        default=None,
        metavar="N",
        help="without --scheduler, processes on this machine (default: one per core)",
    )
    add_out_arguments(p, "runs/tune-<date>-<time>")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the interrupted tuning in the -o folder: the same command, whose "
        "evaluations are taken from its evaluations.jsonl instead of made again",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_profile_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.app.tuning import TuningInterrupted  # in-function, for start-up time: the tuner imports numba

    try:
        done = _tune(args)
    except TuningInterrupted as stop:
        print(interrupted_line(stop.signal_name, stop.saved, stop.log, stop.folder), file=sys.stderr)
        return 128 + signal.Signals[stop.signal_name].value  # as a shell says it: 130, 143
    for note in done.summary["notes"]:
        print(f"hil tune: {note}", file=sys.stderr)
    print(format_table(done.summary))
    print(f"filter file: {done.folder / 'filter.toml'}   report: {done.folder / 'report.md'}")
    return 0


def interrupted_line(signal_name: str, saved: int, log: Path, folder: Path) -> str:
    """What an interrupted tuning says: what it kept, and how to go on from it."""
    if not saved:
        return f"hil tune: interrupted by {signal_name} before any evaluation finished: nothing to resume"
    return (
        f"hil tune: interrupted by {signal_name}; {saved} evaluation{'s' if saved != 1 else ''} saved "
        f"in {log}: run the same command with --resume -o {folder} to go on from them"
    )


def _tune(args: argparse.Namespace) -> Any:
    from hil.app.tuning import tune_captures

    with EvaluationBar(args.objective, shown=not args.no_progress) as bar:
        return tune_captures(
            args.captures,
            args.filter,
            truths=args.truth,
            objective=args.objective,
            params=args.params,
            method=args.method,
            design_size=args.design_points,
            design_kind=args.design,
            grid_points=args.grid_points,
            max_evals=args.max_evals,
            burn_in_s=args.burn_in,
            out=args.out,
            force=args.force,
            scheduler=args.scheduler,
            local_workers=args.workers,
            on_eval=bar.update,
            profile=args.profile,
            resume=args.resume,
        )


class EvaluationBar:
    """tqdm's bar over the tuner's evaluations, with the best objective value so far; made
    when the tuner gives its budget, closed on exit."""

    def __init__(self, objective: str, *, shown: bool) -> None:
        self.objective, self.shown = objective, shown
        self.bar: Any = None
        self.done = 0

    def update(self, done: int, budget: int, best: float) -> None:
        if self.bar is None:
            from tqdm import tqdm  # in-function, for start-up time

            self.bar = tqdm(
                total=budget,
                unit="eval",
                disable=not self.shown or not sys.stderr.isatty(),  # no \r in a log
                desc=f"hil tune ({self.objective})",
            )
        if done > self.done:
            self.bar.set_postfix_str(f"best {self.objective} {best:.4g}")
            self.bar.update(done - self.done)
            self.done = done

    def __enter__(self) -> EvaluationBar:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self.bar is not None:
            self.bar.close()


def format_table(summary: dict) -> str:
    """The methods' results, words where a figure is not known, then what the report flags."""
    keys = list(summary["methods"][0]["values"]) if summary["methods"] else []
    names = summary.get("params", keys)
    # ARMSE is the study's (six states, whole run); the score after the burn-in has its own name.
    after = f"after {summary.get('burn_in_s', 0):g} s"
    lines = [
        f"hil tune: {summary['objective']} over {len(summary['captures'])} capture(s), "
        f"{summary['evaluations']} evaluations in {summary['rounds']} rounds, "
        f"{summary['wall_time_s']:.1f} s ({summary['workers']})",
        f"{'method':<12} "
        + " ".join(f"{n:>10}" for n in names)
        + f" {'conv., s':>9} {'ARMSE':>10} {after:>12} {'NLL':>11} {'J_NIS':>8} {'mean NIS':>9}",
    ]
    flags = []
    for m in summary["methods"]:
        no_truth = not _known(m["armse_whole_run"])
        nis = m.get("nis", {})
        lines.append(
            f"{m['method']:<12} " + " ".join(f"{m['values'][k]:>10.3e}" for k in keys) + " "
            f"{fmt(m['convergence_time_s'], '9.1f', 'no truth' if no_truth else 'never'):>9} "
            f"{fmt(m['armse_whole_run'], '10.4g', 'no truth'):>10} {fmt(m['armse'], '12.4g', 'no truth'):>12} "
            f"{fmt(m['nll'], '11.4g', 'none scored'):>11} "
            f"{fmt(m['nis_cost'], '8.4f', 'none'):>8} {fmt(nis.get('nis_mean'), '9.3f', 'none'):>9}"
        )
        flags += m.get("flags", [])
    lines += [f"flag: {f}" for f in flags]
    lines.append(f"written: the {summary['winner']} result")
    return "\n".join(lines)


def _known(value: float | None) -> bool:
    return value is not None and math.isfinite(value)
