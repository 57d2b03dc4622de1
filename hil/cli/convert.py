"""``hil convert TABLE... -o CAPTURE``: recorded sensor samples into a capture of ICD frames.

One table, or several merged by time (a gyro table and a magnetometer table, say), each a
CSV with a time column, ``t_s`` (seconds) or ``t_us`` (integer microseconds); empty cells
where a board has no sample at a row's instant. The columns and units are in
``hil/io/samples.py`` and docs/cli.md; the capture goes straight into ``hil replay`` and
``hil tune``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.cli.common import add_profile_argument, number_in

# A capture's stamps are dates too (BLF's, ASC's and MF4's headers): a Unix time a 32-bit clock
# holds, which every format's date takes.
MAX_BASE_TIME_S = 2.0**32 - 1


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "convert",
        help="CSV tables of sensor samples into a capture of ICD frames (or a bus profile's)",
        description=__doc__,
    )
    p.add_argument(
        "tables",
        type=Path,
        nargs="+",
        metavar="TABLE",
        help="CSV: t_s or t_us; gyro_{x,y,z}_rad_s, mag_{x,y,z}_ut, temp_gyro_degc, temp_mag_degc "
        "(or temp_degc for both), each column in one of the tables",
    )
    p.add_argument(
        "-o",
        "--out",
        type=Path,
        required=True,
        help="capture to write: .log, .blf, .asc, .csv, .trc, .db, .mf4",
    )
    p.add_argument(
        "--base-time",
        type=number_in(0.0, MAX_BASE_TIME_S, why=" (a Unix time up to 2106)"),
        default=0.0,
        metavar="S",
        help="frame timestamps are S + t, S a Unix time from 0 to 2^32 (default 0)",
    )
    p.add_argument(
        "--no-obc",
        dest="obc_time",
        action="store_false",
        help="write no OBC_TIME frames: a bench's bus, the boards alone (default: OBC_TIME at 1 Hz, "
        "mission time t)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace a capture already at -o's path (once the new one is complete); without, it is refused",
    )
    add_profile_argument(p, with_filter=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.app.bus_profile import profile_for
    from hil.app.convert import convert_samples  # in-function, for start-up time: the codec imports numba

    say = lambda note: print(f"hil convert: {note}", file=sys.stderr)  # noqa: E731
    profile = profile_for(args.profile, say=say)
    done = convert_samples(
        args.tables, args.out, args.base_time, args.obc_time, profile=profile, force=args.force
    )
    print(
        f"hil convert: {done.gyro_samples} gyro and {done.mag_samples} magnetometer samples -> "
        f"{done.frames} frames in {args.out}"
    )
    return 0
