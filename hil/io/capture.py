"""Replay: the estimator's code path over a python-can capture (.log, .blf, .asc, .mf4, ...).

Captures are streamed through python-can's readers, never loaded whole: text lines are
bounded here, BLF objects in hil.io.blf; an MF4 file is given to asammdf by its path, which maps it
(mmap) and reads its records in chunks, and bounds nothing more. By default
as fast as possible, in blocks of frames that the compiled decoder and estimator take
in one call each; ``paced`` plays them at a factor of their original timing against
absolute deadlines (a gap over a minute not waited for, a signal ending any wait), and ``to_bus`` also puts
every frame, and the estimates, onto a bus: those go frame by frame, as live.
"""

from __future__ import annotations

import contextlib
import gc
import gzip
import math
import mmap
import os
import stat
import tempfile
import time
import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from itertools import islice
from pathlib import Path
from typing import IO, BinaryIO

import can

from hil.errors import HilError
from hil.icd.receiver import FrameBlock, frames_to_block
from hil.io.blf import BoundedBLFReader, check_complete
from hil.io.mf4 import check_mf4_links, load_asammdf
from hil.io.text_captures import LINE_CHECKS, checked
from hil.io.textio import LineError, TextLines, check_input, open_input
from hil.io.waiting import wait_until

MAX_PACED_GAP_S = 60.0  # paced replay: a longer gap between stamps is not waited for (paced)
BLOCK_FRAMES = 4096  # big enough to make the per-call cost vanish, small enough to stay in cache


def _mf4_reader(path: Path, name: Path) -> can.MF4Reader:
    """python-can's MF4 reader on the file's path (given a file object, it would read the
    file whole into memory first), once its block chains are known to end (``name``: the
    capture, in errors, when ``path`` is its unpacked copy).

    When a file cannot be opened (a cut or foreign one), asammdf's MDF4 is left half made
    and its ``__del__`` raises, on stderr after our one line: the half-made objects in the
    traceback are closed here (the temporary file they made; their own handles on the
    capture asammdf has closed), and so is the file python-can's reader had opened.
    """
    with open(path, "rb") as file, mmap.mmap(file.fileno(), 0, access=mmap.ACCESS_READ) as data:
        try:
            check_mf4_links(data, name)
        except ValueError as exc:
            raise HilError(str(exc)) from None
    try:
        load_asammdf()
        return can.MF4Reader(str(path))
    except Exception as exc:
        tb = exc.__traceback__
        while tb is not None:
            obj = tb.tb_frame.f_locals.get("self")
            if type(obj).__name__ == "MDF4" and not getattr(obj, "_closed", True):
                obj._tempfile.close()
                obj._closed = True
            elif isinstance(obj, can.MF4Reader):
                obj.file.close()
            tb = tb.tb_next
        raise


STREAM_FLAG = "hil replay --stream"  # what reads a capture from a pipe or device
# python-can's text readers: each iterates the lines of the file it is given
TEXT_READERS = {
    ".log": can.CanutilsLogReader,
    ".asc": can.ASCReader,
    ".trc": can.TRCReader,
    ".csv": can.CSVReader,
}
TEXT_FORMATS = tuple(TEXT_READERS)
FILE_ONLY = {".mf4": "asammdf maps the file", ".db": "SQLite opens the file by name"}
MAX_GUNZIPPED_MF4_BYTES = 2**30  # a .mf4.gz is unpacked to a temporary file (asammdf maps a file)


def capture_format(path: Path) -> tuple[str, bool]:
    """The python-can format of a capture's name (``.log``, ``.blf``, …) and whether it is
    gzipped (``run.blf.gz``), or one line saying the name is no capture's."""
    suffixes = [x.lower() for x in path.suffixes]
    gz = bool(suffixes) and suffixes[-1] == ".gz"
    suffix = (suffixes[-2] if len(suffixes) > 1 else "") if gz else (suffixes[-1] if suffixes else "")
    known = (*TEXT_FORMATS, ".blf", *FILE_ONLY)
    if suffix not in known:
        raise HilError(
            f"{path}: unknown capture format {repr(suffix or path.suffix) if path.suffix else '(no suffix)'} "
            f"(python-can reads {', '.join(known)}, and each gzipped as .gz)"
        )
    if gz and suffix == ".db":
        raise HilError(f"{path}: a gzipped SQLite capture: unpack it first (SQLite opens a file by name)")
    return suffix, gz


def check_capture(path: Path, *, stream: bool = False) -> None:
    """What reading the capture would refuse at once (its name, its kind of file), said
    before a run sets anything up."""
    check_input(path, "capture", stream=stream, stream_flag=STREAM_FLAG)
    _check_streamable(path, capture_format(path)[0], stream)


def _check_streamable(path: Path, suffix: str, stream: bool) -> None:
    if stream and suffix in FILE_ONLY:
        raise HilError(f"{path}: an {suffix} capture cannot be read from a stream ({FILE_ONLY[suffix]})")


