"""The truth file: a CSV (one row per truth sample, mission time in seconds) with a JSON
sidecar holding the constants (the boards' true calibration among them). It never goes
onto the sensor bus. :func:`read_truth` also reads the independent simulator's numpy
``.npz`` truth (:data:`NPZ_LAYOUT`) into the CSV's names."""

from __future__ import annotations

import json
import math
import os
import re
import struct
import time
import warnings
import zipfile
import zlib
from array import array
from collections.abc import Iterator, Mapping
from dataclasses import asdict
from pathlib import Path
from types import TracebackType
from typing import IO, BinaryIO

import numpy as np
from numpy.lib import format as npy_format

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


def truth_json_path(csv_path: str | Path) -> Path:
    """The JSON sidecar of a truth CSV (``X.truth.csv`` → ``X.truth.json``)."""
    p = Path(csv_path)
    return p.with_name(p.name.removesuffix(".csv") + ".json")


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

    def __init__(
        self,
        csv_path: str | Path,
        meta: dict[str, object],
        flush_interval_s: float = 1.0,
        *,
        in_place: bool = False,
    ):
        """``in_place``: beside a live recording, written at its name from the start
        (hil.io.folders), so that a SIGKILL loses at most ``flush_interval_s`` of it."""
        self.csv_path = Path(csv_path)
        self.json_path = truth_json_path(self.csv_path)
        self._meta_text = json.dumps(meta, indent=2) + "\n"
        # The metadata goes with the rows: at once beside a live recording, else when complete.
        self._meta_written = False
        try:
            if in_place:
                self._write_meta()
            self._file: IO[str] = open_output(
                self.csv_path, "w", in_place=in_place, encoding="utf-8", newline="\n"
            )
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

    def _write_meta(self) -> None:
        if not self._meta_written:
            self._meta_written = True
            write_output(self.json_path, self._meta_text)

    def close(self) -> None:
        """Flush and close the file; safe to call twice."""
        if not self._file.closed:
            try:
                self._file.close()  # flushed first; closed even when the flush fails
            except OSError as exc:
                raise write_error(self.csv_path, exc) from None
        self._write_meta()

    def __enter__(self) -> TruthWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        abandon = getattr(self._file, "abandon", None)
        if exc_type is not None and abandon is not None:
            abandon()  # the run failed: a truth file that was there stays as it was
        else:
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


def read_truth(path: str | Path) -> dict[str, np.ndarray]:
    """A truth file's columns as arrays, keyed by the truth CSV's names, every one of
    :data:`TRUTH_NEEDED` among them: a truth CSV, or a numpy ``.npz``
    in the independent simulator's layout (:data:`NPZ_LAYOUT`), told apart by their first bytes
    (a zip archive is an ``.npz``, whatever its name)."""
    path = Path(path)
    with open_input(path, "truth file") as f:
        head = f.peek(len(ZIP_MAGIC))[: len(ZIP_MAGIC)]
        if head in (ZIP_MAGIC, EMPTY_ZIP_MAGIC):
            return truth_from_arrays(path, _npz_arrays(path, f))
        if path.suffix.lower() == ".npz":
            what = "a numpy .npy array" if head == npy_format.MAGIC_PREFIX[:4] else "not a zip archive"
            raise HilError(f"{path}: {what}, not a numpy .npz truth (a zip of named arrays: {NPZ_LAYOUT})")
        return _read_truth_csv(path, f)


def _read_truth_csv(path: Path, f: BinaryIO) -> dict[str, np.ndarray]:
    """Columns of a truth CSV as arrays, keyed by their header's names.

    Streamed (the arrays are all it holds); a file cut short by a crash is read up to its
    last complete row. A truth is finite, in strictly increasing time and its quaternions
    unit: anything else is one error naming the line.
    """
    line_of = array("l")  # the file's line number of each row read
    lines = bounded_lines(f, path)
    try:
        first = next(lines, "")
    except HilError as exc:  # a binary file: say what a truth file is
        raise HilError(f"{exc}; {TRUTH_FORMATS}") from None
    header = [name.strip() for name in first.rstrip("\n").split(",")]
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


# ----------------------------------------------------------------------------- the .npz truth

