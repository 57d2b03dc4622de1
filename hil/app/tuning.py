"""Tuning the filter's process noise Q from captures (``hil tune``): the recordings loaded,
:func:`estimator.tune.tune_sequence` run over them, and its outcome written: the winner's
filter file (filter.toml), the figures of every method (tune.json) and the report."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from estimator import tune
from estimator.tune_report import method_flags, nis_consistency, write_report
from hil.config.filter import load_filter
from hil.config.schema import read_toml
from hil.errors import HilError
from hil.io import jsonout
from hil.io.folders import output_folder, write_output
from hil.io.truth_file import truth_beside

# What hil tune writes (its report's figures among them): replaced with --force (hil.io.folders).
TUNE_WRITES = ("filter.toml", "tune.json", "report.md", "heatmap.png", "errors.png", "autocorrelation.png")


@dataclass(frozen=True)
class Tuning:
    summary: dict[str, Any]  # as in tune.json
    folder: Path  # filter.toml, tune.json, report.md and its figures


def truths_for(captures: list[Path], truths: list[Path] | None) -> tuple[list[Path | None], list[str]]:
    """One truth file per capture: those given, or the one beside each capture if there
    (:func:`hil.io.truth_file.truth_beside`); and a note for each found by its old name."""
    if truths is not None:
        if len(truths) != len(captures):
            raise HilError(f"--truth: {len(truths)} files for {len(captures)} captures")
        return list(truths), []
    found = [truth_beside(c) for c in captures]
    return [path for path, _ in found], [note for _, note in found if note]


def tune_captures(
    captures: list[Path],
    filter_path: Path,
    *,
    truths: list[Path] | None = None,
    objective: str = "armse",
    method: str = "all",
    grid_points: int = 9,
    max_evals: int = 60,
    burn_in_s: float = 300.0,
    out: Path | None = None,
    force: bool = False,
    on_eval: Callable[[int, int, float], None] | None = None,
) -> Tuning:
    """Tune the Q of the filter file ``filter_path`` over ``captures`` (everything else in it
    is kept), by ``method`` (one of :data:`estimator.tune.METHODS`, or ``all``: the three in
    :data:`estimator.tune.SEQUENCE`), and write the outcome into ``out`` (default a fresh
    ``runs/tune-<date>-<time>``; one not empty only with ``force``, hil.io.folders), chosen
    before the tuning starts.

    ``on_eval(done, budget, best)`` is called before the first evaluation (``done`` 0) and
    after each one, with the most evaluations the methods may make and the best objective
    value so far.
    """
    cfg = load_filter(filter_path)
    filter_data = read_toml(filter_path)
    truth_files, notes = truths_for(captures, truths)
    default = Path("runs") / time.strftime("tune-%Y%m%d-%H%M%S")
    inputs = (*captures, *truth_files, filter_path)
    out = output_folder(out, default, TUNE_WRITES, force=force, inputs=inputs)
    pairs = zip(captures, truth_files, strict=True)
    recordings = [tune.load_recording(c, t) for c, t in pairs]
    methods = tune.SEQUENCE if method == "all" else (method,)
    budget = tune.evaluation_budget(methods, grid_points, max_evals)
    done, best = 0, math.inf

    def evaluated(ev: tune.Evaluation) -> None:
        nonlocal done, best
        done += 1
        best = min(best, ev.objective(objective))
        if on_eval is not None:
            on_eval(done, budget, best)

    if on_eval is not None:
        on_eval(0, budget, math.inf)
    scored = tune.Objective(recordings, cfg, objective, burn_in_s, evaluated)
    started = time.monotonic()
    results = tune.tune_sequence(scored, methods, grid_points, max_evals)
    winner = min(results, key=lambda r: r.best.objective(objective))
    comment = (
        f"Tuned by `hil tune --objective {objective}` ({winner.method}) over "
        + ", ".join(str(c) for c in captures)
        + f"\nfrom {cfg.source}"
    )
    text = tune.filter_toml(
        filter_data, filter_path.parent, winner.best.q_att_per_s, winner.best.q_rate_per_s, comment
    )
    write_output(out / "filter.toml", text)
    summary = {
        "objective": objective,
        "captures": [str(c) for c in captures],
        "filter": cfg.source,
        "wall_time_s": round(time.monotonic() - started, 2),
        "evaluations": len(scored.evaluations),
        "winner": winner.method,
        "notes": notes,
        "methods": [_method_row(r, burn_in_s) for r in results],
    }
    write_output(out / "tune.json", jsonout.dumps(summary) + "\n")
    write_report(out, scored, results, summary)
    return Tuning(summary, out)


def _method_row(r: tune.MethodResult, burn_in_s: float) -> dict[str, object]:
    b = r.best
    return {
        "method": r.method,
        "q_att_per_s": b.q_att_per_s,
        "q_rate_per_s": b.q_rate_per_s,
        "armse": b.armse,
        "nll": b.nll,
        "convergence_time_s": b.convergence_time_s,
        "evaluations": len(r.path),
        "nis": nis_consistency(b.rows, burn_in_s),
        # On a search bound, a mean NIS outside its band: sentences (estimator.tune_report).
        "flags": method_flags(r, burn_in_s),
    }
