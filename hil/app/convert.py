"""Recorded sensor samples into a capture of ICD frames (``hil convert``).

The tables' columns and units are in :mod:`hil.io.samples`; the capture goes straight
into ``hil replay`` and ``hil tune``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hil.icd.profile import BusProfile, icd_codec
from hil.io.folders import check_new_file, refuse_aliases
from hil.io.samples import read_samples, samples_to_capture


@dataclass(frozen=True)
class Conversion:
    gyro_samples: int
    mag_samples: int
    frames: int  # written to the capture, housekeeping and OBC_TIME included


def convert_samples(
    tables: Path | Sequence[Path],
    capture: Path,
    base_time_s: float = 0.0,
    obc_time: bool = True,
    profile: BusProfile | None = None,
    force: bool = False,
) -> Conversion:
    """Write the samples of ``tables`` (one, or several merged by time) to ``capture`` as
    frames stamped ``base_time_s`` + t, with OBC_TIME frames unless not ``obc_time``; a
    capture that is one of the tables (by any name) is refused before anything is read. The
    frames are the ICD's, or ``profile``'s (its messages, units, axes, counters and CRCs). An
    existing ``capture`` is replaced only with ``force``, and then only once it is complete."""
    refuse_aliases([capture], [tables] if isinstance(tables, Path) else tables)
    check_new_file(capture, force, "-o")
    samples = read_samples(tables)
    frames = samples_to_capture(
        samples, capture, icd_codec() if profile is None else profile.codec, base_time_s, obc_time
    )
    return Conversion(len(samples.gyro), len(samples.mag), frames)