ZIP_MAGIC = b"PK\x03\x04"  # a zip's first member: numpy's .npz is a zip of .npy files
EMPTY_ZIP_MAGIC = b"PK\x05\x06"  # a zip's end record, all an archive of no member holds
# The independent simulator's truth arrays (tests/data/foreign/README.md) we read, and the
# width of each one's rows (None: one value a row). Its others (the calibration, r_teme, …)
# are not read at all.
NPZ_WIDTHS: dict[str, int | None] = {"t": None, "q": 4, "w": 3, "gyro_bias": 3, "mag_offset_extra": 3}
NPZ_NEEDED = ("t", "q", "w")
NPZ_LAYOUT = (
    "t (s, mission time), q (N×4, Hamilton, scalar first, body in ORB), w (N×3, rad/s, body rates); "
    "optional gyro_bias (N×3, rad/s, gyro axes), mag_offset_extra (3 or N×3, T, magnetometer axes)"
)
TRUTH_FORMATS = (
    "a truth file is a CSV whose header names t_s, q0..q3 and omega_{x,y,z}_rad_s, or a numpy .npz "
    "of arrays t, q, w (docs/cli.md)"
)
TESLA_TO_UT = 1e6
# Bounds that an .npz claiming anything is read within: a truth's archive has a handful of
# members, and an array of 256 MiB is 8.4 million quaternions (9.7 days at 10 Hz).
MAX_NPZ_MEMBERS = 256
MAX_NPZ_DIRECTORY_BYTES = 1 << 20  # zipfile reads the central directory whole
MAX_NPZ_ARRAY_BYTES = 1 << 28
MAX_NPY_HEADER_BYTES = 10_000  # numpy's own default
ZIP_END_RECORD_BYTES = 22  # without its comment, which is at most 65,535 bytes
ZIP_COMMENT_MAX_BYTES = 0xFFFF
# What reading a broken or hostile archive raises (an encrypted member: RuntimeError).
NPZ_ERRORS = (
    zipfile.BadZipFile,
    zlib.error,
    ValueError,
    EOFError,
    OSError,
    NotImplementedError,
    RuntimeError,
)


def zip_directory(tail: bytes) -> tuple[int, int] | None:
    """(members, central directory bytes) as the end record in ``tail`` (a zip's last bytes)
    gives them; None when no end record is there (zipfile then says what is wrong). A zip64
    archive's fields are 0xFFFF and 0xFFFFFFFF: beyond any truth's bounds."""
    at = tail.rfind(EMPTY_ZIP_MAGIC)
    if at < 0 or len(tail) - at < ZIP_END_RECORD_BYTES:
        return None
    members, directory_bytes = struct.unpack_from("<HI", tail, at + 10)
    return members, directory_bytes


def _check_zip_directory(path: Path, f: BinaryIO) -> None:
    """The archive's central directory within bounds, before zipfile reads it whole and
    makes an object per member."""
    size = f.seek(0, os.SEEK_END)
    tail_bytes = min(size, ZIP_END_RECORD_BYTES + ZIP_COMMENT_MAX_BYTES)
    f.seek(size - tail_bytes)
    found = zip_directory(f.read(tail_bytes))
    f.seek(0)
    if found is not None and (found[0] > MAX_NPZ_MEMBERS or found[1] > MAX_NPZ_DIRECTORY_BYTES):
        raise HilError(
            f"{path}: a zip of {found[0]} members in a directory of {found[1]} bytes; a truth .npz has "
            f"at most {MAX_NPZ_MEMBERS} (of {NPZ_LAYOUT})"
        )


def _check_npy_header(path: Path, name: str, member: IO[bytes]) -> None:
    """An array's .npy header: numbers (no objects, no records), within MAX_NPZ_ARRAY_BYTES,
    checked before numpy allocates what the header claims."""
    version = npy_format.read_magic(member)
    if version not in ((1, 0), (2, 0), (3, 0)):
        raise ValueError(f".npy format version {version[0]}.{version[1]}")
    read_header = npy_format.read_array_header_1_0 if version == (1, 0) else npy_format.read_array_header_2_0
    shape, _, dtype = read_header(member, max_header_size=MAX_NPY_HEADER_BYTES)
    if dtype.kind not in "fiu" or dtype.fields is not None or dtype.shape != ():
        raise HilError(f"{path}: array {name!r} is of {dtype}; a truth array holds numbers (float or int)")
    nbytes = math.prod(shape) * dtype.itemsize
    if nbytes > MAX_NPZ_ARRAY_BYTES:
        raise HilError(
            f"{path}: array {name!r} of shape {shape} is {nbytes:,} bytes; a truth array is at most "
            f"{MAX_NPZ_ARRAY_BYTES:,}"
        )


