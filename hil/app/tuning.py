"""Tuning the filter's noise from captures (``hil tune``): the recordings loaded,
:func:`estimator.tune.tune_sequence` run over them on this machine's cores or a Dask
cluster (hil.app.workers), each evaluation logged as it comes back (estimator.tune_log,
so that an interrupted run is resumed), and its outcome written: the winner's filter file
(filter.toml), the figures of every method (tune.json) and the report."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from estimator import tune, tune_eval, tune_log
from estimator.rows import ROW
from estimator.tune_output import filter_toml
from estimator.tune_params import parse_params
from estimator.tune_report import method_flags, nis_consistency, write_report
from hil.app.bus_profile import profile_for
from hil.app.shutdown import Interrupted, SignalsRaise
from hil.app.workers import Workers
from hil.config.filter import load_filter
from hil.config.schema import read_toml
from hil.errors import HilError
from hil.icd.records import Kind
from hil.io import jsonout
from hil.io.folders import chosen_folder, output_folder, write_output
from hil.io.truth_file import truth_beside

# What hil tune writes (its report's figures among them): replaced with --force (hil.io.folders);
# with --resume all but the log, which is read and appended to.
TUNE_WRITES = (
    tune_log.LOG_NAME,
    "filter.toml",
    "tune.json",
    "report.md",
    "heatmap.png",
    "errors.png",
    "autocorrelation.png",
)
RESUME_REPLACES = tuple(name for name in TUNE_WRITES if name != tune_log.LOG_NAME)


@dataclass(frozen=True)
class Tuning:
    summary: dict[str, Any]  # as in tune.json
    folder: Path  # filter.toml, tune.json, report.md and its figures, evaluations.jsonl


class TuningInterrupted(Exception):
    """A tuning stopped by SIGINT or SIGTERM (``signal_name``): ``saved`` evaluations are in
    its log ``log``, which ``--resume -o folder`` continues from."""

    def __init__(self, signal_name: str, saved: int, log: Path, folder: Path) -> None:
        super().__init__(f"interrupted by {signal_name}")
        self.signal_name, self.saved, self.log, self.folder = signal_name, saved, log, folder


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
    resume: bool = False,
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

    Each evaluation is written to ``out``/evaluations.jsonl as it comes back. ``resume``:
    ``out`` holds such a log of this very run (else one line saying how it differs), whose
    evaluations are taken instead of made again; the result is the uninterrupted run's. On
    SIGINT or SIGTERM the log is kept and :class:`TuningInterrupted` raised.
    """
    cfg = load_filter(filter_path)
    chosen = parse_params(params, cfg)
    filter_data = read_toml(filter_path)
    truth_files, notes = truths_for(captures, truths)
    codec = profile_for(profile, cfg, say=notes.append).codec
    default = Path("runs") / time.strftime("tune-%Y%m%d-%H%M%S")
    inputs = (*captures, *truth_files, filter_path)
    if resume:
        out = _folder_to_resume(out)
    else:
        _refuse_an_earlier_log(out, force)
    # The captures read before the folder is made: a refused one leaves nothing behind.
    pairs = zip(captures, truth_files, strict=True)
    setup = tune_eval.make_setup(
        [tune_eval.load_recording(c, t, codec) for c, t in pairs], cfg, chosen, burn_in_s
    )
    check_scorable(setup, objective)
    if not resume:  # made once the captures can be tuned over
        out = output_folder(out, default, TUNE_WRITES, force=force, inputs=inputs)
    methods = tune.sequence_for(chosen) if method == "all" else (method,)
    search: dict[str, Any] = {
        "methods": list(methods),
        "grid_points": grid_points,
        "max_evals": max_evals or tune.default_max_evals(chosen),
        "design_points": design_size,
        "design": design_kind,
    }
    identity = tune_log.run_identity(setup, objective, search, filter_path)
    log_path = out / tune_log.LOG_NAME
    logged = tune_log.read_log(log_path, identity, chosen) if resume else None
    if resume:  # the log is this run's: the rest of the earlier outputs go
        chosen_folder(out, RESUME_REPLACES, force=True, inputs=inputs)
    started = time.monotonic()
    with tune_log.EvaluationLog(log_path, identity, resume_at=logged) as log, SignalsRaise() as signals:

        def write(ev: tune_eval.Evaluation) -> None:
            with signals.deferred():  # a line and its count whole: a signal waits for both
                log.write(ev)

        try:
            scored, results, where = _search(
                setup,
                objective,
                search,
                write=write,
                known=logged.evaluations if logged else None,
                scheduler=scheduler,
                local_workers=local_workers,
                on_eval=on_eval,
            )
            wall_s = time.monotonic() - started
            if logged is not None:
                notes.append(
                    f"resumed from {log_path}: {scored.reused} evaluations taken from it, "
                    f"{len(scored.evaluations) - scored.reused} made"
                )
            winner = min(results, key=lambda r: scored.value(r.best))
            # Each best point's rows once: Nelder–Mead often ends where the grid or the design did.
            rows_at_point: dict[tuple[float, ...], list] = {}
            for r in results:
                if r.best.point not in rows_at_point:
                    rows_at_point[r.best.point] = scored.rows(r.best)
            rows_of = {r.method: rows_at_point[r.best.point] for r in results}
            if not math.isfinite(winner.best.objective(objective)):  # no filter file from nothing
                raise HilError(
                    nothing_scored(objective, len(scored.evaluations), rows_of[winner.method], burn_in_s)
                )
            comment = (
                f"Tuned by `hil tune --objective {objective}` ({winner.method}) over "
                + ", ".join(str(c) for c in captures)
                + f"\nfrom {cfg.source}"
            )
            write_output(
                out / "filter.toml",
                filter_toml(filter_data, filter_path.parent, winner.best.values, comment, profile),
            )
            summary = {
                "objective": objective,
                "params": [p.name for p in chosen],
                "burn_in_s": burn_in_s,
                "captures": [str(c) for c in captures],
                "filter": cfg.source,
                "wall_time_s": round(wall_s, 2),
                "workers": where,
                "evaluations": len(scored.evaluations),
                "evaluations_reused": scored.reused,  # taken from the log by --resume
                "rounds": scored.rounds,
                "winner": winner.method,
                "best": winner.best.values,
                "notes": notes,
                "methods": [_method_row(r, chosen, rows_of[r.method], burn_in_s) for r in results],
            }
            write_output(out / "tune.json", jsonout.dumps(summary) + "\n")
            write_report(out, scored, results, summary, rows_of)
            return Tuning(summary, out)
        except Interrupted as stop:
            raise TuningInterrupted(stop.signal_name, log.written, log_path, out) from None