@contextmanager
def _reader(
    path: str | Path, stream: bool = False, should_stop: Callable[[], bool] = lambda: False
) -> Iterator[tuple[Iterator[can.Message], TextLines | None]]:
    """python-can's reader of a capture, bounded, and its format's errors turned into one
    clear line; with it the capture's lines when it is text (for an error's line number).
    ``stream``: a FIFO or device is read too (not an MF4 or SQLite capture, read by name),
    and ends where ``should_stop()`` is true, even while it waits for its writer."""
    path = Path(path)
    suffix, gz = capture_format(path)
    _check_streamable(path, suffix, stream)
    with contextlib.ExitStack() as files:
        raw = files.enter_context(
            open_input(path, "capture", stream=stream, stream_flag=STREAM_FLAG, should_stop=should_stop)
        )
        if suffix != ".mf4" and not gz and _empty_file(raw):
            raise _no_frames(path)
        binary: BinaryIO = files.enter_context(gzip.GzipFile(fileobj=raw, mode="rb")) if gz else raw
        # Every line of a text capture whole, and each one its format's (hil.io.text_captures).
        lines = (
            TextLines(binary, check=LINE_CHECKS.get(suffix), whole_lines=True)
            if suffix in TEXT_FORMATS
            else None
        )
        if suffix == ".csv":
            _check_python_can_csv(path, lines)
        try:
            if lines is not None:
                reader = TEXT_READERS[suffix](lines)
            elif suffix == ".blf":
                reader = BoundedBLFReader(binary)
            elif suffix == ".mf4":
                reader = _mf4_reader(
                    _gunzipped(path, binary, files) if gz else _nonempty_mf4(path, raw, path), path
                )
            else:
                reader = _CheckedSqliteReader(str(path))
        except HilError:
            raise
        except Exception as exc:  # python-can's readers raise what their format's parser raises
            where = f"{path}, line {lines.line}" if lines is not None and lines.line else str(path)
            raise HilError(f"{where}: cannot open capture ({exc})") from None
        with reader:
            if lines is None:
                yield iter(reader), lines
            else:
                with checked(reader, lines) as frames:
                    yield frames, lines
            check_complete(path, reader)


def _empty_file(file: IO[bytes]) -> bool:
    """A regular file with nothing in it (a stream's emptiness shows as no frames)."""
    st = os.fstat(file.fileno())
    return stat.S_ISREG(st.st_mode) and st.st_size == 0


def _nonempty_mf4(path: Path, file: IO[bytes], name: Path) -> Path:
    """``name`` (of ``path``, or of its unpacked copy ``file``), if ``file`` holds anything."""
    if os.fstat(file.fileno()).st_size == 0:
        raise HilError(
            f"{path}: empty (an MF4 capture is written when its recording stops; a killed one is lost)"
        )
    return name


def _gunzipped(path: Path, gz: BinaryIO, files: contextlib.ExitStack) -> Path:
    """A .mf4.gz unpacked to a temporary file, deleted on leaving ``files``: at most
    MAX_GUNZIPPED_MF4_BYTES (python-can would unpack it whole into memory)."""
    tmp = files.enter_context(tempfile.NamedTemporaryFile(suffix=".mf4"))  # noqa: SIM115
    try:
        while chunk := gz.read(2**20):
            if tmp.tell() + len(chunk) > MAX_GUNZIPPED_MF4_BYTES:
                raise HilError(f"{path}: unpacks to more than {MAX_GUNZIPPED_MF4_BYTES} bytes")
            tmp.write(chunk)
    except (OSError, EOFError, zlib.error) as exc:
        raise HilError(f"{path}: cannot unpack ({type(exc).__name__}: {exc})") from None
    tmp.flush()
    return _nonempty_mf4(path, tmp, Path(tmp.name))


class _CheckedSqliteReader(can.SqliteReader):
    """python-can's SQLite reader, each row's types checked: python-can builds a Message of
    whatever a row holds (a text timestamp fails only where it is used, far away)."""

    def __iter__(self) -> Iterator[can.Message]:
        for row_number, row in enumerate(self._cursor.execute(f"SELECT * FROM {self.table_name}"), 1):
            yield self._assemble_message(_checked_row(row, row_number))


_SQLITE_COLUMNS = ("ts", "arbitration_id", "extended", "remote", "error", "dlc", "data")  # python-can's


def _checked_row(row: tuple[object, ...], number: int) -> tuple[object, ...]:
    """A row of python-can's ``messages`` table whose cells have their types, or ValueError."""
    if len(row) != len(_SQLITE_COLUMNS):
        raise ValueError(f"row {number}: {len(row)} columns, not python-can's {len(_SQLITE_COLUMNS)}")
    ts, *ints, data = row
    if isinstance(ts, bool) or not isinstance(ts, int | float):
        raise ValueError(f"row {number}: ts = {ts!r:.40} is not a number")
    for name, value in zip(_SQLITE_COLUMNS[1:6], ints, strict=True):
        if not isinstance(value, int):
            raise ValueError(f"row {number}: {name} = {value!r:.40} is not an integer")
    if not isinstance(data, bytes) or len(data) > 64:
        raise ValueError(f"row {number}: data is not a CAN frame's 0 to 64 bytes")
    return row