def _npz_arrays(path: Path, f: BinaryIO) -> dict[str, np.ndarray]:
    """The arrays of :data:`NPZ_WIDTHS` an .npz holds (``f`` open on it), each read only
    after its header is checked; no pickle is ever loaded."""
    _check_zip_directory(path, f)
    try:
        npz = np.load(f, allow_pickle=False)
    except NPZ_ERRORS as exc:
        raise HilError(f"{path}: not a readable numpy .npz ({exc})") from None
    arrays: dict[str, np.ndarray] = {}
    with npz:
        members = set(npz.zip.namelist())
        for name in NPZ_WIDTHS:
            if name not in npz.files:
                continue
            try:
                with npz.zip.open(name + ".npy" if name + ".npy" in members else name) as member:
                    _check_npy_header(path, name, member)
                arrays[name] = npz[name]
            except NPZ_ERRORS as exc:
                raise HilError(f"{path}: array {name!r} cannot be read ({exc})") from None
    return arrays


def truth_from_arrays(source: str | Path, arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The independent simulator's truth arrays (:data:`NPZ_LAYOUT`) in our truth CSV's names,
    checked as a CSV's rows are: the arrays needed, each of N rows of its width, finite, ``t``
    strictly increasing, ``q`` unit; anything else is one error naming ``source`` and the array.
    ``mag_offset_extra`` (tesla; one vector or one a row) becomes ``mag_offset_*_ut``."""
    missing = [name for name in NPZ_NEEDED if name not in arrays]
    if missing:
        raise HilError(f"{source}: no array {missing[0]!r}; a truth .npz has {NPZ_LAYOUT}")
    a = {name: np.asarray(arrays[name], dtype=float) for name in NPZ_WIDTHS if name in arrays}
    t = a["t"]
    if t.ndim != 1:
        raise HilError(f"{source}: array 't' of shape {t.shape}; it holds one mission time a row, shape (N,)")
    n = len(t)
    for name, v in a.items():
        width = NPZ_WIDTHS[name]
        one_vector = name == "mag_offset_extra" and v.shape == (3,)  # constant over the run
        if width is not None and v.shape != (n, width) and not one_vector:
            also = " or (3,)" if name == "mag_offset_extra" else ""
            raise HilError(
                f"{source}: array {name!r} of shape {v.shape}; expected ({n}, {width}){also}, as 't' has {n} rows"
            )
    if n < 2:
        raise HilError(f"{source}: array 't' has {n} rows; at least 2 are needed")
    for name, v in a.items():
        bad = np.argwhere(~np.isfinite(v))
        if len(bad):
            at = tuple(int(i) for i in bad[0])
            raise HilError(f"{source}: {name}[{', '.join(map(str, at))}] = {v[at]} (a truth is finite)")
    back = np.flatnonzero(np.diff(t) <= 0)
    if len(back):
        i = int(back[0]) + 1
        raise HilError(
            f"{source}: t[{i}] = {t[i]:.12g} s is not after t[{i - 1}] = {t[i - 1]:.12g} s; time must increase"
        )
    q, w = a["q"], a["w"]
    with np.errstate(over="ignore"):  # a component of 1e300: its norm is inf, said below
        norm = np.linalg.norm(q, axis=1)
    off = np.flatnonzero(np.abs(norm - 1.0) > UNIT_TOLERANCE)
    if len(off):
        raise HilError(f"{source}: q[{off[0]}] of norm {norm[off[0]]:.6g}, not a unit quaternion")
    out = {"t_s": t}
    out.update({f"q{i}": q[:, i] for i in range(4)})
    out.update({f"omega_{axis}_rad_s": w[:, i] for i, axis in enumerate("xyz")})
    if "gyro_bias" in a:
        out.update({f"gyro_bias_{axis}_rad_s": a["gyro_bias"][:, i] for i, axis in enumerate("xyz")})
    if "mag_offset_extra" in a:
        b_m_ut = np.broadcast_to(a["mag_offset_extra"] * TESLA_TO_UT, (n, 3))
        out.update({f"mag_offset_{axis}_ut": b_m_ut[:, i] for i, axis in enumerate("xyz")})
    return out
