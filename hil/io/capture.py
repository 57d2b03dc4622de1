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

import gc
import io
import math
import struct
import time
import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from itertools import islice
from pathlib import Path

import can
from can.io import blf

from hil.errors import HilError
from hil.icd.receiver import FrameBlock, frames_to_block
from hil.io.mf4 import load_asammdf
from hil.io.textio import read_line  # its bound serves text captures too: candump's longest line is ~170
from hil.io.waiting import wait_until

MAX_PACED_GAP_S = 60.0  # paced replay: a longer gap between stamps is not waited for (paced)
BLOCK_FRAMES = 4096  # big enough to make the per-call cost vanish, small enough to stay in cache
MAX_BLF_OBJECT_BYTES = 16 * 2**20  # a BLF object, packed or unpacked; loggers write 128 KiB containers


class _BoundedLines:
    """A text capture's lines, none longer than hil.io.textio.MAX_LINE_CHARS: python-can's
    text readers take a line whole, so a hostile file of one endless line would be read
    into memory."""

    def __init__(self, file: io.TextIOBase) -> None:
        self._file = file

    def __iter__(self) -> _BoundedLines:
        return self

    def __next__(self) -> str:
        line = read_line(self._file)
        if not line:
            raise StopIteration
        return line

    def __getattr__(self, name: str) -> object:  # close(), closed, … of the file itself
        return getattr(self._file, name)


class _BoundedReads:
    """A binary file that refuses a read of no stated size or of more than
    MAX_BLF_OBJECT_BYTES: python-can's BLF reader reads each object whole, by the size its
    header claims (a size below the header's own reads the rest of the file)."""

    def __init__(self, file: io.BufferedIOBase) -> None:
        self._file = file

    def read(self, size: int = -1) -> bytes:
        if not 0 <= size <= MAX_BLF_OBJECT_BYTES:
            raise blf.BLFParseError(f"an object of {size} bytes at byte {self._file.tell()}")
        return self._file.read(size)

    def __getattr__(self, name: str) -> object:  # tell(), close(), closed, … of the file itself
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

    def __init__(self, path: Path) -> None:
        super().__init__(_BoundedReads(path.open("rb")))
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


def _mf4_reader(path: Path) -> can.MF4Reader:
    """python-can's MF4 reader on the file's path (given a file object, it would read the
    file whole into memory first).

    When a file cannot be opened (a cut or foreign one), asammdf's MDF4 is left half made
    and its ``__del__`` raises, on stderr after our one line: the half-made objects in the
    traceback are closed here (the temporary file they made; their own handles on the
    capture asammdf has closed), and so is the file python-can's reader had opened.
    """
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


@contextmanager
def _reader(path: str | Path) -> Iterator[Iterator[can.Message]]:
    """python-can's reader of a capture, its format's errors turned into one clear line."""
    path = Path(path)
    if not path.is_file():
        raise HilError(f"{path}: no such capture file")
    if path.stat().st_size == 0:
        if path.suffix.lower() == ".mf4":
            raise HilError(
                f"{path}: empty (an MF4 capture is written when its recording stops; a killed one is lost)"
            )
        raise _no_frames(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        _check_python_can_csv(path)
    try:
        if suffix == ".blf":
            reader = _BoundedBLFReader(path)
        elif suffix == ".mf4":
            reader = _mf4_reader(path)
        else:
            reader = can.LogReader(str(path))
    except Exception as exc:  # python-can's readers raise what their format's parser raises
        raise HilError(f"{path}: cannot open capture ({exc})") from None
    if isinstance(getattr(reader, "file", None), io.TextIOBase):
        reader.file = _BoundedLines(reader.file)  # type: ignore[attr-defined]
    with reader:
        yield iter(reader)
        _check_complete(path, reader)


CSV_HEADER = "timestamp,arbitration_id,extended,remote,error,dlc,data"  # python-can's CSVWriter


def _check_python_can_csv(path: Path) -> None:
    """A .csv capture is python-can's CSV, whose first line is its header; a table of sensor
    samples (the other CSV this project reads) is said to be one, with what to do."""
    with open(path, encoding="utf-8", errors="replace") as f:
        first = f.readline(4096).strip()
    if first.startswith(CSV_HEADER):
        return
    if any(name in first.split(",") for name in ("t_s", "t_us")):
        raise HilError(
            f"{path}: a table of sensor samples, not a capture: make one with hil convert {path.name} -o CAPTURE"
        )
    raise HilError(f"{path}: not a python-can CSV capture (its first line is not {CSV_HEADER})")


def _check_complete(path: Path, reader: object) -> None:
    """After the last frame: python-can's BLF reader stops quietly where a file was cut;
    the file's header says how long it was written. Damage inside it is said after too."""
    written = getattr(reader, "file_size", 0) if isinstance(reader, can.BLFReader) else 0
    size = path.stat().st_size
    if written and size < written:
        raise HilError(
            f"{path}: truncated: {size} of the {written} bytes written; the frames before the cut were used"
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


def _unreadable(path: str | Path, count: int, exc: Exception) -> HilError:
    return HilError(f"{path}: unreadable after frame {count} ({type(exc).__name__}: {exc})")


def read_capture(path: str | Path) -> Iterator[can.Message]:
    """The frames of a capture, in order; a file python-can cannot read is one clear error."""
    count = 0
    with _reader(path) as frames:
        try:
            for msg in frames:
                count += 1
                yield msg
        except HilError:
            raise
        except Exception as exc:  # struct.error, ValueError, zlib.error, … from the format's parser
            raise _unreadable(path, count, exc) from None
    if not count:
        raise _no_frames(path)


def read_blocks(path: str | Path, size: int = BLOCK_FRAMES) -> Iterator[FrameBlock]:
    """The frames of a capture as blocks of ``size`` (the last one shorter)."""
    count = 0
    with _reader(path) as frames:
        while True:
            batch: list[can.Message] = []
            error = None
            try:
                with _gc_paused():
                    for msg in islice(frames, size):
                        batch.append(msg)
            except Exception as exc:  # as in read_capture: every frame before it is still delivered
                error = _unreadable(path, count + len(batch), exc)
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