CSV_HEADER = "timestamp,arbitration_id,extended,remote,error,dlc,data"  # python-can's CSVWriter


def _check_python_can_csv(path: Path, lines: TextLines) -> None:
    """A .csv capture is python-can's CSV, whose first line is its header; a table of sensor
    samples (the other CSV this project reads) is said to be one, with what to do."""
    try:
        line = lines.peek()
    except LineError as exc:
        raise HilError(f"{path}, line {exc.line}: {exc.problem}") from None
    first = line.strip()
    if not line or first.startswith(CSV_HEADER):  # nothing at all (a stream stopped): no frames
        return
    if any(name in first.split(",") for name in ("t_s", "t_us")):
        raise HilError(
            f"{path}: a table of sensor samples, not a capture: make one with hil convert {path.name} -o CAPTURE"
        )
    raise HilError(f"{path}: not a python-can CSV capture (its first line is not {CSV_HEADER})")


def _no_frames(path: str | Path) -> HilError:
    return HilError(f"{path}: no frames: the capture ends before its first frame")


@contextmanager
def _gc_paused() -> Iterator[None]:
    """The cyclic garbage collector off while a block of frames is read: the thousands of
    young Message objects held at once make it run over and over (a quarter of the
    reading time), and reading creates no cycles for it to find."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _unreadable(path: str | Path, count: int, exc: Exception, lines: TextLines | None) -> HilError:
    """The error that ended a capture, where it was (its line, in a text capture)."""
    if isinstance(exc, LineError):
        return HilError(f"{path}, line {exc.line}: unreadable after frame {count} ({exc.problem})")
    where = f"{path}, line {lines.line}" if lines is not None and lines.line else str(path)
    return HilError(f"{where}: unreadable after frame {count} ({type(exc).__name__}: {exc})")


def read_capture(
    path: str | Path, *, stream: bool = False, should_stop: Callable[[], bool] = lambda: False
) -> Iterator[can.Message]:
    """The frames of a capture, in order; a file python-can cannot read is one clear error.
    ``stream``: a FIFO or device may be read (no other non-regular file ever is), until
    ``should_stop()``: a stream stopped before its first frame is not an empty capture."""
    count = 0
    with _reader(path, stream, should_stop) as (frames, lines):
        try:
            for msg in frames:
                count += 1
                yield msg
        except HilError:
            raise
        except Exception as exc:  # struct.error, ValueError, zlib.error, … from the format's parser
            raise _unreadable(path, count, exc, lines) from None
    if not count and not should_stop():
        raise _no_frames(path)


def read_blocks(
    path: str | Path,
    size: int = BLOCK_FRAMES,
    *,
    stream: bool = False,
    should_stop: Callable[[], bool] = lambda: False,
) -> Iterator[FrameBlock]:
    """The frames of a capture as blocks of ``size`` (the last one shorter); ``stream`` and
    ``should_stop`` as :func:`read_capture`."""
    count = 0
    with _reader(path, stream, should_stop) as (frames, lines):
        while True:
            batch: list[can.Message] = []
            error = None
            try:
                with _gc_paused():
                    for msg in islice(frames, size):
                        batch.append(msg)
            except Exception as exc:  # as in read_capture: every frame before it is still delivered
                error = _unreadable(path, count + len(batch), exc, lines)
            if batch:
                count += len(batch)
                yield frames_to_block(batch)
            if error is not None:
                raise error
            if len(batch) < size:
                break
    if not count and not should_stop():
        raise _no_frames(path)


def paced(
    messages: Iterator[can.Message], speed: float, should_stop: Callable[[], bool] = lambda: False
) -> Iterator[can.Message]:
    """The frames at ``speed`` times the timing of their stamps (1: as recorded), each at its
    absolute deadline from an anchor, so the pacing never drifts; over when ``should_stop``.

    Not python-can's MessageSync: it sleeps in one call, which a signal's flag does not end,
    and after a frame stamped far ahead (1e300) plays every later frame at once. Here a stamp
    that is not finite plays at once, and a gap of more than MAX_PACED_GAP_S to the last
    stamp, ahead or back (a paused recording, a stamp far off), is not waited for: that frame
    plays at once and the timing goes on from it.
    """
    anchor_stamp = anchor_wall = last_stamp = 0.0
    anchored = False
    for msg in messages:
        stamp = float(msg.timestamp)
        if math.isfinite(stamp):
            if not anchored or abs(stamp - last_stamp) > MAX_PACED_GAP_S:
                anchor_stamp, anchor_wall, anchored = stamp, time.monotonic(), True
            elif wait_until(anchor_wall + (stamp - anchor_stamp) / speed, should_stop):
                return
            last_stamp = stamp
        yield msg
