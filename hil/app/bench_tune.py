"""``hil bench``'s tuning rows: the study's two-parameter tuning of one orbit and the flight
filter's six, batched over this machine's cores, beside one evaluation and the sequential
search (scipy's own Nelder–Mead, one candidate at a time, in this process); and the same
candidates on a real Dask cluster of one worker, then two."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import minimize

from estimator import tune, tune_eval
from estimator.tune_params import parse_params
from hil.app.dask_cluster import local_dask_cluster
from hil.app.tune_validation import simulate
from hil.app.workers import Workers
from hil.config.filter import load_filter
from hil.config.scenario import load_scenario, with_overrides
from hil.io.truth_file import truth_paths
from hil.resources import FLIGHT_FILTER, SEED_SCENARIO

STUDY_TARGET_S = 10.0
FLIGHT_TARGET_S = 60.0
FLIGHT_BUDGET = 300  # evaluations, the design's included


def tune_capture(folder: Path, orbits: float) -> Path:
    """The seed scenario over ``orbits`` orbits with its truth (made once, then reused)."""
    folder.mkdir(parents=True, exist_ok=True)
    capture = folder / f"tune-{orbits:g}-orbit.log"
    if not capture.exists() or not truth_paths(capture)[0].exists():
        sc = load_scenario(SEED_SCENARIO)
        simulate(with_overrides(sc, simulation={"duration_s": sc.orbit.period_s * orbits}), capture)
    return capture


def _setup(capture: Path, filter_path: Path | None, params: str) -> tune_eval.Setup:
    cfg = load_filter(filter_path) if filter_path else load_filter()
    rec = tune_eval.load_recording(capture, truth_paths(capture)[0])
    return tune_eval.make_setup([rec], cfg, parse_params(params, cfg), 300.0)


def one_evaluation_s(setup: tune_eval.Setup, repeat: int = 3) -> float:
    point = tune.manual_point(setup.cfg, setup.params)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        tune_eval.evaluate_point(setup, point)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def sequential_search(setup: tune_eval.Setup, grid_points: int, max_evals: int) -> dict[str, Any]:
    """The study's sequence one candidate at a time: the grid, then scipy's Nelder–Mead from its
    best, then the manual choice, in this process."""
    t0 = time.perf_counter()
    scored = tune.Objective(setup, "armse")
    g = tune.grid(scored, grid_points)
    steps = [float(a[1] - a[0]) for a in g.grid_axes]
    simplex = tune.simplex_around(g.best.point, steps, setup.params)
    res = minimize(
        lambda x: float(scored.values(np.array([x]))[0]),
        simplex[0],
        method="Nelder-Mead",
        options={
            "initial_simplex": simplex,
            "maxfev": max_evals,
            "xatol": tune.NM_XATOL_DECADES,
            "fatol": 0.0,
        },
    )
    scored.evaluation(tune.manual_point(setup.cfg, setup.params))
    return {
        "wall_s": time.perf_counter() - t0,
        "objective": float(res.fun),
        "evaluations": len(scored.evaluations),
    }


def batched_search(
    setup: tune_eval.Setup, methods: tuple[str, ...], workers: Workers, **budget: int
) -> dict[str, Any]:
    t0 = time.perf_counter()
    scored = tune.Objective(setup, "armse", batch_map=lambda pts: workers.map(tune_eval.evaluate_point, pts))
    results = tune.tune_sequence(scored, methods, **budget)
    nm = next(r for r in results if r.method == "nelder-mead")
    return {
        "wall_s": time.perf_counter() - t0,
        "objective": scored.value(nm.best),
        "evaluations": len(scored.evaluations),
        "rounds": scored.rounds,
        "nelder_mead_evaluations": len(nm.path),
    }


def bench_study_tuning(folder: Path, quick: bool) -> dict[str, Any]:
    """Qq, Qω of filters/seed.toml on one orbit at 10 Hz (a quarter with ``quick``): 9 × 9 grid,
    Nelder–Mead up to 60, manual."""
    setup = _setup(tune_capture(folder, 0.25 if quick else 1.0), None, "qq,qw")
    tune_eval.warm_up(setup)
    one = one_evaluation_s(setup)
    seq = sequential_search(setup, 9, 60)
    with Workers(None, shared=setup) as w:
        batched = batched_search(setup, ("grid", "nelder-mead", "manual"), w, grid_points=9, max_evals=60)
        where = w.where
    return {
        "orbits": 0.25 if quick else 1.0,
        "one_evaluation_s": one,
        "sequential": seq,
        "batched": {**batched, "workers": where},
        "speedup": seq["wall_s"] / batched["wall_s"],
        "same_result": abs(seq["objective"] - batched["objective"]) <= 1e-9,
        "target_s": STUDY_TARGET_S,
    }


def bench_flight_tuning(folder: Path, quick: bool) -> dict[str, Any]:
    """The six parameters of filters/flight.toml on one orbit, ``hil tune``'s defaults: a
    32-point Sobol design, then Nelder–Mead (30 a parameter), on this machine's cores."""
    setup = _setup(tune_capture(folder, 0.25 if quick else 1.0), FLIGHT_FILTER, "qq,qw,qb,qm,r_gyro,r_mag")
    tune_eval.warm_up(setup)
    one = one_evaluation_s(setup, repeat=1 if quick else 3)
    design_size = 32
    with Workers(None, shared=setup) as w:
        batched = batched_search(
            setup,
            ("design", "nelder-mead"),
            w,
            design_size=design_size,
            max_evals=FLIGHT_BUDGET - design_size - 1,
        )
        where = w.where
    return {
        "orbits": 0.25 if quick else 1.0,
        "one_evaluation_s": one,
        "batched": {**batched, "workers": where},
        "sequential_estimate_s": one * batched["evaluations"],
        "budget": FLIGHT_BUDGET,
        "target_s": FLIGHT_TARGET_S,
    }


def bench_cluster(folder: Path, quick: bool) -> dict[str, Any]:
    """A 6 × 6 grid of Qq, Qω on a quarter orbit, on a real Dask scheduler with one worker,
    then two (processes on 127.0.0.1): the speed-up, and that the results are the same."""
    setup = _setup(tune_capture(folder, 0.25), None, "qq,qw")
    n = 4 if quick else 6
    out: dict[str, Any] = {"candidates": n * n}
    results = {}
    for workers in (1, 2):
        with local_dask_cluster(workers) as address, Workers(address, shared=setup) as w:
            w.map(
                tune_eval.evaluate_point, [tune.manual_point(setup.cfg, setup.params)] * workers
            )  # load kernels
            t0 = time.perf_counter()
            scored = tune.Objective(
                setup, "armse", batch_map=lambda pts, w=w: w.map(tune_eval.evaluate_point, pts)
            )
            tune.grid(scored, n)
            out[f"workers_{workers}_s"] = time.perf_counter() - t0
            results[workers] = sorted(map(repr, scored.evaluations))
    out["speedup"] = out["workers_1_s"] / out["workers_2_s"]
    out["same_results"] = results[1] == results[2]
    return out
