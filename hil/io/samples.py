"""Tables of recorded sensor samples (a lab's or a flight's) turned into ICD frames.

One table or several (one per board, say), each a CSV with a header line and a time
column; columns in any order, more columns allowed and ignored:

====================  ==========  ======================================================
column                unit        meaning
====================  ==========  ======================================================
``t_s``               s           time of the row's samples (a float), or
``t_us``              µs          the same as an integer count of microseconds
``gyro_x_rad_s``      rad/s       raw gyro output, gyro board axes (``_y_``, ``_z_`` alike)
``mag_x_ut``          µT          raw magnetometer output, its board's axes (``_y_``, ``_z_``)
``temp_gyro_degc``    °C          the gyro board's temperature (its GYRO_HK)
``temp_mag_degc``     °C          the magnetometer board's temperature (its MAG_HK)
``temp_degc``         °C          both boards' temperature, instead of the two above
====================  ==========  ======================================================

Every table has exactly one time column, ``t_s`` or ``t_us``, non-negative and finite;
the tables share one clock. A row may carry a gyro sample, a magnetometer sample, a
temperature, any of them together or none (its other cells empty): the boards need not
sample at the same instants. A sample has its three axes or none. Each column is in one
table only, so a gyro table and a magnetometer table (``gyro.csv mag.csv``) are merged by
time. Each board's samples, and each temperature, strictly increase in time.

Each sample becomes a GYRO_RATE or MAG_FIELD frame stamped ``base + t``. Each board's
housekeeping frame (GYRO_HK, MAG_HK) goes out with the board's first sample of each whole
second, as the ICD's 1 Hz frames would, carrying its latest temperature at or before that
instant (none before the board's first temperature). OBC_TIME (mission time ``t``) goes out
with the first sample of either board in each whole second, unless the capture is to be a
bench's bus, which has none. Values are checked against the ICD's ranges, so a table in
deg/s, nT or gauss is caught rather than converted into nonsense.
"""

from __future__ import annotations

import contextlib
import csv
import heapq
import math
import re
from array import array
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import can
import numpy as np

from hil.errors import HilError
from hil.icd.codec import Codec
from hil.icd.records import MAX_MISSION_S, GyroHk, GyroRate, MagField, MagHk, ObcTime
from hil.io.bus import SafeWriter, check_record_path
from hil.io.textio import bounded_lines, open_input

TIME_COLUMNS = {"t_s": 1.0, "t_us": 1e-6}  # name: seconds per unit
# The series a table can carry: its columns and its name in messages.
SERIES = {
    "gyro": (("gyro_x_rad_s", "gyro_y_rad_s", "gyro_z_rad_s"), "gyro"),
    "mag": (("mag_x_ut", "mag_y_ut", "mag_z_ut"), "magnetometer"),
    "temp_gyro": (("temp_gyro_degc",), "gyro temperature"),
    "temp_mag": (("temp_mag_degc",), "magnetometer temperature"),
}
BOTH_TEMPS = "temp_degc"  # one column for temp_gyro and temp_mag alike
# The ICD's ranges (dbc/adcs.dbc), with the likely mistake when a value lies outside.
LIMITS = {
    "gyro": (2.0, "rad/s", "degrees per second?"),
    "mag": (163.84, "µT", "nT or gauss?"),
    "temp": (150.0, "°C", "kelvin?"),
}
MAX_ROWS = 50_000_000  # a bound on what one file may ask of memory
_INTEGER = re.compile(r"[+-]?[0-9]+")


@dataclass(frozen=True)
class Series:
    """One board's samples or temperatures: ``t_s`` (n,) seconds, strictly increasing, and
    ``values`` (n, k): k = 3 axes of a sensor, or 1 temperature in °C."""

    t_s: np.ndarray
    values: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True)
class Samples:
    """What the tables hold: ``gyro`` (rad/s, gyro axes), ``mag`` (µT, its board's axes),
    and each board's temperature."""

    gyro: Series
    mag: Series
    temp_gyro: Series
    temp_mag: Series


