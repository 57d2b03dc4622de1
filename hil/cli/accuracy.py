"""``hil accuracy``: the estimator's accuracy over random seeds of a scenario, warm and cold.

- warm start: the filter starts 10° and 0.05 deg/s per axis from the truth (as after a
  reset with a recent estimate); the scenario's own initial attitude, new noise per seed;
- cold start: a random true attitude per seed, and a filter that knows nothing of it,
  initialised from the first measurements (a bank of hypotheses about the field axis);
- residuals: a cold start on boards whose calibration misses a gyro bias of 0.1 deg/s per
  axis (random signs) wandering at 2e-6 rad/s/√s and 2 µT of hard iron per axis, with
  filters/flight.toml (or the filter given), reported against its targets.

Each run is the whole chain on the in-process virtual bus; runs go in parallel, on this
machine's cores or on a Dask cluster's workers (--scheduler).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from hil.cli.common import (
    NEVER,
    NOT_CONVERGED,
    NOT_ESTIMATED,
    StatusLine,
    add_out_arguments,
    add_scenario_arguments,
    fmt,
    integer_in,
    scenario_from_args,
)

MAX_JOBS = 256  # processes at once: each compiles and holds a run (~300 MB)


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "accuracy",
        help="accuracy over random seeds, warm and cold start",
        description=__doc__,
    )
    add_scenario_arguments(p, faults=False)
    p.add_argument(
        "-f",
        "--filter",
        type=Path,
        help="filter file (default: filters/seed.toml, or for another scenario its own model)",
    )
    p.add_argument(
        "-n",
        "--seeds",
        type=integer_in(1, 10_000),
        default=10,
        help="number of seeds, 1 to 10,000 (default 10)",
    )
    p.add_argument(
        "-r",
        "--regime",
        action="append",
        choices=("warm", "cold", "residuals"),
        help="a regime to run (repeatable; default: all three)",
    )
    p.add_argument(
        "-j",
        "--jobs",
        type=integer_in(1, MAX_JOBS, why=" (processes at once)"),
        default=os.cpu_count() or 1,
        help=f"parallel runs on this machine, 1 to {MAX_JOBS} (default: all cores)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a Dask scheduler, e.g. tcp://10.0.0.5:8786: the runs go to its workers; "
        "default: this machine's cores (--jobs)",
    )
    add_out_arguments(p, "runs/accuracy-<date>-<time>")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.app.accuracy import accuracy_runs  # in-function, for start-up time: the runs import numba

    sc = scenario_from_args(args)
    chosen = {"regimes": tuple(dict.fromkeys(args.regime))} if args.regime else {}  # default: all
    with StatusLine("hil accuracy: ") as status:
        done = accuracy_runs(
            sc,
            args.filter,
            seeds=args.seeds,
            jobs=args.jobs,
            scheduler=args.scheduler,
            out=args.out,
            force=args.force,
            on_run=lambda n, total: status(f"{n}/{total} runs done", now=True),
            **chosen,
        )
    print(format_report(done.report))
    print(f"written: {done.path}")
    return 0


def format_report(report: dict) -> str:
    """accuracy.json as the tables `hil accuracy` prints: a regime's seeds, its mean and worst
    seed (its "summary"), the residuals regime against its targets."""
    from estimator.evaluate import STUDY  # in-function, for start-up time: it imports numba

    results, summary = report["runs"], report["summary"]
    lines = []
    warm = [r for r in results if r["regime"] == "warm"]
    cold = [r for r in results if r["regime"] == "cold"]
    if warm:
        mean = summary["warm"]["mean"]
        lines += [
            "warm start (10° and 0.05 deg/s per axis from the truth):",
            "| seed | convergence, s | ⟨σ_q⟩ | ⟨σ_ω⟩, deg/s | attitude error RMS, deg | ARMSE |",
            "|---|---|---|---|---|---|",
            *(
                f"| {r['seed']} | {fmt(r['convergence_time_s'], '.1f', NEVER)} | {fmt(r['sigma_q'], '.5f', NOT_CONVERGED)} | {fmt(r['sigma_w_deg_s'], '.5f', NOT_CONVERGED)} "
                f"| {fmt(r['attitude_error_deg']['rms'], '.3f', NOT_CONVERGED)} | {fmt(r['armse'], '.5f', NOT_CONVERGED)} |"
                for r in warm
            ),
            f"| **mean** | **{fmt(mean['convergence_time_s'], '.1f', NEVER)}** | **{fmt(mean['sigma_q'], '.5f', NOT_CONVERGED)}** | "
            f"**{fmt(mean['sigma_w_deg_s'], '.5f', NOT_CONVERGED)}** | | |",
            f"| study | {STUDY['convergence_time_s']:g} | {STUDY['sigma_q']:g} | {STUDY['sigma_w_deg_s']:g} | | |",
            f"worst seed: {summary['warm']['worst_seed']} "
            f"(convergence {fmt(summary['warm']['worst_convergence_time_s'], '.1f', NEVER)} s)",
            verdicts_line(summary["warm"]),
            "",
        ]
    if cold:
        mean = summary["cold"]["mean"]
        lines += [
            "cold start (random true attitude, filter initialised from the first measurements):",
            "| seed | time to < 2° for good, s | ⟨σ_q⟩ | ⟨σ_ω⟩, deg/s | attitude error RMS, deg |",
            "|---|---|---|---|---|",
            *(
                f"| {r['seed']} | {fmt(r['convergence_time_s'], '.1f', NEVER)} | {fmt(r['sigma_q'], '.5f', NOT_CONVERGED)} | {fmt(r['sigma_w_deg_s'], '.5f', NOT_CONVERGED)} "
                f"| {fmt(r['attitude_error_deg']['rms'], '.3f', NOT_CONVERGED)} |"
                for r in cold
            ),
            f"| **mean** | **{fmt(mean['convergence_time_s'], '.1f', NEVER)}** | **{fmt(mean['sigma_q'], '.5f', NOT_CONVERGED)}** | "
            f"**{fmt(mean['sigma_w_deg_s'], '.5f', NOT_CONVERGED)}** | |",
            verdicts_line(summary["cold"]),
            "",
        ]
    if "residuals" in summary:
        lines += [*_residuals_report(summary["residuals"]["targets"]), verdicts_line(summary["residuals"])]
    return "\n".join(lines).rstrip("\n")


def verdicts_line(regime: dict) -> str:
    """A regime's verdicts (from the frames alone) and how often the truth says they were wrong."""
    counts, wrong = regime["verdicts"], regime["verdicts_against_truth"]
    return (
        "verdicts: "
        + ", ".join(f"{n} {word}" for word, n in counts.items())
        + f"; against the truth: {wrong['converged_called_failed']} of {wrong['converged']} converged runs "
        f"called FAILED, {wrong['never_converged_not_called_failed']} of {wrong['never_converged']} "
        "never converged not called FAILED"
    )


