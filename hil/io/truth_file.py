"""The truth file: a CSV (one row per truth sample, mission time in seconds) with a JSON
sidecar holding the constants (the boards' true calibration among them). It never goes
onto the sensor bus."""

from __future__ import annotations

import json
import time
import warnings
from dataclasses import asdict
from pathlib import Path
from types import TracebackType
from typing import IO

import numpy as np

from hil.config.scenario import Scenario
from hil.errors import HilError, write_error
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
    """The truth CSV and its JSON sidecar beside a capture: ``run.log`` → ``run.truth.csv``."""
    p = Path(capture_path)
    stem = p.with_suffix("") if p.suffix else p
    return stem.with_name(stem.name + ".truth.csv"), stem.with_name(stem.name + ".truth.json")


class TruthWriter:
    """Streams truth rows to CSV, flushed at least once a second so a crash loses little.

    A context manager: the file is flushed and closed on exit.
    """

    def __init__(self, csv_path: str | Path, meta: dict[str, object], flush_interval_s: float = 1.0):
        self.csv_path = Path(csv_path)
        self.json_path = self.csv_path.with_name(self.csv_path.name.removesuffix(".csv") + ".json")
        try:
            self.json_path.write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
            self._file: IO[str] = open(self.csv_path, "w", encoding="utf-8", newline="\n")  # noqa: SIM115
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


def read_truth(csv_path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a truth CSV as arrays, keyed by :data:`TRUTH_COLUMNS` names.

    Streamed (the arrays are all it holds); a file cut short by a crash is read up to its
    last complete row.
    """
    path = Path(csv_path)
    try:
        with open(path, encoding="utf-8") as f:
            lines = bounded_lines(f, path)
            header = next(lines, "").rstrip("\n").split(",")
            missing = [c for c in ("t_s", "q0", "q1", "q2", "q3", "omega_x_rad_s") if c not in header]
            if missing:
                raise HilError(f"{path}: not a truth file (no column {missing[0]!r} in its first line)")
            complete = (ln for ln in lines if ln.count(",") == len(header) - 1)
            with warnings.catch_warnings():  # no rows at all: said below
                warnings.simplefilter("ignore", UserWarning)
                data = np.loadtxt(complete, delimiter=",", ndmin=2).reshape(-1, len(header))
    except (OSError, UnicodeDecodeError) as exc:
        raise HilError(f"{path}: cannot read truth file ({getattr(exc, 'strerror', None) or exc})") from None
    except ValueError as exc:
        raise HilError(f"{path}: a truth row is not numeric ({exc})") from None
    if len(data) < 2:
        raise HilError(f"{path}: the truth file has {len(data)} complete rows; at least 2 are needed")
    return {name: data[:, i] for i, name in enumerate(header)}
