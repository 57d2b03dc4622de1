"""The estimator's accuracy over random seeds of a scenario, warm and cold (``hil accuracy``).

- warm start: the filter starts 10° and 0.05 deg/s per axis from the truth (as after a
  reset with a recent estimate); the scenario's own initial attitude, new noise per seed;
- cold start: a random true attitude per seed, and a filter that knows nothing of it,
  initialised from the first measurements (a bank of hypotheses about the field axis);
- residuals: a cold start on boards whose calibration misses a gyro bias of 0.1 deg/s per
  axis (random signs per seed) wandering at 2e-6 rad/s/√s, and 2 µT of hard iron per axis,
  estimated by filters/flight.toml (or the filter given).

Each run is the whole chain on the in-process virtual bus (:func:`run_in_process`), in a
folder of its own; runs go in parallel, one process each, on this machine's cores or on a Dask
cluster's workers (:class:`hil.app.workers.Workers`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from estimator.metrics import attitude_nees, residual_errors
from estimator.verdict import FAILED, HEALTHY, SUSPECT, verdict_for
from hil.app.pipeline import run_in_process, warm_start_from_truth
from hil.app.workers import Workers
from hil.config.filter import filter_for_run
from hil.config.scenario import Scenario, with_overrides
from hil.io import jsonout
from hil.io.folders import output_folder, write_output
from hil.io.truth_file import read_truth
from hil.resources import FLIGHT_FILTER

REGIMES = ("warm", "cold", "residuals")
# The residuals regime's boards (docs/accuracy.md, real boards): per axis, random signs per seed.
RESIDUAL_GYRO_BIAS_DEG_S, RESIDUAL_MAG_OFFSET_UT, RESIDUAL_BIAS_RW_RAD_S_SQRT_S = 0.1, 2.0, 2e-6
ACCURACY_WRITES = ("accuracy.json", *(f"{r}-seed*" for r in REGIMES))  # replaced with --force
NEES_GRID_S = 1.0  # the attitude NEES is averaged over seeds on this grid of mission time
# The residuals regime's targets (docs/accuracy.md), each for the worst seed, and the band of
# its Monte Carlo attitude NEES (3 dof).
RESIDUAL_TARGETS = {
    "convergence_time_s": 600.0,
    "attitude_error_rms_deg": 0.5,
    "gyro_bias_error_deg_s": 0.01,
    "mag_offset_error_ut": 0.1,
}
NEES_ATT_BAND = (2.0, 4.5)
VERDICT_WORDS = (HEALTHY, SUSPECT, FAILED)


@dataclass(frozen=True)
class AccuracyRuns:
    report: dict[str, Any]  # as in accuracy.json: the settings and one entry per run
    path: Path  # accuracy.json

    @property
    def runs(self) -> list[dict[str, Any]]:
        return self.report["runs"]


def random_attitude(seed: int) -> tuple[float, float, float, float]:
    """A uniformly random unit quaternion, scalar part ≥ 0, the same for the same seed."""
    q = np.random.default_rng(10_000 + seed).standard_normal(4)
    q /= np.linalg.norm(q)
    return tuple(float(v) for v in (q if q[0] >= 0 else -q))  # type: ignore[return-value]


def residuals_of(seed: int) -> dict[str, Any]:
    """The residuals regime's [residuals] for a seed."""
    signs = np.where(np.random.default_rng(20_000 + seed).random(6) < 0.5, -1.0, 1.0)
    return {
        "gyro_bias_rad_s": tuple(float(v) for v in signs[:3] * np.radians(RESIDUAL_GYRO_BIAS_DEG_S)),
        "mag_offset_ut": tuple(float(v) for v in signs[3:] * RESIDUAL_MAG_OFFSET_UT),
        "gyro_bias_rw_rad_s_sqrt_s": RESIDUAL_BIAS_RW_RAD_S_SQRT_S,
    }


