"""The codec: the DBC loaded once, frames to typed records and back.

The DBC (``dbc/adcs.dbc``) is the single source of identifiers, bit positions,
factors and ranges. At load time each message's layout is compiled into a few
shifts and masks (the ICD puts every signal in bytes 0..5, SEQ in byte 6 and CRC
in byte 7, little-endian), so decoding a frame costs a handful of integer
operations instead of a general DBC decode. cantools' own decoder is the
reference the tests compare against.

Decoding never raises: a frame that cannot be used returns its :class:`RejectReason`.
"""

from __future__ import annotations

import math
from enum import Enum
from pathlib import Path

import can
import cantools
import numpy as np

from hil.errors import DbcError
from hil.icd.crc import CRC8_TABLE, e2e_crc_of
from hil.icd.layouts import compile_layouts
from hil.icd.records import CRC_BYTE, FRAME_DLC, MAX_SIGNALS, RECORD_TYPES, SEQ_BYTE, Record
from hil.jit import jit
from hil.offsets import flat_array, offsets
from hil.resources import DEFAULT_DBC

# One payload signal in the compiled decoder's table (from a SignalLayout).
SIGNAL, N_SIGNAL = offsets("Signal", start_bit=1, length=1, signed=1, scale=1, offset=1, raw_min=1, raw_max=1)


class RejectReason(str, Enum):
    """Why a received frame was not used; each is counted, none is raised."""

    UNKNOWN_ID = "unknown_id"  # a frame that is not ours (foreign traffic)
    NOT_DATA = "not_data"  # a remote, error or extended-identifier frame on one of our ids
    WRONG_DLC = "wrong_dlc"
    BAD_CRC = "bad_crc"
    REPEATED_SEQ = "repeated_seq"
    OUT_OF_ORDER = "out_of_order"  # a SEQ a little behind the last: a frame that arrived late


# The codes the compiled decoder returns: 0 accepted, else 1 + the index in REJECT_REASONS.
REJECT_REASONS: tuple[RejectReason, ...] = tuple(RejectReason)
R_UNKNOWN_ID, R_NOT_DATA, R_WRONG_DLC, R_BAD_CRC, R_REPEATED_SEQ, R_OUT_OF_ORDER = (
    1 + REJECT_REASONS.index(r)
    for r in (
        RejectReason.UNKNOWN_ID,
        RejectReason.NOT_DATA,
        RejectReason.WRONG_DLC,
        RejectReason.BAD_CRC,
        RejectReason.REPEATED_SEQ,
        RejectReason.OUT_OF_ORDER,
    )
)
FLAG_EXTENDED, FLAG_REMOTE, FLAG_ERROR = 1, 2, 4
MAX_FRAME_ID = 2**29 - 1  # a CAN identifier has at most 29 bits


def flag_bits(is_extended_id: bool, is_remote_frame: bool, is_error_frame: bool) -> int:
    return FLAG_EXTENDED * is_extended_id | FLAG_REMOTE * is_remote_frame | FLAG_ERROR * is_error_frame


def frame_flags(msg: can.Message) -> int:
    return flag_bits(msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame)


def frame_id_or_unknown(arbitration_id: int) -> int:
    """The identifier, or −1 (not ours) for one no CAN frame can carry: python-can's text
    readers take a hex field of any length, and the compiled decoder takes 64-bit integers."""
    return arbitration_id if 0 <= arbitration_id <= MAX_FRAME_ID else -1


def frame_bytes(data: bytes | bytearray) -> bytes:
    """The first 8 data bytes, zero-padded (the DLC is checked separately)."""
    return bytes(data[:FRAME_DLC]).ljust(FRAME_DLC, b"\0")


@jit
def decode_one(
    frame_id: int,
    dlc: int,
    flags: int,
    data: np.ndarray,
    id_kind: np.ndarray,
    signals: np.ndarray,
    n_signals: np.ndarray,
    crc_table: np.ndarray,
    values_out: np.ndarray,
) -> tuple[int, int]:
    """One frame: its kind (index in RECORD_TYPES, −1 if not ours) and reason code (0 if
    accepted); the scaled signal values go to ``values_out``. ``signals[kind, i]`` is payload
    signal i laid out by :data:`SIGNAL`, compiled from the DBC."""
    kind = id_kind[frame_id] if 0 <= frame_id < id_kind.shape[0] else -1
    if kind < 0:
        return -1, R_UNKNOWN_ID
    if flags != 0:
        return kind, R_NOT_DATA
    if dlc != FRAME_DLC:
        return kind, R_WRONG_DLC
    if e2e_crc_of(frame_id, data, crc_table) != data[CRC_BYTE]:
        return kind, R_BAD_CRC
    word = np.int64(0)
    for b in range(SEQ_BYTE):
        word |= np.int64(data[b]) << (8 * b)
    for i in range(n_signals[kind]):
        start, length = (
            np.int64(signals[kind, i, SIGNAL.start_bit]),
            np.int64(signals[kind, i, SIGNAL.length]),
        )
        raw = (word >> start) & ((np.int64(1) << length) - 1)
        if signals[kind, i, SIGNAL.signed] != 0.0 and (raw >> (length - 1)) != 0:
            raw -= np.int64(1) << length
        values_out[i] = raw * signals[kind, i, SIGNAL.scale] + signals[kind, i, SIGNAL.offset]
    return kind, 0


