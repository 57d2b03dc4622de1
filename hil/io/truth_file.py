"""The truth file: a CSV (one row per truth sample, mission time in seconds) with a JSON
sidecar holding the constants (the boards' true calibration among them). It never goes
onto the sensor bus."""

from __future__ import annotations

import json
import re
import time
import warnings
from array import array
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from types import TracebackType
from typing import IO

import numpy as np

from hil.config.scenario import Scenario
from hil.errors import HilError, write_error
from hil.io.folders import open_output, write_output
from hil.io.textio import bounded_lines, open_input

TRUTH_COLUMNS = (
    "t_s",
    "q0",
    "q1",
    "q2",
    "q3",
    "omega_x_rad_s",
    "omega_y_rad_s",
    "omega_z_rad_s",
    "r_eci_x_m",
    "r_eci_y_m",
    "r_eci_z_m",
    "v_eci_x_m_s",
    "v_eci_y_m_s",
    "v_eci_z_m_s",
    "b_eci_x_t",
    "b_eci_y_t",
    "b_eci_z_t",
    "b_b_x_t",
    "b_b_y_t",
    "b_b_z_t",
    "temp_gyro_degc",
    "temp_mag_degc",
    "gyro_drift_x_rad_s",
    "gyro_drift_y_rad_s",
    "gyro_drift_z_rad_s",
    # The residuals the calibration misses (the scenario's [residuals], walk included): the
    # gyro bias b_g in the gyro's axes and the hard iron b_m in the magnetometer's. The drift
    # above includes b_g.
    "gyro_bias_x_rad_s",
    "gyro_bias_y_rad_s",
    "gyro_bias_z_rad_s",
    "mag_offset_x_ut",
    "mag_offset_y_ut",
    "mag_offset_z_ut",
)


def truth_paths(capture_path: str | Path) -> tuple[Path, Path]:
    """The truth CSV and its JSON sidecar beside a capture, named after the whole capture name
    (``run.log`` → ``run.log.truth.csv``): captures of one stem in two formats never share one."""
    p = Path(capture_path)
    return p.with_name(p.name + ".truth.csv"), p.with_name(p.name + ".truth.json")


def old_truth_path(capture_path: str | Path) -> Path:
    """Where a truth was written before it took the whole capture name: ``run.log`` →
    ``run.truth.csv``, shared by every capture named ``run.*``."""
    p = Path(capture_path)
    return p.with_name(p.stem + ".truth.csv")


def truth_beside(capture_path: str | Path) -> tuple[Path | None, str | None]:
    """The truth CSV beside a capture, if there, and a note when it was found by the old name
    (:func:`old_truth_path`): used only when no truth of the new name is there, and said,
    since it may be another capture's of the same stem."""
    new = truth_paths(capture_path)[0]
    if new.is_file():
        return new, None
    old = old_truth_path(capture_path)
    if not old.is_file():
        return None, None
    return old, (
        f"truth {old.name} found by its old name, which every capture named {old.name.removesuffix('.truth.csv')}.* "
        f"shared: if it is not {Path(capture_path).name}'s, the metrics are wrong (rename it {new.name}, "
        "or give --truth)"
    )


class TruthWriter:
    """Streams truth rows to CSV, flushed at least once a second so a crash loses little.

    A context manager: the file is flushed and closed on exit.
    """

    def __init__(self, csv_path: str | Path, meta: dict[str, object], flush_interval_s: float = 1.0):
        self.csv_path = Path(csv_path)
        self.json_path = self.csv_path.with_name(self.csv_path.name.removesuffix(".csv") + ".json")
        try:
            write_output(self.json_path, json.dumps(meta, indent=2) + "\n")
            self._file: IO[str] = open_output(self.csv_path, "w", encoding="utf-8", newline="\n")
        except OSError as exc:
            raise HilError(f"{self.csv_path}: cannot write the truth file ({exc.strerror})") from None
        self._file.write(",".join(TRUTH_COLUMNS) + "\n")
        self._row_format = ",".join(["%.12g"] * len(TRUTH_COLUMNS)) + "\n"
        self._flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.rows = 0

    def write_row(self, values: np.ndarray) -> None:
        """One row of :data:`TRUTH_COLUMNS` values."""
        try:
            self._file.write(self._row_format % tuple(values.tolist()))
            self.rows += 1
            now = time.monotonic()
            if now - self._last_flush >= self._flush_interval_s:
                self._file.flush()
                self._last_flush = now
        except OSError as exc:
            raise write_error(self.csv_path, exc) from None

    def close(self) -> None:
        """Flush and close the file; safe to call twice."""
        if not self._file.closed:
            try:
                self._file.close()  # flushed first; closed even when the flush fails
            except OSError as exc:
                raise write_error(self.csv_path, exc) from None

    def __enter__(self) -> TruthWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class TruthInMemory:
    """A :class:`TruthWriter` that keeps its rows in memory: the same ``write_row`` calls,
    :func:`read_truth`'s columns back."""

    def __init__(self) -> None:
        self._rows: list[np.ndarray] = []

    def write_row(self, values: np.ndarray) -> None:
        """One row of :data:`TRUTH_COLUMNS` values."""
        self._rows.append(np.array(values, dtype=float))

    def latest(self) -> dict[str, float]:
        """The last row, by column name."""
        return dict(zip(TRUTH_COLUMNS, self._rows[-1].tolist(), strict=True))

    def truth(self) -> dict[str, np.ndarray]:
        a = np.array(self._rows).reshape(-1, len(TRUTH_COLUMNS))
        return {name: a[:, i] for i, name in enumerate(TRUTH_COLUMNS)}


