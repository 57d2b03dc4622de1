"""A table of recorded sensor samples (a lab's or a flight's) turned into ICD frames.

The CSV has a header line and one row per sample instant, in these columns (any order,
more columns allowed and ignored):

=================  ==========  ==========================================================
column             unit        meaning
=================  ==========  ==========================================================
``t_s``            s           mission time of the sample, strictly increasing
``gyro_x_rad_s``   rad/s       raw gyro output, gyro board axes (``_y_``, ``_z_`` alike)
``mag_x_ut``       µT          raw magnetometer output, its board's axes (``_y_``, ``_z_``)
``temp_degc``      °C          board temperature (both boards' housekeeping)
=================  ==========  ==========================================================

Each row becomes a GYRO_RATE and a MAG_FIELD frame stamped ``base + t``; GYRO_HK,
MAG_HK and OBC_TIME go out at the first row of each whole second, as the ICD's 1 Hz
frames would. Values are checked against the ICD's ranges, so a table in deg/s, nT or
gauss is caught rather than converted into nonsense.
"""

from __future__ import annotations

import csv
import math
from array import array
from pathlib import Path

import numpy as np

from hil.errors import HilError
from hil.icd.codec import Codec
from hil.icd.records import GyroHk, GyroRate, MagField, MagHk, ObcTime
from hil.io.bus import SafeWriter, check_record_path
from hil.io.textio import bounded_lines

COLUMNS = (
    "t_s",
    "gyro_x_rad_s",
    "gyro_y_rad_s",
    "gyro_z_rad_s",
    "mag_x_ut",
    "mag_y_ut",
    "mag_z_ut",
    "temp_degc",
)
# The ICD's ranges (dbc/adcs.dbc), with the likely mistake when a value lies outside.
LIMITS = {
    "gyro": (2.0, "rad/s", "degrees per second?"),
    "mag": (163.84, "µT", "nT or gauss?"),
    "temp_degc": (150.0, "°C", "kelvin?"),
}
MAX_ROWS = 50_000_000  # a bound on what one file may ask of memory


def read_samples(path: str | Path) -> dict[str, np.ndarray]:
    """The table's columns as arrays; any problem is one error naming the file and the line."""
    path = Path(path)
    try:
        f = open(path, newline="", encoding="utf-8")  # noqa: SIM115
    except OSError as exc:
        raise HilError(f"{path}: cannot read ({exc.strerror})") from None
    with f:
        reader = csv.reader(bounded_lines(f, path))
        header = [h.strip() for h in next(reader, [])]
        missing = [c for c in COLUMNS if c not in header]
        if missing:
            raise HilError(f"{path}, line 1: no column {missing[0]!r} (expected {', '.join(COLUMNS)})")
        index = [header.index(c) for c in COLUMNS]
        rows = array("d")  # 8 bytes a value: never more memory than the file's own size
        n_rows = 0
        last_t = -math.inf
        for line, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            if n_rows >= MAX_ROWS:
                raise HilError(f"{path}, line {line}: more than {MAX_ROWS:,} rows")
            try:
                values = [float(row[i]) for i in index]
            except IndexError:
                raise HilError(
                    f"{path}, line {line}: {len(row)} fields, the header has {len(header)}"
                ) from None
            except ValueError as exc:
                raise HilError(f"{path}, line {line}: not a number ({exc})") from None
            _check(path, line, values, last_t)
            last_t = values[0]
            rows.extend(values)
            n_rows += 1
    if not n_rows:
        raise HilError(f"{path}: no sample rows after the header")
    data = np.frombuffer(rows, dtype=float).reshape(n_rows, len(COLUMNS))
    return {c: data[:, i] for i, c in enumerate(COLUMNS)}


def _check(path: Path, line: int, values: list[float], last_t: float) -> None:
    t = values[0]
    if not math.isfinite(t):
        raise HilError(f"{path}, line {line}: t_s is {t}")
    if t <= last_t:
        raise HilError(
            f"{path}, line {line}: t_s {t:g} is not after the previous row's {last_t:g} (time must increase)"
        )
    for name, value in zip(COLUMNS[1:], values[1:], strict=True):
        limit, unit, hint = LIMITS["temp_degc" if name == "temp_degc" else name.split("_")[0]]
        if not math.isfinite(value) or abs(value) > limit:
            raise HilError(
                f"{path}, line {line}: {name} = {value:g} is outside ±{limit:g} {unit}, the ICD's "
                f"range ({hint})"
            )


def samples_to_capture(
    samples: dict[str, np.ndarray], out: str | Path, codec: Codec, timestamp_base_s: float = 0.0
) -> int:
    """Write the frames of a sample table to a python-can capture; returns the frame count."""
    out = check_record_path(out)
    t = samples["t_s"]
    stamps = np.round(timestamp_base_s + t, 6)
    first_of_second = np.concatenate(([True], np.floor(t[1:]) > np.floor(t[:-1])))
    hk_stamps, hk_t = stamps[first_of_second], t[first_of_second]
    temps = samples["temp_degc"][first_of_second]
    gyro = np.stack([samples[f"gyro_{a}_rad_s"] for a in "xyz"], axis=1)
    mag = np.stack([samples[f"mag_{a}_ut"] for a in "xyz"], axis=1)
    # Per instant, the order an emulator sends in: OBC_TIME, the readings, then housekeeping.
    frames = []
    for order, (rtype, st, values) in enumerate(
        (
            (ObcTime, hk_stamps, hk_t[:, None]),
            (GyroRate, stamps, gyro),
            (MagField, stamps, mag),
            (GyroHk, hk_stamps, np.stack((temps, np.zeros_like(temps)), 1)),
            (MagHk, hk_stamps, np.stack((temps, np.zeros_like(temps)), 1)),
        )
    ):
        msgs, _ = codec.encode_many(rtype, st, values, 0)
        frames += [(m.timestamp, order, k, m) for k, m in enumerate(msgs)]
    frames.sort(key=lambda f: (f[0], f[1], f[2]))
    try:
        writer = SafeWriter(out)
    except (OSError, ValueError) as exc:
        raise HilError(f"{out}: cannot write capture ({getattr(exc, 'strerror', None) or exc})") from None
    with writer:
        for *_, msg in frames:
            writer.on_message_received(msg)
    return len(frames)
