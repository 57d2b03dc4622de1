"""``hil faults``: the reliability figures.

1. Random frames: N random frames (random identifiers, lengths and payloads, half of them
   on the ICD's identifiers) mixed into the seed scenario's own frames, through the
   decoder and the filter: crashes, non-finite states, and every frame counted.
2. Faults: for each of the emulator's faults, the seed scenario from a warm start with
   the fault in a window: the attitude error after recovery beside the clean run's, the
   largest error during the fault, and the time from the fault's end until the error is
   back within 0.5° of the clean run's for good.
3. Valid-CRC garbage: random payloads with a valid CRC and SEQ on 20, 50 and 100 % of the
   sensor frames in the window: rows non-finite, frames published out of the bus contract,
   FAULTs published, the share of the valid readings still used, the attitude error during
   it beside the clean run's, and the time until back within 2× of the clean run's error.
Exit status 1 if the random frames crashed anything or left a non-finite state, or garbage
made a non-finite row or an out-of-contract frame.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from hil.cli.common import (
    add_out_arguments,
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
    add_out_arguments(p, "runs/faults-<date>-<time>")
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
        force=args.force,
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
    lines += ["", f"valid-CRC garbage on a share of the sensor frames in [{start:g}, {end:g}) s:"]
    lines.append(
        f"{'share':>6} {'garbage':>8} {'non-finite rows':>16} {'invalid published':>18} {'FAULTs':>7} "
        f"{'valid used':>11} {'error during':>13} {'clean':>6} {'back within 2x, s':>18}"
    )
    for g in done.garbage:
        lines.append(
            f"{g.share:6.0%} {g.garbage_frames:8,} {g.non_finite_rows:16} {g.invalid_published:18} "
            f"{g.faults_published:7} {'-' if math.isnan(g.valid_used) else f'{g.valid_used:.1%}':>11} {g.error_during_deg:13.3f} "
            f"{g.clean_error_during_deg:6.3f} {_f(g.recovery_s, '18.0f')}"
        )
    print("\n".join(lines))
    print(f"written: {done.path}")
    return 0 if done.survived_fuzz and done.garbage_contained else 1
