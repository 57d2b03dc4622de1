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
import time
from pathlib import Path

from hil.config.filter import load_filter
from hil.config.schema import read_toml
from hil.errors import HilError
from hil.io import jsonout
from hil.io.bus import ensure_folder
from hil.io.truth_file import truth_paths
from hil.resources import DEFAULT_FILTER


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("tune", help="tune the process noise Q from captures", description=__doc__)
    p.add_argument("captures", type=Path, nargs="+", metavar="CAPTURE", help="python-can captures")
    p.add_argument("-t", "--truth", type=Path, nargs="+", metavar="FILE",
                   help="truth CSVs, one per capture (default: the one beside each capture, if there)")  # fmt: skip
    p.add_argument("--objective", choices=("armse", "nll"), default="armse")
    p.add_argument("--method", choices=("all", "nelder-mead", "grid", "manual"), default="all")
    p.add_argument("-f", "--filter", type=Path, default=DEFAULT_FILTER,
                   help="the filter to tune (default: filters/seed.toml); everything but Q is kept")  # fmt: skip
    p.add_argument("--grid-points", type=int, default=9, help="points per axis of the log grid (default 9)")
    p.add_argument("--max-evals", type=int, default=60, help="Nelder–Mead's evaluation budget (default 60)")
    p.add_argument("--burn-in", type=float, default=300.0, metavar="S",
                   help="nll: updates in the first S seconds are not scored (default 300)")  # fmt: skip
    p.add_argument("-o", "--out", type=Path, help="output folder (default: runs/tune-<date>-<time>)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _truths(args: argparse.Namespace) -> list[Path | None]:
    if args.truth is not None:
        if len(args.truth) != len(args.captures):
            raise HilError(f"--truth: {len(args.truth)} files for {len(args.captures)} captures")
        return list(args.truth)
    return [truth_paths(c)[0] if truth_paths(c)[0].exists() else None for c in args.captures]


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from estimator import tune

    if args.grid_points < 2 or args.max_evals < 3:
        raise HilError("--grid-points must be at least 2 and --max-evals at least 3")
    cfg = load_filter(args.filter)
    recordings = [tune.load_recording(c, t) for c, t in zip(args.captures, _truths(args), strict=True)]
    # The grid first, so that Nelder–Mead can start from its best point (the study's
    # "graphical" choice) and refine it: then Nelder–Mead ≤ grid ≤ manual, the manual point
    # being on the grid.
    methods = ("grid", "nelder-mead", "manual") if args.method == "all" else (args.method,)
    budget = sum(
        {"nelder-mead": args.max_evals, "grid": args.grid_points**2, "manual": 1}[m] for m in methods
    )
    bar = tqdm(total=budget, unit="eval", disable=args.no_progress, desc=f"hil tune ({args.objective})")
    best_so_far = [math.inf]

    def on_eval(ev: tune.Evaluation) -> None:
        best_so_far[0] = min(best_so_far[0], ev.objective(args.objective))
        bar.set_postfix_str(f"best {args.objective} {best_so_far[0]:.4g}")
        bar.update(1)

    objective = tune.Objective(recordings, cfg, args.objective, args.burn_in, on_eval)
    started = time.monotonic()
    results = []
    for m in methods:
        if m == "nelder-mead":
            grid = next((r for r in results if r.method == "grid"), None)
            if grid is not None:
                results.append(tune.refine_from_grid(objective, grid, args.max_evals))
            else:
                results.append(tune.nelder_mead(objective, args.max_evals))
        elif m == "grid":
            results.append(tune.grid(objective, args.grid_points))
        else:
            results.append(tune.manual(objective))
    bar.close()
    winner = min(results, key=lambda r: r.best.objective(args.objective))
    out = ensure_folder(args.out or Path("runs") / time.strftime("tune-%Y%m%d-%H%M%S"))
    comment = (f"Tuned by `hil tune --objective {args.objective}` ({winner.method}) over "
               + ", ".join(str(c) for c in args.captures) + f"\nfrom {cfg.source}")  # fmt: skip
    text = tune.filter_toml(read_toml(args.filter), args.filter.parent, winner.best.q_att_per_s,
                            winner.best.q_rate_per_s, comment)  # fmt: skip
    (out / "filter.toml").write_text(text, encoding="utf-8")
    summary = {
        "objective": args.objective,
        "captures": [str(c) for c in args.captures],
        "filter": cfg.source,
        "wall_time_s": round(time.monotonic() - started, 2),
        "evaluations": len(objective.evaluations),
        "winner": winner.method,
        "methods": [_method_row(r) for r in results],
    }
    (out / "tune.json").write_text(jsonout.dumps(summary) + "\n", encoding="utf-8")
    from estimator.tune_report import write_report

    write_report(out, objective, results, summary)
    print(format_table(summary))
    print(f"filter file: {out / 'filter.toml'}   report: {out / 'report.md'}")
    return 0


def _method_row(r) -> dict[str, object]:
    b = r.best
    return {"method": r.method, "q_att_per_s": b.q_att_per_s, "q_rate_per_s": b.q_rate_per_s, "armse": b.armse,
            "nll": b.nll, "convergence_time_s": b.convergence_time_s, "evaluations": len(r.path)}  # fmt: skip


def format_table(summary: dict) -> str:
    lines = [f"hil tune: {summary['objective']} over {len(summary['captures'])} capture(s), "
             f"{summary['evaluations']} evaluations in {summary['wall_time_s']:.1f} s",
             f"{'method':<12} {'Qq':>10} {'Qω':>10} {'conv., s':>9} {'ARMSE':>10} {'NLL':>10}"]  # fmt: skip
    for m in summary["methods"]:
        lines.append(f"{m['method']:<12} {m['q_att_per_s']:>10.3e} {m['q_rate_per_s']:>10.3e} "
                     f"{m['convergence_time_s']:>9.1f} {m['armse']:>10.4g} {m['nll']:>10.4g}")  # fmt: skip
    lines.append(f"written: the {summary['winner']} result")
    return "\n".join(lines)
