"""The ``hil`` command line: one module per subcommand, each registering itself.

``main(argv)`` is what the console script calls and what tests call directly.
A user's mistake (a bad file, a bus that will not open) is one line on stderr
and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import functools
import signal
import sys
from collections.abc import Sequence
from importlib import metadata

from hil.cli import accuracy, bench, convert, demo, emulate, estimate, faults, monitor, replay, tune
from hil.cli import filter as filter_cmd
from hil.cli.common import HelpFormatter, OneLineParser, SubcommandParser
from hil.errors import HilError
from hil.io.folders import restrict_umask

EXIT_STATUSES = """exit status (the first that applies; docs/cli.md, exit statuses):
  130  interrupted by Ctrl-C (143: by SIGTERM): files closed, the summary says interrupted
  2    a mistake in what was given (an option, a file, a bus that will not open) or a write
       error; or a run that estimates gave no estimate at all
  1    the run finished but failed what it is for: a verdict of FAILED (the summary says
       why), the demo's frames lost or refused that no fault asked for
  0    done: a verdict of HEALTHY, or SUSPECT (said on stderr)"""

SUBCOMMANDS = (demo, emulate, estimate, monitor, replay, tune, convert, filter_cmd, accuracy, faults, bench)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="hil",
        description="Hardware-in-the-loop CAN telemetry for nanosatellite attitude determination.",
        epilog=EXIT_STATUSES,
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=version())
    sub = parser.add_subparsers(
        dest="command",
        required=True,
        metavar="COMMAND",
        parser_class=functools.partial(SubcommandParser, formatter_class=HelpFormatter, epilog=EXIT_STATUSES),
    )
    for module in SUBCOMMANDS:
        module.add_subparser(sub)
    return parser


def subcommand_parser(parser: argparse.ArgumentParser, name: str) -> argparse.ArgumentParser:
    """The parser of subcommand ``name``."""
    (action,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices[name]  # type: ignore[no-any-return]


def version() -> str:
    """This package's version and its bus libraries', from their metadata (nothing imported)."""
    parts = [f"hil {metadata.version('cubesat-hil')}"]
    for dist in ("python-can", "cantools", "numba"):
        try:
            parts.append(f"{dist} {metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            parts.append(f"{dist} missing")
    return parts[0] + " (" + ", ".join(parts[1:]) + ")"


def main(argv: Sequence[str] | None = None) -> int:
    restrict_umask()  # outputs never group- or world-writable (docs/reliability.md, files)
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:  # said by the subcommand's parser, which knows its own options
        subcommand_parser(parser, args.command).error(f"unrecognized arguments: {' '.join(unknown)}")
    name = f"hil {args.command}" + (f" {args.action}" if getattr(args, "action", None) else "")
    try:
        return int(args.func(args) or 0)
    except HilError as exc:  # a file's problems all at once: a line each
        for line in str(exc).splitlines() or [""]:
            print(f"{name}: error: {line}", file=sys.stderr)
        return 2
    except OSError as exc:  # a full disk, a folder gone: the file and the reason, not a traceback
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"{name}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # Ctrl-C, or hil.app.shutdown.Interrupted naming its signal
        signal_name = getattr(exc, "signal_name", "SIGINT")
        print(f"{name}: interrupted by {signal_name}", file=sys.stderr)
        return 128 + signal.Signals[signal_name].value  # as a shell says it: 130, 143


if __name__ == "__main__":
    sys.exit(main())