ENCODED, SATURATED, REFUSED = 0, 1, 2  # what encode_one did with a frame's values


@jit
def encode_one(
    frame_id: int,
    kind: int,
    values: np.ndarray,
    seq: int,
    signals: np.ndarray,
    crc_table: np.ndarray,
    out: np.ndarray,
) -> int:
    """The 8 data bytes of a frame into ``out`` (SEQ and CRC included); returns ENCODED,
    SATURATED (a value was beyond its signal's range and is clamped to the range end) or
    REFUSED (a value is not finite: it has no raw value, and ``out`` is left as it was).
    Values are rounded to the nearest step, halves to even."""
    for i in range(values.shape[0]):
        if not np.isfinite(values[i]):
            return REFUSED
    word = np.int64(0)
    saturated = False
    for i in range(values.shape[0]):
        start, length = (
            np.int64(signals[kind, i, SIGNAL.start_bit]),
            np.int64(signals[kind, i, SIGNAL.length]),
        )
        raw_min, raw_max = signals[kind, i, SIGNAL.raw_min], signals[kind, i, SIGNAL.raw_max]
        scaled = (values[i] - signals[kind, i, SIGNAL.offset]) / signals[kind, i, SIGNAL.scale]
        if scaled > raw_max:
            raw, saturated = np.int64(raw_max), True
        elif scaled < raw_min:
            raw, saturated = np.int64(raw_min), True
        else:
            raw = np.int64(np.rint(scaled))
        word |= (raw & ((np.int64(1) << length) - 1)) << start
    for b in range(SEQ_BYTE):
        out[b] = (word >> (8 * b)) & 0xFF
    out[SEQ_BYTE] = seq & 0xFF
    out[CRC_BYTE] = e2e_crc_of(frame_id, out, crc_table)
    return SATURATED if saturated else ENCODED


@jit
def encode_block(
    frame_id: int,
    kind: int,
    values: np.ndarray,
    seqs: np.ndarray,
    signals: np.ndarray,
    crc_table: np.ndarray,
    out: np.ndarray,
) -> np.ndarray:
    """:func:`encode_one` for each row of ``values`` (one frame kind) with its SEQ: the data
    bytes into ``out`` (n×8), and what became of each (ENCODED, SATURATED, REFUSED)."""
    codes = np.zeros(values.shape[0], dtype=np.int64)
    for r in range(values.shape[0]):
        codes[r] = encode_one(frame_id, kind, values[r], seqs[r], signals, crc_table, out[r])
    return codes


