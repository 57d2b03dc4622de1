"""``hil filter new``: a filter file from a board-calibration file, its rates from a capture
if asked, checked by the filter loader before it is written (a file it writes always loads)."""

from __future__ import annotations

import os
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.config.calibration import STATES, calibration_sections, filter_document, read_calibration
from hil.config.filter import FilterConfig, filter_from_dict
from hil.config.filter_text import filter_text
from hil.config.schema import read_toml
from hil.errors import HilError
from hil.icd.profile import BusProfile
from hil.icd.receiver import Receiver
from hil.icd.records import Kind
from hil.io.capture import read_blocks
from hil.io.folders import check_output_path, refuse_overwriting_inputs, write_output
from hil.resources import FLIGHT_FILTER

BOARDS = {"gyro": Kind.GYRO_RATE, "mag": Kind.MAG_FIELD}
MIN_SAMPLES = 10  # a rate from fewer intervals than this is a guess


@dataclass(frozen=True)
class NewFilter:
    path: Path | None  # None: not written (the document only)
    config: FilterConfig
    text: str
    ignored: tuple[str, ...]  # the calibration's keys no filter uses
    rates_hz: dict[str, float]  # from the capture, if one was given


def rates_from_stamps(stamps_s: np.ndarray) -> float:
    """A board's sample rate from its readings' stamps: the median interval's (a lost frame
    or a late one moves the mean, not the median), to 0.01 Hz."""
    dt = np.diff(np.sort(stamps_s))
    dt = dt[dt > 0]
    return float(np.round(1.0 / np.median(dt), 2)) if len(dt) >= MIN_SAMPLES else float("nan")


def capture_rates_hz(capture: Path, profile: BusProfile) -> dict[str, float]:
    """The gyro's and the magnetometer's sample rates in a capture, decoded by ``profile``."""
    rx = Receiver(profile.codec)
    stamps: dict[str, list[np.ndarray]] = {board: [] for board in BOARDS}
    for block in read_blocks(capture):
        dec = rx.accept_block(block)
        for board, kind in BOARDS.items():
            stamps[board].append(dec.timestamp_s[dec.kind == int(kind)])
    rates = {board: rates_from_stamps(np.concatenate(s)) for board, s in stamps.items()}
    missing = [board for board, hz in rates.items() if not np.isfinite(hz)]
    if missing:
        raise HilError(
            f"{capture}: fewer than {MIN_SAMPLES + 1} {' or '.join(missing)} readings that the bus profile "
            f"{profile.path.name} decodes: no rate to take (is it the boards' profile?)"
        )
    return rates


def new_filter(
    calibration: Path,
    out: Path | None,
    *,
    states: Sequence[str] = STATES,
    base: Path = FLIGHT_FILTER,
    capture: Path | None = None,
    profile: BusProfile | None = None,
    profile_path: Path | None = None,
    force: bool = False,
) -> NewFilter:
    """The filter file of ``calibration`` with ``states`` and ``base``'s tuning, written to
    ``out`` (never over an input; over an earlier file only with ``force``). ``capture``: take
    the boards' rates from its frames, read with ``profile``; ``profile_path`` goes in as the
    file's ``[service] profile``."""
    if out is not None:
        refuse_overwriting_inputs([out], [calibration, base, capture, profile_path])
        if check_output_path(out) and not force:
            raise HilError(f"{out}: exists; choose another name, or --force to replace it")
    sections, ignored = calibration_sections(read_calibration(calibration), str(calibration))
    rates = capture_rates_hz(capture, profile) if capture is not None and profile is not None else {}
    doc = filter_document(sections, read_toml(base), tuple(states), rates)
    folder = (out.parent if out is not None else Path.cwd()).resolve()
    if profile_path is not None:
        doc["service"]["profile"] = os.path.relpath(profile_path.resolve(), folder)
    header = [
        f"A filter for the boards of {calibration.name} (`hil filter new`; docs/filters.md has every key).",
        f"States: the study's six{''.join(f', {s}' for s in states)}; noise, start and service: {base.name}'s.",
    ]
    if rates:
        header.append(f"Rates from {capture.name if capture else ''}'s frames: " + ", ".join(
            f"{board} {hz:g} Hz" for board, hz in rates.items()))  # fmt: skip
    if ignored:
        header.append("Not used from the calibration file: " + ", ".join(ignored) + ".")
    text = filter_text(doc, "\n".join(header))
    where = str(out) if out is not None else str(calibration)
    config = filter_from_dict(
        tomllib.loads(text), where, folder
    )  # what it writes loads, or nothing is written
    if out is not None:
        write_output(out, text)
    return NewFilter(out, config, text, tuple(ignored), rates)
