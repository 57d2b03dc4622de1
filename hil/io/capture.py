"""Replay: the estimator's code path over a python-can capture (.log, .blf, .asc, .mf4, ...).

Captures are streamed through python-can's readers, never loaded whole: text lines and BLF
objects are bounded here; an MF4 file is given to asammdf by its path, which maps it
(mmap) and reads its records in chunks, and bounds nothing more. By default
as fast as possible, in blocks of frames that the compiled decoder and estimator take
in one call each; ``realtime`` keeps the original timing (python-can's MessageSync),
``speed`` plays at a factor of it against absolute deadlines, and ``to_bus`` also puts
every frame, and the estimates, onto a bus: those go frame by frame, as live.
"""

from __future__ import annotations

import gc
import io
import time
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from itertools import islice
from pathlib import Path

import can
from can.io import blf

from hil.errors import HilError
from hil.icd.receiver import FrameBlock, frames_to_block
from hil.io.mf4 import load_asammdf
from hil.io.textio import read_line  # its bound serves text captures too: candump's longest line is ~170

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


class _BoundedBLFReader(can.BLFReader):
    """python-can's BLF reader with its memory bounded: each container unpacked to at most
    MAX_BLF_OBJECT_BYTES (python-can unpacks it whole, so a zlib bomb of a few hundred kB
    would take gigabytes) and the part of an object carried over to the next container too."""

    def __init__(self, path: Path) -> None:
        super().__init__(_BoundedReads(path.open("rb")))

    def __iter__(self) -> Iterator[can.Message]:
        # python-can 4.6's BLFReader.__iter__, with the two bounds added
        header = blf.OBJ_HEADER_BASE_STRUCT
        while True:
            at = self.file.tell()
            data = self.file.read(header.size)
            if not data:
                break
            signature, _, _, obj_size, obj_type = header.unpack(data)
            if signature != b"LOBJ":
                raise blf.BLFParseError(f"no object at byte {at}")
            obj_data = self.file.read(obj_size - header.size)
            self.file.read(obj_size % 4)  # padding
            if obj_type != blf.LOG_CONTAINER:
                continue
            method, _ = blf.LOG_CONTAINER_STRUCT.unpack_from(obj_data)
            packed = obj_data[blf.LOG_CONTAINER_STRUCT.size :]
            if method == blf.NO_COMPRESSION:
                data = packed
            elif method == blf.ZLIB_DEFLATE:
                data = zlib.decompressobj().decompress(packed, MAX_BLF_OBJECT_BYTES + 1)
            else:
                continue  # a compression python-can does not know either
            if len(data) > MAX_BLF_OBJECT_BYTES:
                raise blf.BLFParseError(
                    f"the container at byte {at} unpacks to more than {MAX_BLF_OBJECT_BYTES} bytes"
                )
            yield from self._parse_container(data)
            if len(self._tail) > MAX_BLF_OBJECT_BYTES:
                raise blf.BLFParseError(
                    f"an object at byte {at} spans more than {MAX_BLF_OBJECT_BYTES} bytes"
                )
        self.stop()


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
    the file's header says how long it was written."""
    written = getattr(reader, "file_size", 0) if isinstance(reader, can.BLFReader) else 0
    size = path.stat().st_size
    if written and size < written:
        raise HilError(
            f"{path}: truncated: {size} of the {written} bytes written; the frames before the cut were used"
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


def paced(messages: Iterator[can.Message], *, realtime: bool, speed: float | None) -> Iterator[can.Message]:
    """The frames at their original timing (``realtime``) or at ``speed`` times it."""
    if realtime:
        yield from can.MessageSync(messages, timestamps=True)
        return
    if speed is None:
        yield from messages
        return
    first: float | None = None
    wall0 = time.monotonic()
    for msg in messages:
        if first is None:
            first = msg.timestamp
        delay = wall0 + (msg.timestamp - first) / speed - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        yield msg
