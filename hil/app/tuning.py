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
from hil.io.folders import ensure_folder
from hil.io.truth_file import truth_paths


@dataclass(frozen=True)
class Tuning:
    summary: dict[str, Any]  # as in tune.json
    folder: Path  # filter.toml, tune.json, report.md and its figures


def truths_for(captures: list[Path], truths: list[Path] | None) -> list[Path | None]:
    """One truth file per capture: those given, or the one beside each capture if there."""
    if truths is not None:
        if len(truths) != len(captures):
            raise HilError(f"--truth: {len(truths)} files for {len(captures)} captures")
        return list(truths)
    return [truth_paths(c)[0] if truth_paths(c)[0].exists() else None for c in captures]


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
    on_eval: Callable[[int, int, float], None] | None = None,
) -> Tuning:
    """Tune the Q of the filter file ``filter_path`` over ``captures`` (everything else in it
    is kept), by ``method`` (one of :data:`estimator.tune.METHODS`, or ``all``: the three in
    :data:`estimator.tune.SEQUENCE`), and write the outcome into ``out`` (default
    ``runs/tune-<date>-<time>``).

    ``on_eval(done, budget, best)`` is called before the first evaluation (``done`` 0) and
    after each one, with the most evaluations the methods may make and the best objective
    value so far.
    """
    cfg = load_filter(filter_path)
    pairs = zip(captures, truths_for(captures, truths), strict=True)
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
    out = ensure_folder(out or Path("runs") / time.strftime("tune-%Y%m%d-%H%M%S"))
    comment = (
        f"Tuned by `hil tune --objective {objective}` ({winner.method}) over "
        + ", ".join(str(c) for c in captures)
        + f"\nfrom {cfg.source}"
    )
    text = tune.filter_toml(
        read_toml(filter_path), filter_path.parent, winner.best.q_att_per_s, winner.best.q_rate_per_s, comment
    )
    (out / "filter.toml").write_text(text, encoding="utf-8")
    summary = {
        "objective": objective,
        "captures": [str(c) for c in captures],
        "filter": cfg.source,
        "wall_time_s": round(time.monotonic() - started, 2),
        "evaluations": len(scored.evaluations),
        "winner": winner.method,
        "methods": [_method_row(r, burn_in_s) for r in results],
    }
    (out / "tune.json").write_text(jsonout.dumps(summary) + "\n", encoding="utf-8")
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
