"""``hil bench``: the benchmarks of docs/performance.md, each beside its baseline in one run.

Prints a table of figures and ratios and writes them to JSON. Takes a few minutes
(``--quick`` for a shorter pass); the captures it needs are made once in .cache/bench/.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "bench", help="benchmarks with their baselines, as a table and JSON", description=__doc__
    )
    p.add_argument("-o", "--out", type=Path, help="JSON file (default: runs/bench-<date>-<time>.json)")
    p.add_argument("--quick", action="store_true", help="fewer repetitions and shorter captures")
    p.add_argument(
        "--only",
        metavar="NAME,...",
        help="only these benchmarks, of filter, replay, live, growth, startup, demo, tune, cluster "
        "(default: all)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.app.bench import run_all  # in-function, for start-up time: the benchmarks import numba

    only = tuple(args.only.split(",")) if args.only else None
    results, out = run_all(args.out, quick=args.quick, only=only, say=say)
    print(format_table(results))
    print(f"written: {out}")
    return 0


def say(text: str) -> None:
    print(f"bench: {text}", file=sys.stderr, flush=True)


def _r(d: dict) -> str:
    return f"{d['median']:,.0f} ({d['min']:,.0f}–{d['max']:,.0f})"


def format_table(r: dict) -> str:
    """The rows of the benchmarks that ran (all, or those of --only)."""
    lines = ["| what | baseline in the same run | measured | ratio | target |", "|---|---|---|---|---|"]
    for name, rows in (
        ("filter", _filter_rows),
        ("replay", _replay_rows),
        ("live", _live_rows),
        ("growth", _growth_rows),
        ("startup", _startup_rows),
        ("demo", _demo_rows),
        ("tune", _tune_rows),
        ("cluster", _cluster_rows),
    ):
        if name in r:
            lines += rows(r[name])
    return "\n".join(lines)


def _filter_rows(f: dict) -> list[str]:
    return [
        f"| filter steps/s, compiled loop (`ekf_step`) | filterpy EKF with our f, h, F, H: {_r(f['filterpy_steps_s'])} "
        f"| {_r(f['compiled_loop_steps_s'])} | {f['ratio_compiled']:.0f}× | ≥ 50× and ≥ 300,000 |",
        f"| filter steps/s, compiled loop, 12 states (flight.toml) | the 6 states above "
        f"| {_r(f['compiled_loop_12_states_steps_s'])} | {f['ratio_12_to_6_states']:.2f}× | ≥ 200,000 |",
        f"| filter steps/s, compiled loop, 12 states, TLE and IGRF-14 degree 13 (leo-igrf.toml) "
        f"| the 12 states above | {_r(f['compiled_loop_12_states_igrf13_steps_s'])} "
        f"| {f['ratio_igrf13_to_dipole_12_states']:.2f}× | ≥ 150,000 |",
        f"| filter steps/s, one kernel call per frame from Python | same | {_r(f['python_driven_steps_s'])} "
        f"| {f['ratio_python_driven']:.0f}× | |",
        f"| (filterpy's own linear algebra, F, H, h(x) given) | | {_r(f['filterpy_linear_algebra_only_steps_s'])} "
        "| | |",
    ]


def _replay_rows(rp: dict) -> list[str]:
    lines = []
    for fmt in ("log", "blf"):
        x = rp[fmt]
        lines.append(
            f"| replay, one orbit `.{fmt}`, read + decode + filter, frames/s | LogReader only reading: "
            f"{_r(x['read_only_frames_s'])} | {_r(x['replay_frames_s'])} | {100 * x['ratio']:.0f} % "
            "| ≥ 100,000 and ≥ 40 % |"
        )
    v = rp.get("vendor_log")
    if v is not None:
        lines.append(
            f"| replay, the orbit in {v['profile']}'s frames `.log`, frames/s | the ICD's `.log` above: "
            f"{_r(rp['log']['replay_frames_s'])} | {_r(v['replay_frames_s'])} | {100 * v['ratio_to_icd_log']:.0f} % "
            "| ≥ 80 % |"
        )
    return lines


def _live_rows(lv: dict) -> list[str]:
    svc, base = lv["service"], lv["baseline_counting_listener"]
    return [
        f"| live, virtual bus, {svc['sensor_frames_per_s']:,.0f} sensor frames/s | counting listener: "
        f"{base['received']:,} of {base['frames_sent']:,} received | {svc['received']:,} of "
        f"{svc['frames_sent']:,} received, {svc['filter_updates']:,} updates, {svc['dropped']} dropped, "
        f"in-node latency p50 {svc['latency_ms_p50']:.3f} ms, p99 {svc['latency_ms_p99']:.3f} ms; "
        f"frame age at estimate, tracking, p50 {svc['age_ms_p50']:.2f} ms, p99 {svc['age_ms_p99']:.2f} ms "
        f"(p99 {svc['age_ms_p99_during_start_up_bank'] or 0:.0f} ms while the 8-filter start-up bank runs) | | "
        "no drop, p50 and p99 ≤ 1 ms |"
    ]


def _growth_rows(g: dict) -> list[str]:
    growth = ", ".join(
        f"{row['orbits']:g}: {row['us_per_frame']:.1f} µs/frame ({row['time_per_frame_vs_1_orbit']:.2f}×"
        + (f", the added frames {row['marginal_us_per_frame']:.1f}" if "marginal_us_per_frame" in row else "")
        + f"), {row['peak_rss_mb']:.0f} MB"
        for row in g["rows"]
    )
    return [
        f"| replay cost per frame and peak memory by orbits | 1 orbit | {growth} | | linear ±10 %, flat |"
    ]


def _startup_rows(st: dict) -> list[str]:
    return [
        f"| start-up, `hil replay --help` | `import can`: {st['import_can_s']['median']:.2f} s | "
        f"{st['hil_replay_help_s']['median']:.2f} s | | < 1 s |",
        f"| `hil demo -d 5`, first run (empty compile cache) and second | | {st['demo_5s_first_s']:.1f} s, "
        f"{st['demo_5s_second_s']:.1f} s | | no compile on the second |",
    ]


def _demo_rows(dm: dict) -> list[str]:
    d = dm["demo_one_orbit_wall_s"]
    return [
        f"| `hil demo`, one orbit, wall | the same {dm['frames_on_the_bus']:,} frames node to node on the bare "
        f"virtual bus: {dm['bare_bus_same_frames_s']:.1f} s | {d['median']:.1f} s ({d['min']:.1f}–{d['max']:.1f}) "
        f"| {dm['ratio_demo_to_bare_bus']:.1f}× | a few seconds |"
    ]


def _tune_rows(t: dict) -> list[str]:
    st, fl = t["study"], t["flight"]
    seq, b = st["sequential"], st["batched"]
    fb = fl["batched"]
    same = "the same objective (≤ 1e-9)" if st["same_result"] else "**a different objective**"
    return [
        f"| `hil tune`, Qq, Qω of seed.toml, {st['orbits']:g} orbit at 10 Hz, 9 × 9 grid + Nelder–Mead ≤ 60 + "
        f"manual, wall | one evaluation {st['one_evaluation_s']:.2f} s; the sequential search (scipy's "
        f"Nelder–Mead, one candidate at a time) {seq['wall_s']:.1f} s, {seq['evaluations']} evaluations "
        f"| {b['wall_s']:.1f} s on {b['workers']}, {b['evaluations']} evaluations in {b['rounds']} rounds, {same} "
        f"| {st['speedup']:.2f}× | ≤ {st['target_s']:.0f} s |",
        f"| `hil tune`, six parameters of flight.toml, {fl['orbits']:g} orbit, Sobol 32 + Nelder–Mead, "
        f"≤ {fl['budget']} evaluations, wall | one evaluation {fl['one_evaluation_s']:.2f} s "
        f"(× {fb['evaluations']}: {fl['sequential_estimate_s']:.0f} s) "
        f"| {fb['wall_s']:.1f} s on {fb['workers']}, {fb['evaluations']} evaluations in {fb['rounds']} rounds "
        f"| {fl['sequential_estimate_s'] / fb['wall_s']:.2f}× | ≤ {fl['target_s']:.0f} s |",
    ]


def _cluster_rows(c: dict) -> list[str]:
    same = "identical results" if c["same_results"] else "**results differ**"
    return [
        f"| Dask cluster on 127.0.0.1, {c['candidates']} candidates (a quarter orbit each) | one worker: "
        f"{c['workers_1_s']:.1f} s | two workers: {c['workers_2_s']:.1f} s, {same} | {c['speedup']:.2f}× | |"
    ]