def one_run(sc: Scenario, filter_path: str | None, seed: int, regime: str, folder: str) -> dict[str, Any]:
    """One seed of one regime, into ``folder``: its accuracy figures and wall time (and for
    the residuals regime the final residual errors and the attitude NEES on NEES_GRID_S)."""
    changes: dict[str, Any] = {"simulation": {"seed": seed}}
    if regime in ("cold", "residuals"):
        changes["initial"] = {"q_orb2b": random_attitude(seed)}
    if regime == "residuals":
        changes["residuals"] = residuals_of(seed)
        filter_path = filter_path or str(FLIGHT_FILTER)
    sc = with_overrides(sc, **changes)
    warm = warm_start_from_truth(sc, seed=seed) if regime == "warm" else None
    cfg = filter_for_run(filter_path, sc.source)
    result = run_in_process(sc, cfg, Path(folder), warm_start=warm, rerun_target=None)
    acc = result.accuracy.as_dict() if result.accuracy else {}
    stats = result.node_stats
    verdict = verdict_for(result.rows, stats.get("estimator", {}), cfg, stats.get("accepted_by_record", {}))  # type: ignore[arg-type]
    out = {
        "seed": seed,
        "regime": regime,
        **acc,
        "verdict": verdict.word,
        "verdict_reasons": list(verdict.reasons),
        "verdict_figures": verdict.figures,  # what it was judged on, for choosing thresholds
        "wall_time_s": result.emulation.wall_time_s,
    }
    if regime == "residuals":
        truth = read_truth(result.files.truth)
        out["final_errors"] = residual_errors(result.rows, truth)
        t, nees = attitude_nees(result.rows, truth)
        grid = np.arange(0.0, sc.simulation.duration_s, NEES_GRID_S)
        at = np.clip(np.searchsorted(t, grid), 0, len(t) - 1)
        out["nees_on_grid"] = np.where(np.abs(t[at] - grid) < NEES_GRID_S, nees[at], np.nan).tolist()
    return out


def _one_run_task(shared: tuple[Scenario, str | None], run: tuple[int, str, str]) -> dict[str, Any]:
    """:func:`one_run` as a task of :meth:`Workers.map`: the scenario and the filter go to each
    worker once, a run's seed, regime and folder with the run."""
    sc, filter_path = shared
    seed, regime, folder = run
    return one_run(sc, filter_path, seed, regime, folder)


def monte_carlo_nees(runs: list[dict[str, Any]]) -> float:
    """The attitude NEES averaged over the seeds at each grid time, then over the times after
    the latest seed's convergence (NaN if a seed never converged)."""
    t_conv = max(r["convergence_time_s"] for r in runs)
    if not np.isfinite(t_conv):
        return float("nan")
    grid = np.array([r["nees_on_grid"] for r in runs])
    per_time = np.mean(grid, axis=0)  # a grid time missing in any seed is NaN, and left out
    times = np.arange(grid.shape[1]) * NEES_GRID_S
    return float(np.nanmean(per_time[times > t_conv]))


def _mean(runs: list[dict[str, Any]], key: str) -> float:
    """The mean over the seeds that have the figure (a seed that never converged has none)."""
    values = [r[key] for r in runs if r.get(key) is not None and not np.isnan(r[key])]
    return float(np.mean(values)) if values else float("nan")


def _worst(values: list[float]) -> float:
    """The largest, or NaN if any is NaN (a seed that never converged is the worst)."""
    return float("nan") if any(np.isnan(v) for v in values) else max(values)


def _worst_axis(run: dict[str, Any], key: str) -> float:
    errors = run.get("final_errors", {}).get(key)
    return max(abs(v) for v in errors) if errors else float("nan")


def verdicts_against_truth(runs: list[dict[str, Any]]) -> dict[str, int]:
    """How often the verdict (from the frames alone) was wrong by the truth: a run that
    converged (θ < 2° to the end) called FAILED, and one that never did not called FAILED."""
    converged = [r for r in runs if not np.isnan(r["convergence_time_s"])]
    never = [r for r in runs if np.isnan(r["convergence_time_s"])]
    return {
        "converged": len(converged),
        "converged_called_failed": sum(r["verdict"] == FAILED for r in converged),
        "never_converged": len(never),
        "never_converged_not_called_failed": sum(r["verdict"] != FAILED for r in never),
    }


def regime_summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """A regime's means over its seeds, its worst seed by convergence time, and its verdicts
    against the truth."""
    worst = max(
        runs, key=lambda r: r["convergence_time_s"] if not np.isnan(r["convergence_time_s"]) else 1e18
    )
    return {
        "mean": {k: _mean(runs, k) for k in ("convergence_time_s", "sigma_q", "sigma_w_deg_s")},
        "worst_seed": worst["seed"],
        "worst_convergence_time_s": worst["convergence_time_s"],
        "verdicts": {word: sum(r["verdict"] == word for r in runs) for word in VERDICT_WORDS},
        "verdicts_against_truth": verdicts_against_truth(runs),
    }


