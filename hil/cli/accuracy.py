"""``hil accuracy``: the estimator's accuracy over random seeds of a scenario, warm and cold.

- warm start: the filter starts 10° and 0.05 deg/s per axis from the truth (as after a
  reset with a recent estimate); the scenario's own initial attitude, new noise per seed;
- cold start: a random true attitude per seed, and a filter that knows nothing of it,
  initialised from the first measurements (a bank of hypotheses about the field axis).

Each run is the whole chain on the in-process virtual bus; runs go in parallel.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from hil.cli.common import add_scenario_arguments, scenario_from_args


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "accuracy",
        help="accuracy over random seeds, warm and cold start",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_scenario_arguments(p, faults=False)
    p.add_argument(
        "-f",
        "--filter",
        type=Path,
        help="filter file (default: filters/seed.toml, or for another scenario its own model)",
    )
    p.add_argument("-n", "--seeds", type=int, default=10, help="number of seeds (default 10)")
    p.add_argument(
        "-j", "--jobs", type=int, default=os.cpu_count() or 1, help="parallel runs (default: all cores)"
    )
    p.add_argument("-o", "--out", type=Path, help="output folder (default: runs/accuracy-<date>-<time>)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.app.accuracy import accuracy_runs  # in-function, for start-up time: the runs import numba

    sc = scenario_from_args(args)
    done = accuracy_runs(sc, args.filter, seeds=args.seeds, jobs=args.jobs, out=args.out)
    print(format_report(done.runs))
    print(f"written: {done.path}")
    return 0


def _mean(rows: list[dict], key: str) -> float:
    import numpy as np  # in-function, for start-up time

    vals = [r[key] for r in rows if r.get(key) is not None and not math.isnan(r[key])]
    return float(np.mean(vals)) if vals else float("nan")


def format_report(results: list[dict]) -> str:
    from estimator.evaluate import STUDY  # in-function, for start-up time: it imports numba

    lines = []
    warm = [r for r in results if r["regime"] == "warm"]
    cold = [r for r in results if r["regime"] == "cold"]
    if warm:
        worst = max(
            warm, key=lambda r: r["convergence_time_s"] if not math.isnan(r["convergence_time_s"]) else 1e18
        )
        lines += [
            "warm start (10° and 0.05 deg/s per axis from the truth):",
            "| seed | convergence, s | ⟨σ_q⟩ | ⟨σ_ω⟩, deg/s | attitude error RMS, deg | ARMSE |",
            "|---|---|---|---|---|---|",
            *(
                f"| {r['seed']} | {r['convergence_time_s']:.1f} | {r['sigma_q']:.5f} | {r['sigma_w_deg_s']:.5f} "
                f"| {r['attitude_error_deg']['rms']:.3f} | {r['armse']:.5f} |"
                for r in warm
            ),
            f"| **mean** | **{_mean(warm, 'convergence_time_s'):.1f}** | **{_mean(warm, 'sigma_q'):.5f}** | "
            f"**{_mean(warm, 'sigma_w_deg_s'):.5f}** | | |",
            f"| study | {STUDY['convergence_time_s']:g} | {STUDY['sigma_q']:g} | {STUDY['sigma_w_deg_s']:g} | | |",
            f"worst seed: {worst['seed']} (convergence {worst['convergence_time_s']:.1f} s)",
            "",
        ]
    if cold:
        lines += [
            "cold start (random true attitude, filter initialised from the first measurements):",
            "| seed | time to < 2° for good, s | ⟨σ_q⟩ | ⟨σ_ω⟩, deg/s | attitude error RMS, deg |",
            "|---|---|---|---|---|",
            *(
                f"| {r['seed']} | {r['convergence_time_s']:.1f} | {r['sigma_q']:.5f} | {r['sigma_w_deg_s']:.5f} "
                f"| {r['attitude_error_deg']['rms']:.3f} |"
                for r in cold
            ),
            f"| **mean** | **{_mean(cold, 'convergence_time_s'):.1f}** | **{_mean(cold, 'sigma_q'):.5f}** | "
            f"**{_mean(cold, 'sigma_w_deg_s'):.5f}** | |",
        ]
    return "\n".join(lines)
