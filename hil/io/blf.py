"""BLF captures read with their memory bounded and their damage kept local: python-can's
BLF reader, given a file that refuses oversized reads, and containers that fail to inflate
salvaged up to the damage instead of ending the file there.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterator
from contextlib import suppress
from pathlib import Path
from typing import BinaryIO

import can
from can.io import blf

from hil.errors import HilError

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


class BoundedBLFReader(can.BLFReader):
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


def check_complete(path: Path, reader: object) -> None:
    """After the last frame: python-can's BLF reader stops quietly where a file was cut;
    the file's header says how long it was written (unpacked, for a .blf.gz)."""
    if not isinstance(reader, BoundedBLFReader):
        return
    written, read = reader.file_size, reader.file.consumed
    if written and read < written:
        raise HilError(
            f"{path}: truncated: {read} of the {written} bytes written; the frames before the cut were used"
        )
    if reader.damage:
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