@dataclass
class _Table:
    """One table's header, read: its time column and which of its columns feed which series."""

    path: Path
    file: IO[str]
    rows: Iterator[tuple[int, list[str]]]  # (line number, cells)
    header: list[str]
    time_name: str
    time_index: int
    series: dict[str, tuple[int, ...]]  # series name: column indices


def read_samples(paths: str | Path | Sequence[str | Path]) -> Samples:
    """The samples of one table or several merged; any problem is one error naming the
    file and the line."""
    paths = [Path(paths)] if isinstance(paths, str | Path) else [Path(p) for p in paths]
    with contextlib.ExitStack() as stack:
        tables = [_open_table(p, stack) for p in paths]
        _check_columns(tables)
        read: dict[str, Series] = {}
        for table in tables:
            read |= _read_rows(table)
    for name, (_, label) in SERIES.items():
        if not len(read[name]):
            where = ", ".join(str(t.path) for t in tables if name in t.series)
            raise HilError(f"{where}: no {label} values")
    return Samples(read["gyro"], read["mag"], read["temp_gyro"], read["temp_mag"])


def _open_table(path: Path, stack: contextlib.ExitStack) -> _Table:
    f = stack.enter_context(open_input(path, "table of samples"))
    rows = _csv_rows(path, bounded_lines(f, path))
    header = [h.strip() for h in next(rows, (1, []))[1]]
    where = f"{path}, line 1"
    ours = [*TIME_COLUMNS, BOTH_TEMPS, *(c for cols, _ in SERIES.values() for c in cols)]
    for name in ours:
        if header.count(name) > 1:
            raise HilError(f"{where}: column {name!r} twice")
    times = [c for c in TIME_COLUMNS if c in header]
    if len(times) != 1:
        problem = "both t_s and t_us" if times else "no time column"
        raise HilError(f"{where}: {problem} (give t_s in seconds or t_us in integer microseconds)")
    series: dict[str, tuple[int, ...]] = {}
    for name, (columns, _) in SERIES.items():
        present = [c for c in columns if c in header]
        if present and len(present) < len(columns):
            absent = next(c for c in columns if c not in header)
            raise HilError(
                f"{where}: no column {absent!r} beside {present[0]!r} (a sensor's three axes come together)"
            )
        if present:
            series[name] = tuple(header.index(c) for c in columns)
    if BOTH_TEMPS in header:
        for name in ("temp_gyro", "temp_mag"):
            if name in series:
                raise HilError(
                    f"{where}: both {BOTH_TEMPS} and {SERIES[name][0][0]} (give one temperature per board)"
                )
            series[name] = (header.index(BOTH_TEMPS),)
    if not series:
        raise HilError(
            f"{where}: none of the columns gyro_{{x,y,z}}_rad_s, mag_{{x,y,z}}_ut, temp_gyro_degc, "
            f"temp_mag_degc, {BOTH_TEMPS}"
        )
    time_name = times[0]
    return _Table(path, f, rows, header, time_name, header.index(time_name), series)


def _csv_rows(path: Path, lines: Iterator[str]) -> Iterator[tuple[int, list[str]]]:
    """Each line's number and its cells, a line parsed on its own: a quote is closed on its
    line (csv's own reader would take the rest of the file as one cell, and its line numbers
    would drift)."""
    for number, line in enumerate(lines, start=1):
        try:
            yield number, next(csv.reader((line,), strict=True), [])
        except csv.Error as exc:
            problem = "a quote not closed on its line" if "end of data" in str(exc) else f"not CSV ({exc})"
            raise HilError(f"{path}, line {number}: {problem}") from None