def _residuals_report(targets: dict) -> list[str]:
    """The residuals regime's table and its targets ("Real boards I")."""
    worst, met, limit = targets["worst"], targets["met"], targets["limits"]
    lo, hi = targets["nees_att_band"]

    def verdict(ok: bool) -> str:
        return "met" if ok else "**not met**"

    def shown(key: str, spec: str, missing: str) -> str:
        return f"{fmt(worst[key], spec, missing)} ({verdict(met[key])})"

    return [
        "residuals (cold start; gyro bias 0.1 deg/s per axis, random walk 2e-6 rad/s/√s, hard iron 2 µT per axis):",
        "| seed | time to < 2° for good, s | attitude error RMS after, deg | final gyro-bias error, deg/s (worst axis) "
        "| final hard-iron error, µT (worst axis) |",
        "|---|---|---|---|---|",
        *(
            f"| {s['seed']} | {fmt(s['convergence_time_s'], '.1f', NEVER)} | {fmt(s['attitude_error_rms_deg'], '.3f', NOT_CONVERGED)} "
            f"| {fmt(s['gyro_bias_error_deg_s'], '.4f', NOT_ESTIMATED)} | {fmt(s['mag_offset_error_ut'], '.3f', NOT_ESTIMATED)} |"
            for s in targets["seeds"]
        ),
        f"| target | ≤ {limit['convergence_time_s']:g} every seed | ≤ {limit['attitude_error_rms_deg']:g} "
        f"| ≤ {limit['gyro_bias_error_deg_s']:g} | ≤ {limit['mag_offset_error_ut']:g} |",
        f"| worst | {shown('convergence_time_s', '.1f', NEVER)} | {shown('attitude_error_rms_deg', '.3f', NOT_CONVERGED)} "
        f"| {shown('gyro_bias_error_deg_s', '.4f', NOT_ESTIMATED)} | {shown('mag_offset_error_ut', '.3f', NOT_ESTIMATED)} |",
        f"Monte Carlo NEES of the attitude (3 dof), mean over seeds then time after convergence: {fmt(targets['nees_att'], '.2f', 'no seed converged')} "
        f"(target [{lo}, {hi}]: {verdict(targets['nees_att_met'])})",
    ]
