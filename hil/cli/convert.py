"""``hil convert SAMPLES.csv -o CAPTURE``: recorded sensor samples into a capture of ICD frames.

The table's columns and units are in ``hil/io/samples.py`` (and the README); the capture
goes straight into ``hil replay`` and ``hil tune``.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "convert", help="a CSV of sensor samples into a capture of ICD frames", description=__doc__
    )
    p.add_argument("samples", type=Path, help="CSV: t_s, gyro_{x,y,z}_rad_s, mag_{x,y,z}_ut, temp_degc")
    p.add_argument(
        "-o", "--out", type=Path, required=True, help="capture to write: .log, .blf, .asc, .csv, .trc"
    )
    p.add_argument(
        "--base-time", type=float, default=0.0, metavar="S", help="frame timestamps are S + t_s (default 0)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.app.convert import convert_samples  # in-function, for start-up time: the codec imports numba

    samples, frames = convert_samples(args.samples, args.out, args.base_time)
    print(f"hil convert: {samples} samples -> {frames} frames in {args.out}")
    return 0