def _check_columns(tables: list[_Table]) -> None:
    """Each series in exactly one table."""
    for name, (columns, label) in SERIES.items():
        having = [t for t in tables if name in t.series]
        if len(having) > 1:
            raise HilError(f"{having[0].path}, {having[1].path}: both have {label} columns (give each once)")
        if not having:
            if len(tables) == 1:
                where = f"{tables[0].path}, line 1"
            else:
                where = ", ".join(str(t.path) for t in tables)
            also = f" or {BOTH_TEMPS}" if name.startswith("temp") else ""
            raise HilError(f"{where}: no column {columns[0]!r}{also} (the {label})")


def _read_rows(table: _Table) -> dict[str, Series]:
    path, header, scale = table.path, table.header, TIME_COLUMNS[table.time_name]
    t_col = {name: array("d") for name in table.series}  # 8 bytes a value: the file's size at most
    v_col = {name: array("d") for name in table.series}
    last: dict[str, tuple[float, str, int]] = {}  # series: (t, its text, its line)
    n_rows = 0
    for line, row in table.rows:
        if not row or all(not cell.strip() for cell in row):
            continue
        if len(row) < len(header):
            raise HilError(f"{path}, line {line}: {len(row)} fields, the header has {len(header)}")
        t: float | None = None
        t_text = row[table.time_index].strip()
        for name, index in table.series.items():
            cells = [row[i].strip() for i in index]
            if not any(cells):
                continue
            if not all(cells):
                empty = next(header[i] for i, cell in zip(index, cells, strict=True) if not cell)
                full = next(header[i] for i, cell in zip(index, cells, strict=True) if cell)
                raise HilError(
                    f"{path}, line {line}: {empty} is empty but {full} is not "
                    "(a sample has all three axes or none)"
                )
            if t is None:
                if n_rows >= MAX_ROWS:
                    raise HilError(f"{path}, line {line}: more than {MAX_ROWS:,} rows")
                n_rows += 1
                t = _time(path, line, table.time_name, t_text, scale)
            if name in last and t <= last[name][0]:
                _, before, before_line = last[name]
                raise HilError(
                    f"{path}, line {line}: {table.time_name} {t_text} is not after the previous "
                    f"{SERIES[name][1]} value's {before} (line {before_line}); time must increase"
                )
            last[name] = (t, t_text, line)
            t_col[name].append(t)
            columns = [header[i] for i in index]
            v_col[name].extend(_values(path, line, name, columns, cells))
    out = {}
    for name in table.series:
        t_s = np.frombuffer(t_col[name], dtype=float)
        width = len(table.series[name])
        out[name] = Series(t_s, np.frombuffer(v_col[name], dtype=float).reshape(len(t_s), width))
    return out


def _time(path: Path, line: int, name: str, text: str, scale: float) -> float:
    if not text:
        raise HilError(f"{path}, line {line}: no {name} for the row's values")
    shown = text if len(text) <= 40 else text[:39] + "…"  # a cell of a thousand digits stays one line
    if name == "t_us" and not _INTEGER.fullmatch(text):
        raise HilError(f"{path}, line {line}: t_us = {shown!r} is not an integer count of microseconds")
    try:
        t = (int(text) if name == "t_us" else float(text)) * scale
    except ValueError:
        raise HilError(f"{path}, line {line}: {name} = {shown!r} is not a number") from None
    except OverflowError:  # an integer too large for a float
        t = MAX_MISSION_S + 1.0
    if not math.isfinite(t) or t < 0:
        raise HilError(f"{path}, line {line}: {name} = {shown} (times are finite and not negative)")
    if t > MAX_MISSION_S:
        raise HilError(
            f"{path}, line {line}: {name} = {shown} is beyond OBC_TIME's range ({MAX_MISSION_S:.0f} s, 8.9 years)"
        )
    return t


def _values(path: Path, line: int, name: str, columns: list[str], cells: list[str]) -> list[float]:
    limit, unit, hint = LIMITS["temp" if name.startswith("temp") else name]
    values = []
    for column, cell in zip(columns, cells, strict=True):
        try:
            value = float(cell)
        except ValueError:
            raise HilError(f"{path}, line {line}: {column} = {cell!r} is not a number") from None
        if not math.isfinite(value) or abs(value) > limit:
            raise HilError(
                f"{path}, line {line}: {column} = {value:g} is outside ±{limit:g} {unit}, the ICD's "
                f"range ({hint})"
            )
        values.append(value)
    return values


