"""The codec: a bus profile compiled once, frames to values and back.

The profile (hil.icd.profile; the ICD's own is ``profiles/icd.toml``) is the single source of
identifiers, bit positions, factors, units, axes, counters and CRCs. At load time it becomes
a few flat tables (hil.icd.tables), so decoding a frame costs a handful of integer operations
instead of a general database decode, for the ICD's DBC, a vendor's or a CANopen node's TPDOs
alike. cantools' and canopen's own encoders are the references the tests compare against.

Decoding never raises: a frame that cannot be used returns its :class:`RejectReason`.
"""

from __future__ import annotations

import math
from enum import Enum

import can
import numpy as np

from hil.icd.crc import frame_crc
from hil.icd.layouts import MessageLayout
from hil.icd.records import FRAME_DLC, MAX_SIGNALS, RECORD_TYPES, Record
from hil.icd.tables import MAX_PARTS, MSG, PART, SIGNAL, compile_tables
from hil.jit import jit


class RejectReason(str, Enum):
    """Why a received frame was not used; each is counted, none is raised."""

    UNKNOWN_ID = "unknown_id"  # a frame that is not ours (foreign traffic)
    NOT_DATA = "not_data"  # a remote or error frame, or one of our ids in the other id format
    WRONG_DLC = "wrong_dlc"
    BAD_CRC = "bad_crc"
    REPEATED_SEQ = "repeated_seq"
    OUT_OF_ORDER = "out_of_order"  # a SEQ a little behind the last: a frame that arrived late