def residuals_summary(runs: list[dict[str, Any]], nees_att: float) -> dict[str, Any]:
    """The residuals regime against its targets: each seed's figures (a residual's worst axis),
    the worst seed's, and whether each target and the NEES band are met (NaN, a seed that never
    converged, meets none)."""
    seeds = [
        {
            "seed": r["seed"],
            "convergence_time_s": r["convergence_time_s"],
            "attitude_error_rms_deg": r["attitude_error_deg"]["rms"],
            "gyro_bias_error_deg_s": _worst_axis(r, "gyro_bias_deg_s"),
            "mag_offset_error_ut": _worst_axis(r, "mag_offset_ut"),
        }
        for r in runs
    ]
    worst = {k: _worst([s[k] for s in seeds]) for k in RESIDUAL_TARGETS}
    met = {k: bool(worst[k] <= RESIDUAL_TARGETS[k]) for k in RESIDUAL_TARGETS}
    lo, hi = NEES_ATT_BAND
    return {
        "limits": RESIDUAL_TARGETS,
        "nees_att_band": NEES_ATT_BAND,
        "seeds": seeds,
        "worst": worst,
        "met": met,
        "nees_att": nees_att,
        "nees_att_met": bool(lo <= nees_att <= hi),
    }


def summary(runs: list[dict[str, Any]], nees_att: float | None) -> dict[str, Any]:
    """accuracy.json's "summary": each regime's means and worst seed, the residuals regime's
    targets and verdicts."""
    out: dict[str, Any] = {}
    for regime in REGIMES:
        mine = [r for r in runs if r["regime"] == regime]
        if mine:
            out[regime] = regime_summary(mine)
        if mine and regime == "residuals":
            out[regime]["targets"] = residuals_summary(mine, float("nan") if nees_att is None else nees_att)
    return out


def accuracy_runs(
    sc: Scenario,
    filter_path: Path | None,
    *,
    seeds: int = 10,
    jobs: int = 1,
    scheduler: str | None = None,
    out: Path | None = None,
    force: bool = False,
    regimes: tuple[str, ...] = REGIMES,
    on_run: Callable[[int, int], None] | None = None,
) -> AccuracyRuns:
    """Seeds 1…``seeds`` of ``sc`` (loaded from its file, with its duration) in each regime,
    ``jobs`` at a time on this machine, or on the workers of the Dask cluster whose scheduler
    is at ``scheduler`` (``jobs`` then unused), into ``out`` (default a fresh
    ``runs/accuracy-<date>-<time>``; one not empty only with ``force``, hil.io.folders). The
    filter is :func:`filter_for_run`'s for ``filter_path``; accuracy.json is written there.
    ``on_run`` is told (runs done, runs in all) as each run ends.

    A run's figures are the same wherever it runs (on workers of the same CPU features: numba
    compiles for each worker's CPU). On a cluster without a shared filesystem each run's
    folder is written on the worker that ran it, at the same path; accuracy.json, written
    here, holds every run's figures."""
    default = Path("runs") / time.strftime("accuracy-%Y%m%d-%H%M%S")
    out = output_folder(out, default, ACCURACY_WRITES, force=force, inputs=(filter_path, sc.source))
    fpath = str(filter_path) if filter_path else None
    # Absolute: a worker's own working folder is not the caller's (on a shared filesystem the
    # runs then land beside accuracy.json).
    runs = [
        (seed, regime, str(out.resolve() / f"{regime}-seed{seed}"))
        for regime in regimes
        for seed in range(1, seeds + 1)
    ]
    started = time.monotonic()
    with Workers(scheduler, shared=(sc, fpath), local_workers=max(1, min(jobs, len(runs)))) as workers:
        results = workers.map(_one_run_task, runs, on_result=on_run)
    residual_runs = [r for r in results if r["regime"] == "residuals"]
    extra = {"residuals_nees_att": monte_carlo_nees(residual_runs)} if residual_runs else {}
    for r in residual_runs:
        del r["nees_on_grid"]  # 5,545 numbers a seed an orbit: the mean above is what is kept
    report = {
        "scenario": sc.source,
        "filter": str(filter_path or "default"),
        "seeds": seeds,
        "duration_s": sc.simulation.duration_s,
        "runs": results,
        **extra,
        "summary": summary(results, extra.get("residuals_nees_att")),
        "wall_time_s": time.monotonic() - started,
    }
    path = out / "accuracy.json"
    write_output(path, jsonout.dumps(report) + "\n")
    return AccuracyRuns(report, path)
