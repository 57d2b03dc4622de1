"""Replay: the estimator's code path over a python-can capture (.log, .blf, .asc, .mf4, ...).

Captures are streamed through python-can's readers, never loaded whole: text lines and BLF
objects are bounded here; an MF4 file is given to asammdf by its path, which maps it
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
import io
import math
import mmap
import os
import stat
import struct
import tempfile
import time
import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from itertools import islice
from pathlib import Path
from typing import IO, BinaryIO

import can
from can.io import blf

from hil.errors import HilError
from hil.icd.receiver import FrameBlock, frames_to_block
from hil.io.mf4 import check_mf4_links, load_asammdf
from hil.io.textio import LineError, TextLines, check_input, open_input
from hil.io.waiting import wait_until

MAX_PACED_GAP_S = 60.0  # paced replay: a longer gap between stamps is not waited for (paced)
BLOCK_FRAMES = 4096  # big enough to make the per-call cost vanish, small enough to stay in cache
MAX_BLF_OBJECT_BYTES = 16 * 2**20  # a BLF object, packed or unpacked; loggers write 128 KiB containers


class _BoundedReads:
    """A binary file that refuses a read of no stated size or of more than
    MAX_BLF_OBJECT_BYTES: python-can's BLF reader reads each object whole, by the size its
    header claims (a size below the header's own reads the rest of the file). ``tell()``
    counts the bytes read, so a stream (a pipe, a .gz) has one too."""

    def __init__(self, file: BinaryIO) -> None:
        self._file = file
        self.consumed = 0

    def read(self, size: int = -1) -> bytes:
        if not 0 <= size <= MAX_BLF_OBJECT_BYTES:
            raise blf.BLFParseError(f"an object of {size} bytes at byte {self.consumed}")
        data = self._file.read(size)
        self.consumed += len(data)
        return data

    def tell(self) -> int:
        return self.consumed

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:  # a damaged BLF's resync
        self.consumed = self._file.seek(offset, whence)
        return self.consumed

    def __getattr__(self, name: str) -> object:  # close(), closed, … of the file itself
        return getattr(self._file, name)


BLF_SALVAGE_STEP = 64  # packed bytes inflated at a time when a damaged container is salvaged
BLF_CAN_OBJECT_BYTES = 48  # a CAN frame's object as python-can writes it: 16 + 16 header, 16 frame
CONTAINER_HEAD = blf.OBJ_HEADER_BASE_STRUCT.size + blf.LOG_CONTAINER_STRUCT.size  # then its data


def _inflate(packed: bytes, limit: int) -> tuple[bytes, str | None]:
    """A container's zlib data inflated (at most ``limit`` + 1 bytes), and what was wrong with
    it, or None. Data that does not inflate is inflated again in small steps, so that what came
    before the damage is kept (zlib gives nothing of a call that fails)."""
    z = zlib.decompressobj()
    try:
        data = z.decompress(packed, limit + 1)
    except zlib.error:
        pass
    else:
        return data, None if z.eof or len(data) > limit else "its zlib data ends early"
    z = zlib.decompressobj()
    out = bytearray()
    for i in range(0, len(packed), BLF_SALVAGE_STEP):
        try:
            out += z.decompress(packed[i : i + BLF_SALVAGE_STEP], limit + 1 - len(out))
        except zlib.error as exc:
            return bytes(out), str(exc)
        if len(out) > limit:
            break
    return bytes(out), "its zlib data ends early"


def _intact_prefix(data: bytes) -> tuple[int, int]:
    """Of a damaged container's objects: how many leading bytes to trust, and the objects
    they hold. A bit flipped in zlib data garbles what follows it, now and then into objects
    that parse; the first whose header is not one, or whose stamp is out of order with its
    neighbours', marks the damage."""
    base, headers = blf.OBJ_HEADER_BASE_STRUCT, {1: blf.OBJ_HEADER_V1_STRUCT, 2: blf.OBJ_HEADER_V2_STRUCT}
    factors = {blf.TIME_TEN_MICS: 10_000, blf.TIME_ONE_NANS: 1}  # to ns
    objects: list[tuple[int, int]] = []  # (end, stamp in ns)
    pos = 0
    while (pos := data.find(b"LOBJ", pos, pos + 8)) >= 0 and pos + base.size <= len(data):
        _, header_size, version, obj_size, _ = base.unpack_from(data, pos)
        rest = headers.get(version)
        if (
            rest is None
            or header_size < base.size + rest.size
            or not header_size <= obj_size <= len(data) - pos
        ):
            break
        flags, _, _, stamp = rest.unpack_from(data, pos + base.size)
        if flags not in factors:
            break
        pos += obj_size
        objects.append((pos, stamp * factors[flags]))
    end, kept, last = 0, 0, -1
    for k, (obj_end, stamp) in enumerate(objects):
        if stamp < last or (k + 1 < len(objects) and stamp > objects[k + 1][1]):
            break
        end, kept, last = obj_end, k + 1, stamp
    return end, kept


def _first_stuck_object(data: bytes) -> tuple[int | None, int]:
    """Walking a container's objects as python-can does (the next "LOBJ" within 8 bytes, then
    its size on): the first one whose size is less than a header's, and that size."""
    base = blf.OBJ_HEADER_BASE_STRUCT
    pos = 0
    while (pos := data.find(b"LOBJ", pos, pos + 8)) >= 0 and pos + base.size <= len(data):
        obj_size = base.unpack_from(data, pos)[3]
        if obj_size < base.size:
            return pos, obj_size
        pos += obj_size
    return None, 0


class _BoundedBLFReader(can.BLFReader):
    """python-can's BLF reader with its memory bounded, and damage kept to where it is.

    Bounded: each container unpacked to at most MAX_BLF_OBJECT_BYTES (python-can unpacks it
    whole, so a zlib bomb of a few hundred kB would take gigabytes), and the part of an
    object carried over to the next container too.

    Damage: python-can stops at a container whose data does not inflate (one bit flipped
    does it) and at an object header that is not one, losing the rest of the file. Here a
    damaged container gives its objects up to the damage (:func:`_intact_prefix`); an object
    header that is not one is skipped to the next container's (its "LOBJ" signature and
    sizes); the frames after are read as usual. :attr:`damage` says where and what, and
    :attr:`lost` about how many frames were lost (from the sizes the containers declare).
    """

    def __init__(self, file: BinaryIO) -> None:
        super().__init__(_BoundedReads(file))
        self.damage: list[tuple[int, str]] = []  # (byte, what), in file order
        self.lost = 0  # frames, estimated
        self._resync = False  # after damage the next container may start inside an object
        self._packed = self._unpacked = 0  # bytes of the containers read whole: their ratio

    def __iter__(self) -> Iterator[can.Message]:
        # python-can 4.6's BLFReader.__iter__, with the bounds and the damage handling added
        header = blf.OBJ_HEADER_BASE_STRUCT
        last_at = None  # the last object whose header was one
        while True:
            at = self.file.tell()
            data = self.file.read(header.size)
            if not data:
                break
            why = self._not_a_header(data)
            if why is not None:
                resume = self._next_container(at + 1 if last_at is None else last_at + 4)
                self._damaged(at, why, self._lost_in_bytes((resume or self._end()) - at - CONTAINER_HEAD))
                if resume is None:
                    break
                self.file.seek(resume)
                continue
            last_at = at
            _, _, _, obj_size, obj_type = header.unpack(data)
            obj_data = self.file.read(obj_size - header.size)
            self.file.read(obj_size % 4)  # padding
            if obj_type != blf.LOG_CONTAINER:
                continue
            method, declared = blf.LOG_CONTAINER_STRUCT.unpack_from(obj_data)
            packed = obj_data[blf.LOG_CONTAINER_STRUCT.size :]
            if method == blf.NO_COMPRESSION:
                data, why = packed, None
            elif method == blf.ZLIB_DEFLATE:
                data, why = _inflate(packed, MAX_BLF_OBJECT_BYTES)
            else:
                self._damaged(at, f"compression method {method}", declared // BLF_CAN_OBJECT_BYTES)
                continue
            if len(data) > MAX_BLF_OBJECT_BYTES:
                raise blf.BLFParseError(
                    f"the container at byte {at} unpacks to more than {MAX_BLF_OBJECT_BYTES} bytes"
                )
            if self._resync:  # the tail before it is gone: from its first whole object on
                self._resync = False
                self._tail = b""
                data = data[max(data.find(b"LOBJ"), 0) :]
            if why is None:
                try:
                    yield from self._parse_container(data)
                except blf.BLFParseError as exc:  # the frames before it were given
                    why = str(exc) or "an object that does not parse"
                    data = (self._tail + data)[self._pos :]
                    expected = len(data)
                else:
                    self._packed += len(packed)
                    self._unpacked += len(data)
                    if len(self._tail) > MAX_BLF_OBJECT_BYTES:
                        raise blf.BLFParseError(
                            f"an object at byte {at} spans more than {MAX_BLF_OBJECT_BYTES} bytes"
                        )
                    continue
            else:
                expected = len(self._tail) + declared  # what the container says it held
                data = self._tail + data
            self._tail = b""
            end, kept = _intact_prefix(data)
            # python-can's parser on the intact objects; one the checks let through ends them
            with suppress(struct.error, blf.BLFParseError):
                yield from self._parse_data(data[:end])
            per_frame = end / kept if kept else BLF_CAN_OBJECT_BYTES
            self._damaged(at, why, round((max(expected, len(data)) - end) / per_frame))
        self.stop()

    def _parse_data(self, data: bytes) -> Iterator[can.Message]:
        """python-can's parser, stopped before an object it cannot step over: one whose size
        is less than its header's (python-can skips an object of an unknown header version by
        its size, so a size of 0 is a loop that never ends)."""
        at, size = _first_stuck_object(data)
        if at is None:
            yield from super()._parse_data(data)
            return
        yield from super()._parse_data(data[:at])
        self._pos = at  # where the damage handling goes on from
        raise blf.BLFParseError(f"an object of {size} bytes")

    @staticmethod
    def _not_a_header(data: bytes) -> str | None:
        """Why 16 bytes are not the header of an object that can be read, or None."""
        header = blf.OBJ_HEADER_BASE_STRUCT
        if len(data) < header.size:
            return "a header cut short"
        signature, header_size, _, obj_size, obj_type = header.unpack(data)
        if signature != b"LOBJ":
            return "no object header"
        least = header.size + (blf.LOG_CONTAINER_STRUCT.size if obj_type == blf.LOG_CONTAINER else 0)
        if not (header.size <= header_size <= obj_size and least <= obj_size <= MAX_BLF_OBJECT_BYTES):
            return f"an object header claiming {obj_size} bytes"
        return None

    def _next_container(self, start: int) -> int | None:
        """Where the next container's header is, from byte ``start`` on (None: nowhere),
        read in chunks; the file is left at an unknown place."""
        chunk = 2**16
        at = start
        while True:
            self.file.seek(at)
            data = self.file.read(chunk + 15)
            i = 0
            while (i := data.find(b"LOBJ", i)) >= 0:
                head = data[i : i + 16]
                is_container = head[12:16] == blf.LOG_CONTAINER.to_bytes(4, "little")
                if is_container and self._not_a_header(head) is None:
                    return at + i
                i += 1
            if len(data) <= chunk:
                return None
            at += chunk

    def _end(self) -> int:
        return self.file.seek(0, io.SEEK_END)

    def _lost_in_bytes(self, skipped: int) -> int:
        """About how many frames ``skipped`` bytes of the file held (at the packing so far)."""
        ratio = self._unpacked / self._packed if self._packed else 1.0
        return round(max(skipped, 0) * ratio / BLF_CAN_OBJECT_BYTES)

    def _damaged(self, at: int, why: str, lost: int) -> None:
        self.damage.append((at, why))
        self.lost += lost
        self._resync = True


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
    path: str | Path, stream: bool = False
) -> Iterator[tuple[Iterator[can.Message], TextLines | None]]:
    """python-can's reader of a capture, bounded, and its format's errors turned into one
    clear line; with it the capture's lines when it is text (for an error's line number).
    ``stream``: a FIFO or device is read too (not an MF4 or SQLite capture, read by name)."""
    path = Path(path)
    suffix, gz = capture_format(path)
    _check_streamable(path, suffix, stream)
    with contextlib.ExitStack() as files:
        raw = files.enter_context(open_input(path, "capture", stream=stream, stream_flag=STREAM_FLAG))
        if suffix != ".mf4" and not gz and _empty_file(raw):
            raise _no_frames(path)
        binary: BinaryIO = files.enter_context(gzip.GzipFile(fileobj=raw, mode="rb")) if gz else raw
        lines = TextLines(binary) if suffix in TEXT_FORMATS else None
        if suffix == ".csv":
            _check_python_can_csv(path, lines)
        try:
            if lines is not None:
                reader = TEXT_READERS[suffix](lines)
            elif suffix == ".blf":
                reader = _BoundedBLFReader(binary)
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
            yield iter(reader), lines
            _check_complete(path, reader)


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
        first = lines.peek().strip()
    except LineError as exc:
        raise HilError(f"{path}, line {exc.line}: {exc.problem}") from None
    if first.startswith(CSV_HEADER):
        return
    if any(name in first.split(",") for name in ("t_s", "t_us")):
        raise HilError(
            f"{path}: a table of sensor samples, not a capture: make one with hil convert {path.name} -o CAPTURE"
        )
    raise HilError(f"{path}: not a python-can CSV capture (its first line is not {CSV_HEADER})")


def _check_complete(path: Path, reader: object) -> None:
    """After the last frame: python-can's BLF reader stops quietly where a file was cut;
    the file's header says how long it was written (unpacked, for a .blf.gz)."""
    if not isinstance(reader, _BoundedBLFReader):
        return
    written, read = reader.file_size, reader.file.consumed
    if written and read < written:
        raise HilError(
            f"{path}: truncated: {read} of the {written} bytes written; the frames before the cut were used"
        )
    if isinstance(reader, _BoundedBLFReader) and reader.damage:
        (at, why), n = reader.damage[0], len(reader.damage)
        lost = (
            f"about {reader.lost} frame{'s' if reader.lost > 1 else ''} lost"
            if reader.lost
            else "no frame lost"
        )
        raise HilError(
            f"{path}: damaged in {n} place{'s' if n > 1 else ''}, the first at byte {at} ({why}); "
            f"{lost}, every other frame used"
        )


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


def read_capture(path: str | Path, *, stream: bool = False) -> Iterator[can.Message]:
    """The frames of a capture, in order; a file python-can cannot read is one clear error.
    ``stream``: a FIFO or device may be read (no other non-regular file ever is)."""
    count = 0
    with _reader(path, stream) as (frames, lines):
        try:
            for msg in frames:
                count += 1
                yield msg
        except HilError:
            raise
        except Exception as exc:  # struct.error, ValueError, zlib.error, … from the format's parser
            raise _unreadable(path, count, exc, lines) from None
    if not count:
        raise _no_frames(path)


def read_blocks(path: str | Path, size: int = BLOCK_FRAMES, *, stream: bool = False) -> Iterator[FrameBlock]:
    """The frames of a capture as blocks of ``size`` (the last one shorter); ``stream`` as
    :func:`read_capture`."""
    count = 0
    with _reader(path, stream) as (frames, lines):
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
    if not count:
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
