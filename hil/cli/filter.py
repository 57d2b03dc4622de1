"""``hil filter new CALIBRATION -o FILTER``: a filter file from a board-calibration file.

The calibration (JSON or TOML: A, M, x0, alpha_per_degC, T_ref_C, sg, sm, the inertia I,
the orbit as a TLE and epoch or Kepler elements; docs/filters.md has every key) becomes the
filter's model; the states, noise, start and service come from ``--base`` (filters/flight.toml:
the gyro's residual bias and the hard iron estimated). ``--from-capture`` takes the boards'
sample rates from a capture's frames. The file written is commented, and loads: every
problem of the calibration is said at once, a line each, and then nothing is written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.cli.common import add_profile_argument
from hil.resources import FLIGHT_FILTER

STATES = ("gyro_bias", "mag_offset")


def states_list(text: str) -> tuple[str, ...]:
    """``--states``: a comma-separated list of STATES, or ``none`` (the study's six)."""
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    if names == ("none",):
        return ()
    wrong = [n for n in names if n not in STATES]
    if wrong or not names:
        raise argparse.ArgumentTypeError(
            f"{wrong[0] if wrong else text!r}: expected none or a comma-separated list of {', '.join(STATES)}"
        )
    return tuple(s for s in STATES if s in names)


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("filter", help="write a filter file for your boards", description=__doc__)
    inner = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    new = inner.add_parser(
        "new",
        help="a filter file from a board-calibration file",
        description=__doc__,
        formatter_class=p.formatter_class,
    )
    new.add_argument(
        "calibration", type=Path, metavar="CALIBRATION", help="the boards' calibration, .json or .toml"
    )
    new.add_argument("-o", "--out", type=Path, required=True, metavar="FILE", help="the filter file to write")
    new.add_argument(
        "--states",
        type=states_list,
        default=STATES,
        metavar="LIST",
        help="the states beside attitude and rate: gyro_bias, mag_offset, both (the default) or none",
    )
    new.add_argument(
        "--base",
        type=Path,
        default=FLIGHT_FILTER,
        metavar="FILTER",
        help="the filter file whose noise, start and service settings to take (default: filters/flight.toml)",
    )
    new.add_argument(
        "--from-capture",
        type=Path,
        metavar="CAPTURE",
        help="take the gyro's and magnetometer's sample rates from this capture's frames",
    )
    add_profile_argument(new, with_filter=False)
    new.add_argument("--force", action="store_true", help="replace FILE if it exists")
    new.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.app.filter_new import new_filter  # in-function: the codec imports numba
    from hil.icd.profile import load_profile

    profile = load_profile(args.profile) if args.from_capture is not None or args.profile else None
    done = new_filter(
        args.calibration,
        args.out,
        states=args.states,
        base=args.base,
        capture=args.from_capture,
        profile=profile,
        profile_path=args.profile,
        force=args.force,
    )
    if done.ignored:
        print(
            f"hil filter new: not used from {args.calibration.name}: {', '.join(done.ignored)}",
            file=sys.stderr,
        )
    rates = "".join(f", {board} {hz:g} Hz" for board, hz in done.rates_hz.items())
    states = ", ".join(args.states) or "none"
    print(f"hil filter new: {args.out} written (extra states: {states}{rates})")
    return 0
