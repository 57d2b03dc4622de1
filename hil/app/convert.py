"""Recorded sensor samples into a capture of ICD frames (``hil convert``).

The table's columns and units are in :mod:`hil.io.samples`; the capture goes straight
into ``hil replay`` and ``hil tune``.
"""

from __future__ import annotations

from pathlib import Path

from hil.icd.codec import Codec
from hil.io.samples import read_samples, samples_to_capture


def convert_samples(samples_csv: Path, capture: Path, base_time_s: float = 0.0) -> tuple[int, int]:
    """Write the samples of ``samples_csv`` to ``capture`` as frames stamped ``base_time_s`` +
    t_s; returns (samples read, frames written)."""
    samples = read_samples(samples_csv)
    frames = samples_to_capture(samples, capture, Codec.load(), base_time_s)
    return len(samples["t_s"]), frames