# The codes the compiled decoder returns: 0 accepted, else 1 + the index in REJECT_REASONS.
REJECT_REASONS: tuple[RejectReason, ...] = tuple(RejectReason)
R_UNKNOWN_ID, R_NOT_DATA, R_WRONG_DLC, R_BAD_CRC, R_REPEATED_SEQ, R_OUT_OF_ORDER = (
    1 + REJECT_REASONS.index(r) for r in RejectReason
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


# ----------------------------------------------------------------------------- compiled


@jit
def find_message(
    frame_id: int, extended: bool, std_msg: np.ndarray, ext_ids: np.ndarray, ext_msg: np.ndarray
) -> int:
    """The message index of an identifier in its format (11- or 29-bit), −1 if none."""
    if extended:
        j = np.searchsorted(ext_ids, frame_id)
        return ext_msg[j] if j < ext_ids.shape[0] and ext_ids[j] == frame_id else -1
    return std_msg[frame_id] if 0 <= frame_id < std_msg.shape[0] else -1


@jit
def frame_words(data: np.ndarray) -> tuple[int, int]:
    """The 8 data bytes as a little-endian and as a big-endian 64-bit word."""
    le = np.int64(0)
    be = np.int64(0)
    for b in range(FRAME_DLC):
        le |= np.int64(data[b]) << (8 * b)
        be |= np.int64(data[b]) << (8 * (7 - b))
    return le, be


@jit
def raw_of(le: int, be: int, sig: np.ndarray) -> int:
    """A signal's raw integer (two's complement if signed) from the frame's words."""
    shift, length = np.int64(sig[SIGNAL.shift]), np.int64(sig[SIGNAL.length])
    word = be if sig[SIGNAL.big] != 0.0 else le
    raw = (word >> shift) & ((np.int64(1) << length) - 1)
    if sig[SIGNAL.signed] != 0.0 and (raw >> (length - 1)) != 0:
        raw -= np.int64(1) << length
    return raw


@jit
def put_raw(le: int, be: int, sig: np.ndarray, raw: int) -> tuple[int, int]:
    shift, length = np.int64(sig[SIGNAL.shift]), np.int64(sig[SIGNAL.length])
    bits = (np.int64(raw) & ((np.int64(1) << length) - 1)) << shift
    if sig[SIGNAL.big] != 0.0:
        return le, be | bits
    return le | bits, be


@jit
def value_of(raw: int, sig: np.ndarray) -> float:
    return (raw * sig[SIGNAL.scale] + sig[SIGNAL.offset]) * sig[SIGNAL.unit_scale] + sig[SIGNAL.unit_offset]


@jit
def decode_one(
    frame_id: int,
    dlc: int,
    flags: int,
    data: np.ndarray,
    std_msg: np.ndarray,
    ext_ids: np.ndarray,
    ext_msg: np.ndarray,
    msgs: np.ndarray,
    parts: np.ndarray,
    signals: np.ndarray,
    crc_tables: np.ndarray,
    crc_spec: np.ndarray,
    values_out: np.ndarray,
) -> tuple[int, int]:
    """One frame: its message index (−1 if not ours) and reason code (0 if accepted); part
    k's values (in the record's unit and the board's axes) go to ``values_out[k]``."""
    extended = (flags & FLAG_EXTENDED) != 0
    m = find_message(frame_id, extended, std_msg, ext_ids, ext_msg)
    if m < 0:
        other = find_message(frame_id, not extended, std_msg, ext_ids, ext_msg)
        return (other, R_NOT_DATA) if other >= 0 else (-1, R_UNKNOWN_ID)
    if (flags & ~FLAG_EXTENDED) != 0:
        return m, R_NOT_DATA
    msg = msgs[m]
    if dlc != msg[MSG.dlc]:
        return m, R_WRONG_DLC
    le, be = frame_words(data)
    n_parts = int(msg[MSG.n_parts])
    kind_crc = int(msg[MSG.crc_kind])
    if kind_crc != 0:
        crc = frame_crc(
            kind_crc, frame_id, int(msg[MSG.crc_id_bytes]), data, dlc, int(msg[MSG.crc_byte]),
            int(msg[MSG.crc_bytes]), crc_tables, crc_spec,
        )  # fmt: skip
        if crc != raw_of(le, be, signals[parts.shape[0] + m, 1]):
            return m, R_BAD_CRC
    first = int(msg[MSG.first_part])
    for k in range(n_parts):
        part = parts[first + k]
        n = int(part[PART.n_signals])
        if part[PART.summed] != 0.0:
            total = 0.0
            for i in range(n):
                total += value_of(raw_of(le, be, signals[first + k, i]), signals[first + k, i])
            values_out[k, 0] = total
            continue
        for i in range(n):
            values_out[k, i] = value_of(raw_of(le, be, signals[first + k, i]), signals[first + k, i])
        if part[PART.rotated] != 0.0:  # v_board = axes · s
            s0, s1, s2 = values_out[k, 0], values_out[k, 1], values_out[k, 2]
            for r in range(3):
                a = PART.axes + 3 * r
                values_out[k, r] = part[a] * s0 + part[a + 1] * s1 + part[a + 2] * s2
    return m, 0


@jit
def counter_of(m: int, data: np.ndarray, msgs: np.ndarray, parts: np.ndarray, signals: np.ndarray) -> int:
    """Message m's counter in a frame, −1 if it has none."""
    if msgs[m, MSG.counter] == 0.0:
        return -1
    le, be = frame_words(data)
    return raw_of(le, be, signals[parts.shape[0] + m, 0])


ENCODED, SATURATED, REFUSED = 0, 1, 2  # what encode_one did with a frame's values
# A riding record's values kept for its carrier's frames: an emulator's chunk of them (its
# housekeeping comes one frame at a time) and more, in bounded memory.
RIDING_KEPT = 4096


@jit
def _scaled(value: float, sig: np.ndarray) -> float:
    """:func:`value_of` backwards: the raw value (not rounded) of a value."""
    return ((value - sig[SIGNAL.unit_offset]) / sig[SIGNAL.unit_scale] - sig[SIGNAL.offset]) / sig[
        SIGNAL.scale
    ]


@jit
def _raw_for(value: float, sig: np.ndarray) -> tuple[int, bool]:
    """The raw integer nearest a value (halves to even), clamped to the signal's range."""
    scaled = _scaled(value, sig)
    if scaled > sig[SIGNAL.raw_max]:
        return np.int64(sig[SIGNAL.raw_max]), True
    if scaled < sig[SIGNAL.raw_min]:
        return np.int64(sig[SIGNAL.raw_min]), True
    return np.int64(np.rint(scaled)), False


@jit
def encode_one(
    frame_id: int,
    m: int,
    values: np.ndarray,
    seq: int,
    msgs: np.ndarray,
    parts: np.ndarray,
    signals: np.ndarray,
    crc_tables: np.ndarray,
    crc_spec: np.ndarray,
    out: np.ndarray,
) -> int:
    """Message m's data bytes into ``out`` (counter and CRC included) from part k's values
    in ``values[k]``; returns ENCODED, SATURATED (a value was beyond its signal's range and
    is clamped to the range end) or REFUSED (a value is not finite: it has no raw value, and
    ``out`` is left as it was). A summed part (a clock of days and milliseconds) fills its
    signals in order, each with what the ones before left."""
    msg = msgs[m]
    first, n_parts = int(msg[MSG.first_part]), int(msg[MSG.n_parts])
    for k in range(n_parts):
        n = 1 if parts[first + k, PART.summed] != 0.0 else int(parts[first + k, PART.n_signals])
        for i in range(n):
            if not np.isfinite(values[k, i]):
                return REFUSED
    le = np.int64(0)
    be = np.int64(0)
    saturated = False
    s = np.empty(MAX_SIGNALS)
    for k in range(n_parts):
        part, sig = parts[first + k], signals[first + k]
        n = int(part[PART.n_signals])
        if part[PART.summed] != 0.0:
            rest = values[k, 0]
            for i in range(n):
                raw, clipped = _raw_for(rest, sig[i])
                if i < n - 1:  # the coarser signals take whole steps, the last the remainder
                    raw = np.int64(np.floor(_scaled(rest, sig[i])))
                    rest -= value_of(raw, sig[i])
                saturated |= clipped
                le, be = put_raw(le, be, sig[i], raw)
            continue
        for i in range(n):
            s[i] = values[k, i]
        if part[PART.rotated] != 0.0:  # s = axesᵀ · v_board (axes are orthogonal)
            for c in range(3):
                a = PART.axes + c
                s[c] = part[a] * values[k, 0] + part[a + 3] * values[k, 1] + part[a + 6] * values[k, 2]
        for i in range(n):
            raw, clipped = _raw_for(s[i], sig[i])
            saturated |= clipped
            le, be = put_raw(le, be, sig[i], raw)
    if msg[MSG.counter] != 0.0:
        cnt = signals[parts.shape[0] + m, 0]
        le, be = put_raw(le, be, cnt, seq & ((np.int64(1) << np.int64(cnt[SIGNAL.length])) - 1))
    for b in range(FRAME_DLC):
        out[b] = ((le >> (8 * b)) | (be >> (8 * (7 - b)))) & 0xFF
    kind_crc = int(msg[MSG.crc_kind])
    if kind_crc != 0:
        crc = frame_crc(
            kind_crc, frame_id, int(msg[MSG.crc_id_bytes]), out, int(msg[MSG.dlc]), int(msg[MSG.crc_byte]),
            int(msg[MSG.crc_bytes]), crc_tables, crc_spec,
        )  # fmt: skip
        le, be = put_raw(le, be, signals[parts.shape[0] + m, 1], crc)
        for b in range(FRAME_DLC):
            out[b] = ((le >> (8 * b)) | (be >> (8 * (7 - b)))) & 0xFF
    return SATURATED if saturated else ENCODED


@jit
def encode_block(
    frame_id: int,
    m: int,
    values: np.ndarray,
    seqs: np.ndarray,
    msgs: np.ndarray,
    parts: np.ndarray,
    signals: np.ndarray,
    crc_tables: np.ndarray,
    crc_spec: np.ndarray,
    out: np.ndarray,
) -> np.ndarray:
    """:func:`encode_one` for each row of ``values`` (n × MAX_PARTS × MAX_SIGNALS) with its
    counter: the data bytes into ``out`` (n×8), and what became of each."""
    codes = np.zeros(values.shape[0], dtype=np.int64)
    for r in range(values.shape[0]):
        codes[r] = encode_one(
            frame_id, m, values[r], seqs[r], msgs, parts, signals, crc_tables, crc_spec, out[r]
        )
    return codes


# ----------------------------------------------------------------------------- the codec


class Codec:
    """Encodes records to a profile's frames and decodes its frames to records.

    A message carrying several records (a vendor's IMU frame with the rate and the
    temperature) is sent with its first record; the others ride in it at the values last
    encoded for them (zero before any): encode a riding record before the frames it rides in.
    """

    def __init__(self, messages: list[MessageLayout], name: str = "icd", db: object = None) -> None:
        self.name = name
        self.db = db  # the cantools database the messages came from (None for a CANopen node)
        self.messages = messages
        self.layouts = {lay.frame_id: lay for lay in messages}
        self.tables = compile_tables(messages)
        self.max_parts = max((len(lay.parts) for lay in messages), default=1)
        # record type → (message index, part index in it); n_signals[kind]: values its record has
        self._carrier: dict[type, tuple[int, int]] = {}
        self.n_signals = np.array([_n_values(t) for t in RECORD_TYPES], dtype=np.int64)
        for m, lay in enumerate(messages):
            for k, part in enumerate(lay.parts):
                self._carrier.setdefault(part.record_type, (m, k))
        self._riding: dict[
            tuple[int, int], tuple[np.ndarray, np.ndarray]
        ] = {}  # (message, part): stamps, values

    def carries(self, record_type: type) -> bool:
        return record_type in self._carrier

    def saturation(self, record_type: type) -> float:
        """The smallest magnitude at either end of the ranges of a record's signals, in its
        unit: beyond it a board may have clipped the reading (inf if the profile lacks it)."""
        if not self.carries(record_type):
            return math.inf
        m, k = self._carrier[record_type]
        return min(s.magnitude_limit for s in self.messages[m].parts[k].signals)

    def message_of(self, record_type: type) -> MessageLayout:
        return self.messages[self._carrier[record_type][0]]

    def frame_id(self, record_type: type) -> int:
        return self.message_of(record_type).frame_id

    def frame_name(self, frame_id: int) -> str:
        """The message name of an identifier, or its hex for a frame not ours."""
        layout = self.layouts.get(frame_id)
        return layout.name if layout is not None else hex(frame_id)

    def message_index(self, frame_id: int, extended: bool) -> int:
        t = self.tables
        return int(find_message(frame_id_or_unknown(frame_id), extended, t.std_msg, t.ext_ids, t.ext_msg))

    # -- encoding

    def rides(self, record_type: type) -> bool:
        """Whether the record rides in another's frames (it is not its message's first)."""
        return record_type in self._carrier and self._carrier[record_type][1] != 0

    def _encode_rows(
        self, record_type: type, stamps_s: np.ndarray, values: np.ndarray, seqs: np.ndarray
    ) -> tuple[MessageLayout, np.ndarray, np.ndarray] | None:
        """Message rows for a block of one record's values: a riding record's values are kept
        (with their stamps) for the frames of its message's first record, each of which
        carries the latest of them at or before its own stamp (the earliest known before)."""
        m, k = self._carrier[record_type]
        lay = self.messages[m]
        n, width = values.shape
        if k != 0:  # kept, stamped, for its carrier's frames (the last RIDING_KEPT at least)
            stamps_before, values_before = self._riding.get((m, k), (np.empty(0), np.empty((0, width))))
            keep = max(0, RIDING_KEPT - n)
            self._riding[(m, k)] = (
                np.concatenate([stamps_before[len(stamps_before) - keep :], stamps_s]),
                np.concatenate([values_before[len(values_before) - keep :], values]),
            )
            return None
        rows = np.zeros((n, MAX_PARTS, MAX_SIGNALS))
        rows[:, 0, :width] = values
        for (mm, kk), (stamps, kept) in self._riding.items():
            if mm == m and len(stamps):
                at = np.maximum(np.searchsorted(stamps, stamps_s, side="right") - 1, 0)
                rows[:, kk, : kept.shape[1]] = kept[at]
        data = np.empty((n, FRAME_DLC), dtype=np.uint8)
        t = self.tables
        codes = encode_block(
            lay.frame_id, m, rows, seqs, t.msgs, t.parts, t.signals, t.crc_tables, t.crc_spec, data
        )
        return lay, data, codes

    def encode(self, record: Record) -> tuple[bytes, bool]:
        """The data bytes of ``record`` (counter and CRC included) and whether a value saturated.

        Values are rounded to the nearest step; a value outside the signal's range is
        clamped to the range end. A value that is not finite raises ValueError: it has no
        raw value, and no frame may carry one (ICD).
        """
        lay = self.message_of(type(record))
        values = np.array([record.values()], dtype=float)
        for name, value in zip(self._value_names(type(record)), values[0], strict=False):
            if not math.isfinite(value):
                raise ValueError(f"{lay.name}.{name}: cannot encode {value}")
        done = self._encode_rows(
            type(record), np.array([record.timestamp_s]), values, np.array([record.seq], dtype=np.int64)
        )
        if done is None:
            return b"", False
        lay, data, codes = done
        return data[0, : lay.dlc].tobytes(), bool(codes[0] == SATURATED)

    def encode_many(
        self, record_type: type, stamps_s: np.ndarray, values: np.ndarray, seq: int | np.ndarray
    ) -> tuple[list[can.Message], np.ndarray]:
        """Frames of one kind from rows of values, the counter counting on from ``seq`` (or
        one per row), and whether each saturated: :meth:`to_message` for many at once. A
        value that is not finite raises ValueError, naming the signal and the row. The counter
        is taken modulo its message's counter width. A record
        riding in another's message gives no frames (its values go into that one's), nor does
        one the profile has no message for."""
        n = len(stamps_s)
        if not n or not self.carries(record_type):  # none, or the profile has no message for it
            return [], np.zeros(n, dtype=bool)
        values = np.ascontiguousarray(values, dtype=float).reshape(n, -1)
        seqs = np.asarray(seq, dtype=np.int64) if np.ndim(seq) else seq + np.arange(n, dtype=np.int64)
        bad = ~np.isfinite(values)
        if bad.any():
            r, col = (int(i) for i in np.argwhere(bad)[0])
            lay = self.message_of(record_type)
            raise ValueError(
                f"{lay.name}.{self._value_names(record_type)[col]}: cannot encode {values[r, col]} (row {r})"
            )
        done = self._encode_rows(record_type, np.asarray(stamps_s, dtype=float), values, seqs)
        if done is None:
            return [], np.zeros(n, dtype=bool)
        lay, data, codes = done
        raw, fid, ext, dlc = data.tobytes(), lay.frame_id, lay.extended, lay.dlc
        msgs = [
            can.Message(timestamp=t, arbitration_id=fid, is_extended_id=ext, data=raw[8 * i : 8 * i + dlc])
            for i, t in enumerate(stamps_s.tolist())
        ]
        return msgs, codes == SATURATED

    def to_message(self, record: Record) -> tuple[can.Message, bool]:
        """A python-can message carrying ``record``, timestamped with its ``timestamp_s``."""
        data, saturated = self.encode(record)
        lay = self.message_of(type(record))
        msg = can.Message(
            timestamp=record.timestamp_s, arbitration_id=lay.frame_id, is_extended_id=lay.extended, data=data
        )
        return msg, saturated

    def _value_names(self, record_type: type) -> list[str]:
        m, k = self._carrier[record_type]
        return [s.name for s in self.messages[m].parts[k].signals]

    # -- decoding

    def decode_all(
        self,
        arbitration_id: int,
        data: bytes | bytearray,
        timestamp_s: float,
        *,
        is_extended_id: bool = False,
        is_remote_frame: bool = False,
        is_error_frame: bool = False,
    ) -> list[Record] | RejectReason:
        """The records a frame carries, or why it cannot be used. Never raises."""
        flags = flag_bits(is_extended_id, is_remote_frame, is_error_frame)
        data8 = frame_bytes(data)
        values = np.zeros((MAX_PARTS, MAX_SIGNALS))
        raw = np.frombuffer(data8, np.uint8)
        m, reason = decode_one(
            frame_id_or_unknown(arbitration_id), len(data), flags, raw, *self.tables, values
        )
        if reason:
            return REJECT_REASONS[reason - 1]
        return self.records_of(m, values, timestamp_s, counter_of(m, raw, *self.tables[3:6]))

    def decode(
        self, arbitration_id: int, data: bytes | bytearray, timestamp_s: float, **flags: bool
    ) -> Record | RejectReason:
        """The (first) record a frame carries, or why it cannot be used. Never raises."""
        out = self.decode_all(arbitration_id, data, timestamp_s, **flags)
        return out if isinstance(out, RejectReason) else out[0]

    def records_of(self, m: int, values: np.ndarray, timestamp_s: float, seq: int) -> list[Record]:
        """Message m's records from its decoded values (one row per part)."""
        return [
            part.record_type.from_values(
                timestamp_s, max(seq, 0), values[k, : self.n_signals[part.kind]].tolist()
            )
            for k, part in enumerate(self.messages[m].parts)
        ]


def _n_values(record_type: type) -> int:
    return len(record_type.from_values(0.0, 0, [0.0] * MAX_SIGNALS).values())
