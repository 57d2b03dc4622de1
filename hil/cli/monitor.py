"""``hil monitor``: a live decoded view of a bus profile's frames on a CAN bus (the ICD's by default).

One line per record: its rate over the recent window, frames received, counter gaps (lost),
CRC errors and other rejections, and its last value with the database's names and units, redrawn in place
a few times a second on a terminal. Elsewhere (a pipe, a file) the table is printed at the
end, and every ``--interval`` seconds if given. Ctrl-C or SIGTERM ends it with the final
table (exit status 0).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from typing import IO, TYPE_CHECKING

from hil.cli.common import add_bus_arguments, add_profile_argument, bus_config_from_args, positive_float
from hil.io import jsonout

if TYPE_CHECKING:
    from hil.app.monitor import SignalFormat
    from hil.io.monitor import MonitorSnapshot

REDRAW_S = 0.25  # a terminal's refresh period


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("monitor", help="show the decoded frames on a CAN bus, live", description=__doc__)
    add_bus_arguments(p)
    p.add_argument(
        "-d",
        "--duration",
        type=positive_float,
        metavar="S",
        help="stop after S seconds and print the final table (default: run until stopped)",
    )
    p.add_argument(
        "--interval",
        type=positive_float,
        metavar="S",
        help="when the output is not a terminal, also print the table (or a JSON line) every S seconds "
        "(default: only at the end)",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the final counts, rates and last values as JSON instead of the table",
    )
    add_profile_argument(p, with_filter=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.app.bus_profile import CANOPEN_TIME_EPOCH, profile_for
    from hil.app.monitor import render_table, run_monitor, snapshot_dict  # in-function: numba

    config = bus_config_from_args(args)
    live = sys.stdout.isatty() and not args.json
    redraw = Redraw(sys.stdout) if live else None

    def show(snap: MonitorSnapshot, formats: dict[str, tuple[SignalFormat, ...]], bus: str) -> None:
        if redraw is not None:
            redraw(render_table(snap, formats, bus))
        elif args.json:
            print(jsonout.dumps(snapshot_dict(snap, formats, bus), indent=None), flush=True)
        else:
            print(render_table(snap, formats, bus) + "\n", flush=True)

    every_s = REDRAW_S if live else args.interval
    # No filter here to give an epoch: a CANopen TIME clock is shown as seconds since its own.
    profile = profile_for(args.profile, epoch_utc=CANOPEN_TIME_EPOCH, say=say)
    result = run_monitor(
        config,
        duration_s=args.duration,
        every_s=every_s,
        on_snapshot=show if every_s else None,
        say=say,
        profile=profile,
    )
    if result.stopped_by:
        say(f"stopped by {result.stopped_by}")
    if args.json:
        final = snapshot_dict(result.snapshot, result.formats, result.bus)
        print(jsonout.dumps(final, indent=None if args.interval else 2))
    elif redraw is not None:
        redraw(render_table(result.snapshot, result.formats, result.bus))  # the last view stays
    else:
        print(render_table(result.snapshot, result.formats, result.bus))
    return 0


class Redraw:
    """Writes a block of text over the one it wrote last (ANSI cursor-up and erase), each
    line cut to the terminal's width so that none wraps."""

    def __init__(self, out: IO[str]) -> None:
        self.out = out
        self.lines = 0

    def __call__(self, text: str) -> None:
        width = shutil.get_terminal_size().columns
        lines = [line[:width] for line in text.splitlines()]
        up = f"\x1b[{self.lines}A\r" if self.lines else ""
        self.out.write(up + "".join(f"{line}\x1b[K\n" for line in lines) + "\x1b[J")
        self.out.flush()
        self.lines = len(lines)


def say(text: str) -> None:
    print(f"hil monitor: {text}", file=sys.stderr)
