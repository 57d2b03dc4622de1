"""The estimator's accuracy over random seeds of a scenario, warm and cold (``hil accuracy``).

- warm start: the filter starts 10° and 0.05 deg/s per axis from the truth (as after a
  reset with a recent estimate); the scenario's own initial attitude, new noise per seed;
- cold start: a random true attitude per seed, and a filter that knows nothing of it,
  initialised from the first measurements (a bank of hypotheses about the field axis).

Each run is the whole chain on the in-process virtual bus (:func:`run_in_process`), in a
folder of its own; runs go in parallel, one process each.
"""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil.app.pipeline import run_in_process, warm_start_from_truth
from hil.config.filter import filter_for_run
from hil.config.scenario import Scenario, with_overrides
from hil.io import jsonout
from hil.io.folders import ensure_folder

REGIMES = ("warm", "cold")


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


def one_run(sc: Scenario, filter_path: str | None, seed: int, regime: str, folder: str) -> dict[str, Any]:
    """One seed of one regime, into ``folder``: its accuracy figures and wall time."""
    changes: dict[str, Any] = {"simulation": {"seed": seed}}
    if regime == "cold":
        changes["initial"] = {"q_orb2b": random_attitude(seed)}
    sc = with_overrides(sc, **changes)
    warm = warm_start_from_truth(sc, seed=seed) if regime == "warm" else None
    cfg = filter_for_run(filter_path, sc.source)
    result = run_in_process(sc, cfg, Path(folder), warm_start=warm, rerun_target=None)
    acc = result.accuracy.as_dict() if result.accuracy else {}
    return {"seed": seed, "regime": regime, **acc, "wall_time_s": result.emulation.wall_time_s}


def accuracy_runs(
    sc: Scenario, filter_path: Path | None, *, seeds: int = 10, jobs: int = 1, out: Path | None = None
) -> AccuracyRuns:
    """Seeds 1…``seeds`` of ``sc`` (loaded from its file, with its duration), warm then cold,
    ``jobs`` at a time, into ``out`` (default ``runs/accuracy-<date>-<time>``). The filter
    is :func:`filter_for_run`'s for ``filter_path``; accuracy.json is written there."""
    out = out or Path("runs") / time.strftime("accuracy-%Y%m%d-%H%M%S")
    ensure_folder(out)
    fpath = str(filter_path) if filter_path else None
    jobs_args = [
        (sc, fpath, seed, regime, str(out / f"{regime}-seed{seed}"))
        for regime in REGIMES
        for seed in range(1, seeds + 1)
    ]
    started = time.monotonic()
    with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
        results = list(pool.map(one_run, *zip(*jobs_args, strict=True)))
    report = {
        "scenario": sc.source,
        "filter": str(filter_path or "default"),
        "seeds": seeds,
        "duration_s": sc.simulation.duration_s,
        "runs": results,
        "wall_time_s": time.monotonic() - started,
    }
    path = out / "accuracy.json"
    path.write_text(jsonout.dumps(report) + "\n", encoding="utf-8")
    return AccuracyRuns(report, path)