def check_scorable(setup: tune_eval.Setup, objective: str) -> None:
    """What no candidate could be scored on, said before any is evaluated: captures without
    a magnetometer reading (the filter starts from the field), ARMSE without a truth."""
    recordings = setup.recordings
    if not any((r.kinds == Kind.MAG_FIELD).any() for r in recordings):
        raise HilError(
            f"{', '.join(str(r.path) for r in recordings)}: no MAG_FIELD frame accepted: nothing to tune "
            "the filter on (its attitude is estimated from the field)"
        )
    if objective == "armse" and all(r.truth is None for r in recordings):
        raise HilError(
            f"--objective armse needs the truth: none beside {', '.join(str(r.path) for r in recordings)} "
            "(give --truth FILE, or --objective nll or nis, from the frames alone)"
        )


def nothing_scored(objective: str, evaluations: int, rows: list, burn_in_s: float) -> str:
    """Why no candidate had a value of ``objective`` (``rows``: the winner's, per recording)."""
    spans = [float(r[-1, ROW.t_s] - r[0, ROW.t_s]) for r in rows if len(r)]
    if not spans:
        why = "the filter made no estimate on any capture (hil replay CAPTURE says why)"
    elif max(spans) < burn_in_s:
        why = (
            f"the estimates span at most {max(spans):.0f} s of mission time, within --burn-in "
            f"{burn_in_s:g} s: a shorter --burn-in?"
        )
    else:
        why = "no update scored after the burn-in (a truth that does not cover the run? hil replay says)"
    points = f"{evaluations} point{'s' if evaluations != 1 else ''}"
    return f"nothing scored: {objective} has no value at any of the {points} evaluated: {why}; no filter file written"


def _search(
    setup: tune_eval.Setup,
    objective: str,
    search: dict[str, Any],
    *,
    write: Callable[[tune_eval.Evaluation], None],
    known: dict[tuple[float, ...], tune_eval.Evaluation] | None,
    scheduler: str | None,
    local_workers: int | None,
    on_eval: Callable[[int, int, float], None] | None,
) -> tuple[tune.Objective, list[tune.MethodResult], str]:
    """The methods of ``search`` run, each evaluation made given to ``write`` as it comes back
    (in the order they end: a kill loses none made but the line being written) and those
    ``known`` taken instead: the objective with every evaluation, the methods' results, where it ran."""
    methods = tuple(search["methods"])
    budget = tune.evaluation_budget(
        methods, len(setup.params), search["grid_points"], search["max_evals"], search["design_points"]
    )
    done, best = 0, math.inf

    def evaluated(ev: tune_eval.Evaluation) -> None:
        nonlocal done, best
        done += 1
        best = min(best, ev.objective(objective))
        if on_eval is not None:
            on_eval(done, budget, best)

    if on_eval is not None:
        on_eval(0, budget, math.inf)
    if scheduler is None:
        tune_eval.warm_up(setup)
    with Workers(scheduler, shared=setup, local_workers=local_workers, ignore_signals=True) as workers:
        scored = tune.Objective(
            setup,
            objective,
            batch_map=lambda points: workers.map(
                tune_eval.evaluate_point, points, on_each=lambda _, ev: write(ev)
            ),
            on_eval=evaluated,
            known=known,
        )
        results = tune.tune_sequence(
            scored,
            methods,
            grid_points=search["grid_points"],
            max_evals=search["max_evals"],
            design_size=search["design_points"],
            design_kind=search["design"],
        )
        return scored, results, workers.where


def _folder_to_resume(out: Path | None) -> Path:
    """The folder ``--resume`` continues in: the one given, holding an evaluations log."""
    if out is None:
        raise HilError("--resume continues the tuning whose folder -o names: give -o DIR")
    if not (out / tune_log.LOG_NAME).is_file():
        raise HilError(
            f"{out / tune_log.LOG_NAME}: no evaluations log to resume from (hil tune -o {out} writes one)"
        )
    return out


def _refuse_an_earlier_log(out: Path | None, force: bool) -> None:
    """A folder holding a tuning's log is resumed or, with --force, started again: said so,
    rather than only "not empty"."""
    if out is not None and not force and (out / tune_log.LOG_NAME).is_file():
        raise HilError(
            f"{out}: holds an earlier tuning's evaluations ({tune_log.LOG_NAME}); give --resume to "
            "continue it, or --force to start again"
        )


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
