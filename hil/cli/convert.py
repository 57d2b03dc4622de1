"""``hil convert SAMPLES.csv -o CAPTURE``: recorded sensor samples into a capture of ICD frames.

The table's columns and units are in ``hil/samples.py`` (and the README); the capture
goes straight into ``hil replay`` and ``hil tune``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from hil.icd.codec import Codec


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "convert", help="a CSV of sensor samples into a capture of ICD frames", description=__doc__
    )
    p.add_argument("samples", type=Path, help="CSV: t_s, gyro_{x,y,z}_rad_s, mag_{x,y,z}_ut, temp_degc")
    p.add_argument(
        "-o", "--out", type=Path, required=True, help="capture to write: .log, .blf, .asc, .csv, .trc"
    )
    p.add_argument("--base-time", type=float, default=0.0, metavar="S",
                   help="frame timestamps are S + t_s (default 0)")  # fmt: skip
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hil.io.samples import read_samples, samples_to_capture

    samples = read_samples(args.samples)
    n = samples_to_capture(samples, args.out, Codec.load(), args.base_time)
    print(f"hil convert: {len(samples['t_s'])} samples -> {n} frames in {args.out}")
    return 0
