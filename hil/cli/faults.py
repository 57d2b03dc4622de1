"""``hil faults``: the reliability figures.

1. Random frames: N random frames (random identifiers, lengths and payloads, half of them
   on the ICD's identifiers) mixed into the seed scenario's own frames, through the
   decoder and the filter: crashes, non-finite states, and every frame counted.
2. Faults: for each of the emulator's faults, the seed scenario from a warm start with
   the fault in a window: the attitude error after recovery beside the clean run's, the
   largest error during the fault, and the time from the fault's end until the error is
   back within 0.5° of the clean run's for good.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from hil.cli.common import (
    add_scenario_arguments,
    filter_from_args,
    integer_in,
    mission_seconds,
    scenario_from_args,
)
from hil.errors import HilError

MAX_RANDOM_FRAMES = 10**8  # ~4 GB of random frames held at once


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "faults",
        help="reliability figures: random frames and injected faults",
        description=__doc__,
    )
    add_scenario_arguments(p, faults=False, duration_default="900 s")  # hil.app.reliability.DURATION_S
    p.add_argument("-f", "--filter", type=Path, help="filter file (default: filters/seed.toml)")
    p.add_argument(
        "--random-frames",
        type=integer_in(0, MAX_RANDOM_FRAMES, why=" (held in memory, ~40 bytes each)"),
        default=1_000_000,
        help="random frames, 0 to 10^8 (default 1,000,000)",
    )
    p.add_argument(
        "--window",
        type=mission_seconds,
        nargs=2,
        default=(300.0, 420.0),
        metavar=("START", "END"),
        help="the fault's window, mission s (default 300 420)",
    )
    p.add_argument("-o", "--out", type=Path, help="output folder (default: runs/faults-<date>-<time>)")
    p.set_defaults(func=run, duration=None)


def _f(v: float, fmt: str) -> str:
    return "never" if math.isnan(v) else format(v, fmt)


def run(args: argparse.Namespace) -> int:
    from hil.app.reliability import DURATION_S, reliability  # in-function, for start-up time: numba

    start, end = args.window
    duration = args.duration or DURATION_S
    if not start < end <= duration:
        raise HilError(f"--window {start:g} {end:g}: expected START < END ≤ the run's {duration:g} s")
    sc = scenario_from_args(args)
    cfg = filter_from_args(args)
    done = reliability(
        sc,
        cfg,
        random_frames=args.random_frames,
        window_s=tuple(args.window),
        duration_s=args.duration,
        out=args.out,
    )
    fz = done.fuzz
    lines = [
        f"random frames: {fz.random_frames:,} among {fz.sensor_frames:,} of the boards' in {fz.seconds:.1f} s: "
        f"crashes {fz.crashes}, rows with a non-finite value {fz.non_finite_rows}, "
        f"final state {'finite' if fz.state_finite else 'NOT finite'}",
        f"  counted: received {fz.received:,} = accepted {fz.accepted:,} + rejected "
        f"{sum(fz.rejected.values()):,} ({', '.join(f'{k} {v:,}' for k, v in sorted(fz.rejected.items()))})",
        f"  filter: {', '.join(f'{k} {v}' for k, v in sorted(fz.counts.items()))}",
        "",
    ]
    start, end = done.window_s
    lines.append(f"faults in [{start:g}, {end:g}) s of {done.duration_s:g} s, warm start:")
    lines.append(
        f"{'fault':34} {'error after, deg':>17} {'clean, deg':>11} {'max during':>11} {'recovery, s':>12}"
    )
    for r in done.faults:
        lines.append(
            f"{r.name:34} {r.error_after_deg:17.3f} {r.clean_error_after_deg:11.3f} "
            f"{_f(r.max_error_in_fault_deg, '11.2f')} {_f(r.recovery_s, '12.1f')}"
        )
    print("\n".join(lines))
    print(f"written: {done.path}")
    return 0 if done.survived_fuzz else 1
