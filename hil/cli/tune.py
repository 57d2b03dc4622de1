"""``hil tune CAPTURE...``: the filter's process noise Q from recorded frames.

``--objective armse`` minimises MODEL.md's ARMSE against the truth (beside each capture,
or ``--truth``), as the study did; ``--objective nll`` minimises the innovations' negative
log-likelihood and needs no truth. ``--method`` picks Nelder–Mead, the log grid or the
manual choice; ``all`` (the default) runs the three and compares them. Writes a filter
file that ``hil estimate --filter`` and ``hil replay --filter`` take, and a report.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from types import TracebackType
from typing import Any

from hil.cli.common import MAX_MISSION_S, add_out_arguments, fmt, integer_in, number_in
from hil.resources import DEFAULT_FILTER


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("tune", help="tune the process noise Q from captures", description=__doc__)
    p.add_argument("captures", type=Path, nargs="+", metavar="CAPTURE", help="python-can captures")
    p.add_argument(
        "-t",
        "--truth",
        type=Path,
        action="append",
        metavar="FILE",
        help="a capture's truth CSV; repeat it, once per capture, in the captures' order "
        "(default: the truth beside each capture, if there)",
    )
    p.add_argument(
        "--objective",
        choices=("armse", "nll"),
        default="armse",
        help="armse: MODEL.md's ARMSE against the truth, as the study; nll: the innovations' "
        "negative log-likelihood, from the frames alone",
    )
    p.add_argument(
        "--method",
        choices=("all", "nelder-mead", "grid", "manual"),
        default="all",
        help="Nelder–Mead from the grid's best, the log grid, the manual choice, or all three compared",
    )
    p.add_argument(
        "-f",
        "--filter",
        type=Path,
        default=DEFAULT_FILTER,
        help="the filter to tune (default: filters/seed.toml); everything but Q is kept",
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
        default=60,
        help="Nelder–Mead's evaluation budget, 3 to 10,000 (default 60)",
    )
    p.add_argument(
        "--burn-in",
        type=number_in(0.0, MAX_MISSION_S, why=" (OBC_TIME's range)"),
        default=300.0,
        metavar="S",
        help="nll: updates in the first S seconds are not scored (default 300)",
    )
    add_out_arguments(p, "runs/tune-<date>-<time>")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.app.tuning import tune_captures  # in-function, for start-up time: the tuner imports numba

    with EvaluationBar(args.objective, shown=not args.no_progress) as bar:
        done = tune_captures(
            args.captures,
            args.filter,
            truths=args.truth,
            objective=args.objective,
            method=args.method,
            grid_points=args.grid_points,
            max_evals=args.max_evals,
            burn_in_s=args.burn_in,
            out=args.out,
            force=args.force,
            on_eval=bar.update,
        )
    for note in done.summary["notes"]:
        print(f"hil tune: {note}", file=sys.stderr)
    print(format_table(done.summary))
    print(f"filter file: {done.folder / 'filter.toml'}   report: {done.folder / 'report.md'}")
    return 0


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
    lines = [
        f"hil tune: {summary['objective']} over {len(summary['captures'])} capture(s), "
        f"{summary['evaluations']} evaluations in {summary['wall_time_s']:.1f} s",
        f"{'method':<12} {'Qq':>10} {'Qω':>10} {'conv., s':>9} {'ARMSE':>10} {'NLL':>11} {'mean NIS':>9}",
    ]
    flags = []
    for m in summary["methods"]:
        no_truth = not _known(m["armse"])
        nis = m.get("nis", {})
        lines.append(
            f"{m['method']:<12} {m['q_att_per_s']:>10.3e} {m['q_rate_per_s']:>10.3e} "
            f"{fmt(m['convergence_time_s'], '9.1f', 'no truth' if no_truth else 'never'):>9} "
            f"{fmt(m['armse'], '10.4g', 'no truth'):>10} {fmt(m['nll'], '11.4g', 'none scored'):>11} "
            f"{fmt(nis.get('nis_mean'), '9.3f', 'none'):>9}"
        )
        flags += m.get("flags", [])
    lines += [f"flag: {f}" for f in flags]
    lines.append(f"written: the {summary['winner']} result")
    return "\n".join(lines)


def _known(value: float | None) -> bool:
    return value is not None and math.isfinite(value)