def truth_metadata(sc: Scenario) -> dict[str, object]:
    """The constants of a run: the scenario as loaded (with the boards' true errors)."""
    return {
        "format": "cubesat-hil truth 1",
        "columns": list(TRUTH_COLUMNS),
        "time": "t_s is mission time: seconds since the epoch of the orbital elements",
        "quaternion": "q0..q3: Hamilton, scalar first, orientation of the body frame in ORB",
        "scenario_source": sc.source,
        "scenario": {k: v for k, v in asdict(sc).items() if k != "source"},
    }


TRUTH_NEEDED = ("t_s", "q0", "q1", "q2", "q3", "omega_x_rad_s", "omega_y_rad_s", "omega_z_rad_s")
UNIT_TOLERANCE = 1e-3  # |q| − 1 allowed in a truth row: ours are written to 12 digits, others' may not be


def read_truth(csv_path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a truth CSV as arrays, keyed by their header's names, every one of
    :data:`TRUTH_NEEDED` among them.

    Streamed (the arrays are all it holds); a file cut short by a crash is read up to its
    last complete row. A truth is finite, in strictly increasing time and its quaternions
    unit: anything else is one error naming the line.
    """
    path = Path(csv_path)
    line_of = array("l")  # the file's line number of each row read
    with open_input(path, "truth file") as f:
        lines = bounded_lines(f, path)
        header = [name.strip() for name in next(lines, "").rstrip("\n").split(",")]
        _check_header(path, header)
        try:
            with warnings.catch_warnings():  # no rows at all: said below
                warnings.simplefilter("ignore", UserWarning)
                rows = _numbered_rows(path, lines, len(header), line_of)
                data = np.loadtxt(rows, delimiter=",", ndmin=2).reshape(-1, len(header))
        except ValueError as exc:  # numpy's "… at row R, column C"
            at = re.search(r"at row (\d+), column \d+", str(exc))
            where = f"{path}, line {line_of[int(at[1])]}" if at and int(at[1]) < len(line_of) else str(path)
            raise HilError(f"{where}: a truth row is not numeric ({exc})") from None
    if len(data) < 2:
        raise HilError(f"{path}: the truth file has {len(data)} complete rows; at least 2 are needed")
    _check_rows(path, data, header, line_of)
    return {name: data[:, i] for i, name in enumerate(header)}


def _check_header(path: Path, header: list[str]) -> None:
    missing = [c for c in TRUTH_NEEDED if c not in header]
    if missing:
        raise HilError(
            f"{path}, line 1: not a truth file (no column {missing[0]!r}; it needs {', '.join(TRUTH_NEEDED)})"
        )
    twice = next((c for c in header if header.count(c) > 1), None)
    if twice is not None:
        raise HilError(f"{path}, line 1: column {twice!r} twice")


def _numbered_rows(path: Path, lines: Iterator[str], width: int, line_of: array) -> Iterator[str]:
    """The rows of a truth file, each line's number kept; a row of the wrong width is an
    error, but for a last line without its newline: the row a crash cut."""
    for number, line in enumerate(lines, start=2):
        if line.count(",") != width - 1:
            if not line.endswith("\n"):
                return
            if not line.strip():
                continue
            raise HilError(f"{path}, line {number}: {line.count(',') + 1} fields, the header has {width}")
        line_of.append(number)
        yield line


def _check_rows(path: Path, data: np.ndarray, header: list[str], line_of: array) -> None:
    """Finite values, strictly increasing t_s, unit quaternions: or the first line that is not."""
    bad = np.argwhere(~np.isfinite(data))
    if len(bad):
        row, col = bad[0]
        raise HilError(f"{path}, line {line_of[row]}: {header[col]} = {data[row, col]} (a truth is finite)")
    t = data[:, header.index("t_s")]
    back = np.flatnonzero(np.diff(t) <= 0)
    if len(back):
        i = back[0] + 1
        raise HilError(
            f"{path}, line {line_of[i]}: t_s {t[i]:.12g} is not after the previous row's {t[i - 1]:.12g} "
            f"(line {line_of[i - 1]}); time must increase"
        )
    with np.errstate(over="ignore"):  # a component of 1e300: its norm is inf, said below
        norm = np.linalg.norm(data[:, [header.index(f"q{k}") for k in range(4)]], axis=1)
    off = np.flatnonzero(np.abs(norm - 1.0) > UNIT_TOLERANCE)
    if len(off):
        raise HilError(
            f"{path}, line {line_of[off[0]]}: q0..q3 of norm {norm[off[0]]:.6g}, not a unit quaternion"
        )
