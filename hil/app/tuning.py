"""Tuning the filter's noise from captures (``hil tune``): the recordings loaded,
:func:`estimator.tune.tune_sequence` run over them on this machine's cores or a Dask
cluster (hil.app.workers), and its outcome written: the winner's filter file
(filter.toml), the figures of every method (tune.json) and the report."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from estimator import tune, tune_eval
from estimator.tune_output import filter_toml
from estimator.tune_params import parse_params
from estimator.tune_report import method_flags, nis_consistency, write_report
from hil.app.bus_profile import profile_for
from hil.app.workers import Workers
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
    params: str | None = None,
    method: str = "all",
    grid_points: int = 9,
    max_evals: int | None = None,
    design_size: int = 32,
    design_kind: str = "sobol",
    burn_in_s: float = 300.0,
    out: Path | None = None,
    force: bool = False,
    scheduler: str | None = None,
    local_workers: int | None = None,
    on_eval: Callable[[int, int, float], None] | None = None,
    profile: Path | None = None,
) -> Tuning:
    """Tune ``params`` (``--params``' text; None: estimator.tune_params.default_params) of the
    filter file ``filter_path`` over ``captures`` (everything else in it is kept), by
    ``method`` (one of :data:`estimator.tune.METHODS`, or ``all``:
    :func:`estimator.tune.sequence_for`), and write the outcome into ``out`` (default a fresh
    ``runs/tune-<date>-<time>``; one not empty only with ``force``, hil.io.folders), chosen
    before the tuning starts. Candidates are evaluated on ``scheduler``'s Dask workers, or on
    ``local_workers`` processes here (default one per core).

    ``on_eval(done, budget, best)`` is called before the first evaluation (``done`` 0) and
    after each one, with the most evaluations the methods may make and the best objective
    value so far. ``profile``: the bus profile file the captures speak (default the filter's
    ``[service] profile``, else the ICD's).
    """
    cfg = load_filter(filter_path)
    chosen = parse_params(params, cfg)
    filter_data = read_toml(filter_path)
    truth_files, notes = truths_for(captures, truths)
    codec = profile_for(profile, cfg, say=notes.append).codec
    default = Path("runs") / time.strftime("tune-%Y%m%d-%H%M%S")
    inputs = (*captures, *truth_files, filter_path)
    out = output_folder(out, default, TUNE_WRITES, force=force, inputs=inputs)
    pairs = zip(captures, truth_files, strict=True)
    setup = tune_eval.make_setup(
        [tune_eval.load_recording(c, t, codec) for c, t in pairs], cfg, chosen, burn_in_s
    )
    methods = tune.sequence_for(chosen) if method == "all" else (method,)
    max_evals = max_evals or tune.default_max_evals(chosen)
    budget = tune.evaluation_budget(methods, len(chosen), grid_points, max_evals, design_size)
    done, best = 0, math.inf

    def evaluated(ev: tune_eval.Evaluation) -> None:
        nonlocal done, best
        done += 1
        best = min(best, ev.objective(objective))
        if on_eval is not None:
            on_eval(done, budget, best)

    if on_eval is not None:
        on_eval(0, budget, math.inf)
    started = time.monotonic()
    if scheduler is None:
        tune_eval.warm_up(setup)
    with Workers(scheduler, shared=setup, local_workers=local_workers) as workers:
        scored = tune.Objective(
            setup,
            objective,
            batch_map=lambda points: workers.map(tune_eval.evaluate_point, points),
            on_eval=evaluated,
        )
        results = tune.tune_sequence(
            scored,
            methods,
            grid_points=grid_points,
            max_evals=max_evals,
            design_size=design_size,
            design_kind=design_kind,
        )
        where = workers.where
    wall_s = time.monotonic() - started
    winner = min(results, key=lambda r: scored.value(r.best))
    comment = (
        f"Tuned by `hil tune --objective {objective}` ({winner.method}) over "
        + ", ".join(str(c) for c in captures)
        + f"\nfrom {cfg.source}"
    )
    write_output(
        out / "filter.toml",
        filter_toml(filter_data, filter_path.parent, winner.best.values, comment, profile),
    )
    # Each best point's rows once: Nelder–Mead often ends where the grid or the design did.
    rows_at_point: dict[tuple[float, ...], list] = {}
    for r in results:
        if r.best.point not in rows_at_point:
            rows_at_point[r.best.point] = scored.rows(r.best)
    rows_of = {r.method: rows_at_point[r.best.point] for r in results}
    summary = {
        "objective": objective,
        "params": [p.name for p in chosen],
        "burn_in_s": burn_in_s,
        "captures": [str(c) for c in captures],
        "filter": cfg.source,
        "wall_time_s": round(wall_s, 2),
        "workers": where,
        "evaluations": len(scored.evaluations),
        "rounds": scored.rounds,
        "winner": winner.method,
        "best": winner.best.values,
        "notes": notes,
        "methods": [_method_row(r, chosen, rows_of[r.method], burn_in_s) for r in results],
    }
    write_output(out / "tune.json", jsonout.dumps(summary) + "\n")
    write_report(out, scored, results, summary, rows_of)
    return Tuning(summary, out)


def _method_row(r: tune.MethodResult, params, rows, burn_in_s: float) -> dict[str, object]:
    b = r.best
    return {
        "method": r.method,
        "values": b.values,
        "armse": b.armse,
        "armse_whole_run": b.armse_whole_run,
        "nll": b.nll,
        "nis_cost": b.nis_cost,
        "convergence_time_s": b.convergence_time_s,
        "evaluations": len(r.path),
        "rounds": r.rounds,
        "nis": nis_consistency(rows, burn_in_s),
        # On a search bound, a mean NIS outside its band: sentences (estimator.tune_report).
        "flags": method_flags(r, params, rows, burn_in_s),
    }
