"""The field model's share of the attitude error, measured: captures emulated with the IGRF-14
to degree 13 as the truth's field (scenarios/leo-igrf.toml, one per seed), each replayed by the
flight filter with another field model in its place (the tilted dipole of the IGRF's degree-1
terms at the epoch, the IGRF to degree 1, 5, 8 and 13); per model the attitude error after
convergence over every capture (mean, 95th percentile, max) and the compiled loop's steps per
second on the same frames (hil.app.bench's measure)."""

from __future__ import annotations

import dataclasses
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from estimator.metrics import convergence_time_s, errors_against_truth
from estimator.model import FilterModel
from estimator.rows import read_rows
from hil.app import bench_filter
from hil.app.bench_timing import timed
from hil.app.replay import replay_capture
from hil.app.tune_validation import simulate
from hil.config.filter import FilterConfig, load_filter
from hil.config.scenario import Field, Scenario, load_scenario, with_overrides
from hil.io.truth_file import read_truth, truth_paths
from hil.physics.epoch import parse_epoch_utc
from hil.physics.igrf import decimal_year_utc, gauss_coefficients_nt
from hil.resources import FLIGHT_FILTER, LEO_IGRF_SCENARIO

SEEDS = (1, 2, 3)
DURATION_S = 3000.0  # about half an orbit: the filter converges in ~300 s on leo-igrf.toml
AFTER_S = 600.0  # "after convergence": an IGRF filter converges within 600 s
DEGREES = (1, 5, 8, 13)


def field_models(sc: Scenario) -> dict[str, Field]:
    """The models compared, by name: the tilted dipole (the IGRF's g10, g11, h11 at the
    epoch) and the IGRF to each of DEGREES."""
    g, h = gauss_coefficients_nt(decimal_year_utc(parse_epoch_utc(sc.simulation.epoch_utc)), 1)
    dipole = Field(model="tilted", g10_nt=float(g[1, 0]), g11_nt=float(g[1, 1]), h11_nt=float(h[1, 1]))
    return {"tilted dipole": dipole, **{f"IGRF degree {d}": Field(model="igrf", degree=d) for d in DEGREES}}


def steps_per_s(cfg: FilterConfig, n_steps: int = 20000, repeat: int = 5) -> float:
    """The compiled loop's median steps per second for this filter on the seed scenario's frames."""
    d = bench_filter.filter_inputs(n_steps)
    arrays = (d["t_from"], d["t_to"], d["is_mag"], d["z"], d["temp"])
    model = FilterModel.from_config(cfg)
    n = model.layout.n
    x0 = np.concatenate((d["x0"], np.zeros(n - 6)))
    p0 = np.diag(np.concatenate(([1e-3] * 3, [1e-6] * 3, [1e-5] * 3, [4.0] * 3))[:n])
    bundle = model.arrays()
    bench_filter.run_steps(x0, p0, d["q0"], *(a[:10] for a in arrays), bundle)  # compiled outside the timing

    def run() -> int:
        bench_filter.run_steps(x0, p0, d["q0"], *arrays, bundle)
        return n_steps

    return timed(run, repeat)["median"]


def field_budget(
    scenario: Path = LEO_IGRF_SCENARIO,
    filter_path: Path = FLIGHT_FILTER,
    seeds: tuple[int, ...] = SEEDS,
    duration_s: float = DURATION_S,
    after_s: float = AFTER_S,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    base = load_scenario(scenario)
    cfg = load_filter(filter_path, scenario=scenario)
    models = field_models(base)
    errors: dict[str, list[np.ndarray]] = {name: [] for name in models}
    converged: dict[str, list[float]] = {name: [] for name in models}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            sc = with_overrides(base, simulation={"seed": seed, "duration_s": duration_s})
            capture = Path(tmp) / f"seed{seed}.log"
            simulate(sc, capture)
            truth = read_truth(truth_paths(capture)[0])
            for name, fld in models.items():
                out = Path(tmp) / f"seed{seed}-{name.replace(' ', '-')}"
                replay_capture(capture, dataclasses.replace(cfg, field=fld), out=out, rerun_target=None)
                err = errors_against_truth(read_rows(out / "estimates.csv"), truth)
                errors[name].append(err.attitude_deg[err.t_s >= after_s])
                converged[name].append(convergence_time_s(err.t_s, err.attitude_deg))
    rows = []
    for name, fld in models.items():
        e = np.concatenate(errors[name])
        row = {
            "field": name,
            "mean_deg": float(e.mean()),
            "p95_deg": float(np.percentile(e, 95)),
            "max_deg": float(e.max()),
            "converged_s": [float(c) for c in converged[name]],
            "steps_per_s": steps_per_s(dataclasses.replace(cfg, field=fld)),
        }
        rows.append(row)
        if on_row is not None:
            on_row(row)
    return rows
