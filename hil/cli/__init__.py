"""The ``hil`` command line: one module per subcommand, each registering itself.

``main(argv)`` is what the console script calls and what tests call directly.
A user's mistake (a bad file, a bus that will not open) is one line on stderr
and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hil.cli import accuracy, bench, convert, demo, emulate, estimate, faults, monitor, replay, tune
from hil.errors import HilError

SUBCOMMANDS = (demo, emulate, estimate, monitor, replay, tune, convert, accuracy, faults, bench)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil",
        description="Hardware-in-the-loop CAN telemetry for nanosatellite attitude determination.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in SUBCOMMANDS:
        module.add_subparser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except HilError as exc:
        print(f"hil {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a full disk, a folder gone: the file and the reason, not a traceback
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"hil {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"hil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