def _check_profile_ranges(samples: Samples, codec: Codec) -> None:
    """A profile's readings narrower than the ICD's (a vendor's ±65 deg/s gyro): a sample
    beyond them is refused, not clamped into the frame."""
    for rtype, series, name in ((GyroRate, samples.gyro, "gyro"), (MagField, samples.mag, "mag")):
        limit, unit, _ = LIMITS[name]
        rail = codec.saturation(rtype)
        if rail < 0.999 * limit and len(series.values) and np.abs(series.values).max() > rail:
            worst = float(np.abs(series.values).max())
            raise HilError(
                f"a {name} sample of {worst:g} {unit} is beyond ±{rail:g} {unit}, the range of "
                f"{codec.message_of(rtype).name} in the profile {codec.name}"
            )


def _first_of_second(t_s: np.ndarray) -> np.ndarray:
    """Where each whole second's first instant is (``t_s`` increasing)."""
    if not len(t_s):
        return np.zeros(0, dtype=bool)
    return np.concatenate(([True], np.floor(t_s[1:]) > np.floor(t_s[:-1])))


def samples_to_capture(
    samples: Samples,
    out: str | Path,
    codec: Codec,
    timestamp_base_s: float = 0.0,
    obc_time: bool = True,
) -> int:
    """Write the frames of the samples to a python-can capture (OBC_TIME among them unless
    not ``obc_time``); returns the frame count."""
    out = check_record_path(out)
    _check_profile_ranges(samples, codec)
    streams: list[tuple[type, np.ndarray, np.ndarray]] = []  # per instant, an emulator's order
    if obc_time:
        t_any = np.union1d(samples.gyro.t_s, samples.mag.t_s)
        t_obc = t_any[_first_of_second(t_any)]
        streams.append((ObcTime, t_obc, t_obc[:, None]))
    streams += [
        (GyroRate, samples.gyro.t_s, samples.gyro.values),
        (MagField, samples.mag.t_s, samples.mag.values),
    ]
    for rtype, board, temps in (
        (GyroHk, samples.gyro, samples.temp_gyro),
        (MagHk, samples.mag, samples.temp_mag),
    ):
        t_hk = board.t_s[_first_of_second(board.t_s)]
        latest = np.searchsorted(temps.t_s, t_hk, side="right") - 1  # the last one at or before
        t_hk, temp_degc = t_hk[latest >= 0], temps.values[latest[latest >= 0], 0]
        streams.append((rtype, t_hk, np.stack((temp_degc, np.zeros_like(temp_degc)), axis=1)))
    # A record riding in another's frames (a profile's message of two) is encoded first.
    encoding = sorted(enumerate(streams), key=lambda s: not codec.rides(s[1][0]))
    encoded = {
        order: codec.encode_many(rtype, np.round(timestamp_base_s + t_s, 6), values, 0)[0]
        for order, (rtype, t_s, values) in encoding
    }
    frames = heapq.merge(*(_tagged(encoded[order], order) for order in range(len(streams))))
    try:
        writer = SafeWriter(out, staged=True)
    except (OSError, ValueError, NotImplementedError) as exc:
        raise HilError(f"{out}: cannot write capture ({getattr(exc, 'strerror', None) or exc})") from None
    n = 0
    with writer:
        for *_, msg in frames:
            writer.on_message_received(msg)
            n += 1
    return n


def _tagged(msgs: list[can.Message], order: int) -> Iterator[tuple[float, int, int, can.Message]]:
    """Frames sortable across kinds: by time, then the kind's place in an instant's order."""
    for k, msg in enumerate(msgs):
        yield msg.timestamp, order, k, msg