class Codec:
    """Encodes records to ICD frames and decodes frames to records, per the DBC."""

    def __init__(self, db: cantools.database.Database) -> None:
        self.db = db
        self.layouts = compile_layouts(db)
        self._by_type = {lay.record_type: lay for lay in self.layouts.values()}
        # The layouts as the compiled decoder's tables.
        self.id_kind = np.full(2048, -1, dtype=np.int64)
        self.signals = np.zeros((len(RECORD_TYPES), MAX_SIGNALS, N_SIGNAL))
        self.n_signals = np.zeros(len(RECORD_TYPES), dtype=np.int64)
        for lay in self.layouts.values():
            kind = RECORD_TYPES.index(lay.record_type)
            self.id_kind[lay.frame_id] = kind
            self.n_signals[kind] = len(lay.signals)
            for i, sig in enumerate(lay.signals):
                self.signals[kind, i] = flat_array(
                    SIGNAL,
                    start_bit=sig.start_bit,
                    length=sig.length,
                    signed=float(sig.signed),
                    scale=sig.scale,
                    offset=sig.offset,
                    raw_min=sig.raw_min,
                    raw_max=sig.raw_max,
                )
        self.tables = (self.id_kind, self.signals, self.n_signals, CRC8_TABLE)

    @classmethod
    def load(cls, path: str | Path = DEFAULT_DBC) -> Codec:
        try:
            db = cantools.database.load_file(str(path), strict=True)
        except FileNotFoundError:
            raise DbcError(f"{path}: DBC file not found") from None
        except Exception as exc:  # cantools raises several parse error types
            raise DbcError(f"{path}: cannot parse DBC ({exc})") from exc
        return cls(db)  # type: ignore[arg-type]

    def frame_id(self, record_type: type) -> int:
        return self._by_type[record_type].frame_id

    def frame_name(self, frame_id: int) -> str:
        """The DBC message name of an identifier, or its hex for a frame not ours."""
        layout = self.layouts.get(frame_id)
        return layout.name if layout is not None else hex(frame_id)

    # -- encoding

    def encode(self, record: Record) -> tuple[bytes, bool]:
        """The 8 data bytes of ``record`` (SEQ and CRC included) and whether a value saturated.

        Values are rounded to the nearest step; a value outside the signal's range is
        clamped to the range end. A value that is not finite raises ValueError: it has no
        raw value, and no frame may carry one (ICD).
        """
        layout = self._by_type[type(record)]
        values = record.values()
        for sig, value in zip(layout.signals, values, strict=True):
            if not math.isfinite(value):
                raise ValueError(f"{layout.name}.{sig.name}: cannot encode {value}")
        out = np.empty(FRAME_DLC, dtype=np.uint8)
        kind = RECORD_TYPES.index(type(record))
        code = encode_one(
            layout.frame_id, kind, np.array(values, dtype=float), record.seq, self.signals, CRC8_TABLE, out
        )
        return out.tobytes(), code == SATURATED

    def encode_many(
        self, record_type: type, stamps_s: np.ndarray, values: np.ndarray, seq: int | np.ndarray
    ) -> tuple[list[can.Message], np.ndarray]:
        """Frames of one kind from rows of values, SEQ counting on from ``seq`` (or one SEQ
        per row), and whether each saturated: :meth:`to_message` for many at once. A value
        that is not finite raises ValueError, naming the signal and the row."""
        layout = self._by_type[record_type]
        n = len(stamps_s)
        data = np.empty((n, FRAME_DLC), dtype=np.uint8)
        values = np.ascontiguousarray(values, dtype=float).reshape(n, len(layout.signals))
        seqs = np.asarray(seq, dtype=np.int64) if np.ndim(seq) else seq + np.arange(n, dtype=np.int64)
        codes = encode_block(
            layout.frame_id,
            RECORD_TYPES.index(record_type),
            values,
            seqs,
            self.signals,
            CRC8_TABLE,
            data,
        )
        refused = np.flatnonzero(codes == REFUSED)
        if len(refused):
            r = int(refused[0])
            col = int(np.flatnonzero(~np.isfinite(values[r]))[0])
            raise ValueError(
                f"{layout.name}.{layout.signals[col].name}: cannot encode {values[r, col]} (row {r})"
            )
        saturated = codes == SATURATED
        raw = data.tobytes()
        fid = layout.frame_id
        msgs = [
            can.Message(timestamp=t, arbitration_id=fid, is_extended_id=False, data=raw[8 * i : 8 * i + 8])
            for i, t in enumerate(stamps_s.tolist())
        ]
        return msgs, saturated

    def to_message(self, record: Record) -> tuple[can.Message, bool]:
        """A python-can message carrying ``record``, timestamped with its ``timestamp_s``."""
        data, saturated = self.encode(record)
        msg = can.Message(
            timestamp=record.timestamp_s,
            arbitration_id=self._by_type[type(record)].frame_id,
            is_extended_id=False,
            data=data,
        )
        return msg, saturated

    # -- decoding

    def decode(
        self,
        arbitration_id: int,
        data: bytes | bytearray,
        timestamp_s: float,
        *,
        is_extended_id: bool = False,
        is_remote_frame: bool = False,
        is_error_frame: bool = False,
    ) -> Record | RejectReason:
        """The record a frame carries, or why it cannot be used. Never raises."""
        flags = flag_bits(is_extended_id, is_remote_frame, is_error_frame)
        data8 = frame_bytes(data)
        values = np.empty(MAX_SIGNALS)
        kind, reason = decode_one(
            frame_id_or_unknown(arbitration_id),
            len(data),
            flags,
            np.frombuffer(data8, np.uint8),
            *self.tables,
            values,
        )
        if reason:
            return REJECT_REASONS[reason - 1]
        record_type = RECORD_TYPES[kind]
        n = int(self.n_signals[kind])
        return record_type.from_values(timestamp_s, data8[SEQ_BYTE], values[:n].tolist())  # type: ignore[no-any-return]
