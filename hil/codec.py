"""The bus contract in code: the DBC loaded once, frames to typed records and back.

The DBC (``dbc/adcs.dbc``) is the single source of identifiers, bit positions,
factors and ranges. At load time each message's layout is compiled into a few
shifts and masks (the ICD puts every signal in bytes 0..5, SEQ in byte 6 and CRC
in byte 7, little-endian), so decoding a frame costs a handful of integer
operations instead of a general DBC decode. cantools' own decoder is the
reference the tests compare against.

Receiving never raises: a bad frame is counted by :class:`RejectReason`.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import ClassVar

import can
import cantools
import numpy as np

from hil._jit import jit
from hil.errors import DbcError

DEFAULT_DBC = Path(__file__).resolve().parents[1] / "dbc" / "adcs.dbc"
FRAME_DLC = 8
SEQ_BYTE = 6
CRC_BYTE = 7

Vec3 = tuple[float, float, float]

# ----------------------------------------------------------------------------- CRC


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_TABLE = np.array(_crc8_table(0x1D), dtype=np.uint8)


@jit
def crc8_update(crc: int, data: np.ndarray, n: int, table: np.ndarray) -> int:
    """CRC-8/SAE-J1850's register after ``data[:n]`` (poly 0x1D by ``table``, not reflected)."""
    for b in range(n):
        crc = table[crc ^ data[b]]
    return crc


@jit
def e2e_crc_of(frame_id: int, data: np.ndarray, table: np.ndarray) -> int:
    """The ICD's CRC: over the 11-bit identifier as little-endian uint16, then bytes 0..6."""
    crc = table[0xFF ^ (frame_id & 0xFF)]
    crc = table[crc ^ ((frame_id >> 8) & 0xFF)]
    return crc8_update(crc, data, 7, table) ^ 0xFF


def crc8_sae_j1850(data: bytes | bytearray, crc: int = 0xFF) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, not reflected, xorout 0xFF."""
    raw = np.frombuffer(bytes(data), np.uint8)
    return int(crc8_update(crc, raw, len(raw), CRC8_TABLE)) ^ 0xFF


def e2e_crc(arbitration_id: int, payload7: bytes | bytearray) -> int:
    """:func:`e2e_crc_of` for Python callers."""
    return int(e2e_crc_of(arbitration_id, np.frombuffer(bytes(payload7[:7]), np.uint8), CRC8_TABLE))


# ----------------------------------------------------------------------------- records


@dataclass(frozen=True, slots=True)
class ObcTime:
    """The flight computer's clock: ``mission_time_s`` since the scenario's epoch."""

    FRAME: ClassVar[str] = "OBC_TIME"
    timestamp_s: float
    seq: int
    mission_time_s: float

    def values(self) -> tuple[float, ...]:
        return (self.mission_time_s,)

    @classmethod
    def from_values(cls, timestamp_s: float, seq: int, v: list[float]) -> ObcTime:
        return cls(timestamp_s, seq, v[0])


@dataclass(frozen=True, slots=True)
class GyroRate:
    """Raw gyro output in the gyro board's axes, rad/s."""

    FRAME: ClassVar[str] = "GYRO_RATE"
    timestamp_s: float
    seq: int
    rate_rad_s: Vec3

    def values(self) -> tuple[float, ...]:
        return self.rate_rad_s

    @classmethod
    def from_values(cls, timestamp_s: float, seq: int, v: list[float]) -> GyroRate:
        return cls(timestamp_s, seq, (v[0], v[1], v[2]))


@dataclass(frozen=True, slots=True)
class MagField:
    """Raw magnetometer output in the magnetometer board's axes, µT."""

    FRAME: ClassVar[str] = "MAG_FIELD"
    timestamp_s: float
    seq: int
    field_ut: Vec3

    def values(self) -> tuple[float, ...]:
        return self.field_ut

    @classmethod
    def from_values(cls, timestamp_s: float, seq: int, v: list[float]) -> MagField:
        return cls(timestamp_s, seq, (v[0], v[1], v[2]))


class HkStatus:
    """Bits of a board's housekeeping STATUS byte."""

    SATURATED = 0x01
    SELFTEST_FAIL = 0x02
    OVERTEMP = 0x04


@dataclass(frozen=True, slots=True)
class GyroHk:
    """Gyro board housekeeping: temperature (°C) and :class:`HkStatus` bits."""

    FRAME: ClassVar[str] = "GYRO_HK"
    timestamp_s: float
    seq: int
    temp_degc: float
    status: int

    def values(self) -> tuple[float, ...]:
        return (self.temp_degc, self.status)

    @classmethod
    def from_values(cls, timestamp_s: float, seq: int, v: list[float]) -> GyroHk:
        return cls(timestamp_s, seq, v[0], int(v[1]))


@dataclass(frozen=True, slots=True)
class MagHk:
    """Magnetometer board housekeeping: temperature (°C) and :class:`HkStatus` bits."""

    FRAME: ClassVar[str] = "MAG_HK"
    timestamp_s: float
    seq: int
    temp_degc: float
    status: int

    def values(self) -> tuple[float, ...]:
        return (self.temp_degc, self.status)

    @classmethod
    def from_values(cls, timestamp_s: float, seq: int, v: list[float]) -> MagHk:
        return cls(timestamp_s, seq, v[0], int(v[1]))


@dataclass(frozen=True, slots=True)
class AttQuat:
    """Vector part of the estimated unit quaternion ORB → body; q0 ≥ 0 is implied."""

    FRAME: ClassVar[str] = "ATT_QUAT"
    timestamp_s: float
    seq: int
    qv: Vec3

    def values(self) -> tuple[float, ...]:
        return self.qv

    @classmethod
    def from_values(cls, timestamp_s: float, seq: int, v: list[float]) -> AttQuat:
        return cls(timestamp_s, seq, (v[0], v[1], v[2]))

    @property
    def q_orb2b(self) -> tuple[float, float, float, float]:
        x, y, z = self.qv
        return (math.sqrt(max(0.0, 1.0 - x * x - y * y - z * z)), x, y, z)


@dataclass(frozen=True, slots=True)
class AttRate:
    """Estimated absolute angular velocity in body axes, rad/s."""

    FRAME: ClassVar[str] = "ATT_RATE"
    timestamp_s: float
    seq: int
    omega_b_rad_s: Vec3

    def values(self) -> tuple[float, ...]:
        return self.omega_b_rad_s

    @classmethod
    def from_values(cls, timestamp_s: float, seq: int, v: list[float]) -> AttRate:
        return cls(timestamp_s, seq, (v[0], v[1], v[2]))


class Mode:
    INIT = 0
    CONVERGING = 1
    TRACKING = 2
    DEGRADED = 3
    FAULT = 4


class Flags:
    GYRO_STALE = 0x01
    MAG_STALE = 0x02
    MEAS_REJECTED = 0x04
    RESET = 0x08


@dataclass(frozen=True, slots=True)
class AttStatus:
    """Estimate quality: 1-σ attitude (deg) and rate (rad/s), :class:`Mode`, :class:`Flags`."""

    FRAME: ClassVar[str] = "ATT_STATUS"
    timestamp_s: float
    seq: int
    sigma_att_deg: float
    sigma_rate_rad_s: float
    mode: int
    flags: int

    def values(self) -> tuple[float, ...]:
        return (self.sigma_att_deg, self.sigma_rate_rad_s, self.mode, self.flags)

    @classmethod
    def from_values(cls, timestamp_s: float, seq: int, v: list[float]) -> AttStatus:
        return cls(timestamp_s, seq, v[0], v[1], int(v[2]), int(v[3]))


Record = ObcTime | GyroRate | MagField | GyroHk | MagHk | AttQuat | AttRate | AttStatus
RECORD_TYPES: tuple[type, ...] = (ObcTime, GyroRate, MagField, GyroHk, MagHk, AttQuat, AttRate, AttStatus)

# ----------------------------------------------------------------------------- layouts


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """One payload signal: where its raw integer sits and how it scales."""

    name: str
    start_bit: int
    length: int
    signed: bool
    scale: float
    offset: float
    raw_min: int
    raw_max: int


@dataclass(frozen=True, slots=True)
class FrameLayout:
    frame_id: int
    name: str
    signals: tuple[SignalLayout, ...]
    record_type: type
    cycle_time_ms: int | None


def _signal_layout(msg: cantools.database.Message, sig: cantools.database.Signal) -> SignalLayout:
    where = f"{msg.name}.{sig.name}"
    if sig.byte_order != "little_endian":
        raise DbcError(f"DBC signal {where}: expected little-endian (Intel) byte order")
    if sig.start + sig.length > 8 * SEQ_BYTE:
        raise DbcError(
            f"DBC signal {where}: expected to lie in bytes 0..5, ends at bit {sig.start + sig.length}"
        )
    lo_bits = -(1 << (sig.length - 1)) if sig.is_signed else 0
    hi_bits = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    scale, offset = float(sig.scale), float(sig.offset)
    raw_min = (
        lo_bits if sig.minimum is None else max(lo_bits, math.ceil((sig.minimum - offset) / scale - 1e-9))
    )
    raw_max = (
        hi_bits if sig.maximum is None else min(hi_bits, math.floor((sig.maximum - offset) / scale + 1e-9))
    )
    return SignalLayout(sig.name, sig.start, sig.length, sig.is_signed, scale, offset, raw_min, raw_max)


def compile_layouts(db: cantools.database.Database) -> dict[int, FrameLayout]:
    """Check that the DBC has the ICD's framing and compile each known message's layout."""
    by_name = {t.FRAME: t for t in RECORD_TYPES}
    layouts: dict[int, FrameLayout] = {}
    for name, rtype in by_name.items():
        try:
            msg = db.get_message_by_name(name)
        except KeyError:
            raise DbcError(f"DBC: message {name} is missing") from None
        if msg.length != FRAME_DLC or msg.is_extended_frame:
            raise DbcError(f"DBC message {name}: expected a standard 11-bit frame with DLC 8")
        sigs = {s.name: s for s in msg.signals}
        for special, byte in (("SEQ", SEQ_BYTE), ("CRC", CRC_BYTE)):
            s = sigs.pop(special, None)
            if s is None or s.start != 8 * byte or s.length != 8 or s.is_signed:
                raise DbcError(f"DBC message {name}: expected {special} as uint8 in byte {byte}")
        payload = tuple(_signal_layout(msg, s) for s in sorted(sigs.values(), key=lambda s: s.start))
        layouts[msg.frame_id] = FrameLayout(msg.frame_id, name, payload, rtype, msg.cycle_time)
    return layouts


# ----------------------------------------------------------------------------- codec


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
    1 + REJECT_REASONS.index(r) for r in (RejectReason.UNKNOWN_ID, RejectReason.NOT_DATA, RejectReason.WRONG_DLC,
                                          RejectReason.BAD_CRC, RejectReason.REPEATED_SEQ, RejectReason.OUT_OF_ORDER))  # fmt: skip
# A SEQ up to this far behind the last is a late frame (rejected, the last SEQ kept); further
# behind, it is a jump forward after a silence (counted as lost, the frame used).
SEQ_BEHIND = 16
MAX_SIGNALS = 4  # payload signals per frame in the ICD
FLAG_EXTENDED, FLAG_REMOTE, FLAG_ERROR = 1, 2, 4


def flag_bits(is_extended_id: bool, is_remote_frame: bool, is_error_frame: bool) -> int:
    return FLAG_EXTENDED * is_extended_id | FLAG_REMOTE * is_remote_frame | FLAG_ERROR * is_error_frame


def frame_flags(msg: can.Message) -> int:
    return flag_bits(msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame)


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
    accepted); the scaled signal values go to ``values_out``. ``signals[kind, i]`` holds
    (start bit, length, signed, scale, offset) of payload signal i, compiled from the DBC."""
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
        start, length = np.int64(signals[kind, i, 0]), np.int64(signals[kind, i, 1])
        raw = (word >> start) & ((np.int64(1) << length) - 1)
        if signals[kind, i, 2] != 0.0 and (raw >> (length - 1)) != 0:
            raw -= np.int64(1) << length
        values_out[i] = raw * signals[kind, i, 3] + signals[kind, i, 4]
    return kind, 0


@jit
def encode_one(
    frame_id: int,
    kind: int,
    values: np.ndarray,
    seq: int,
    signals: np.ndarray,
    crc_table: np.ndarray,
    out: np.ndarray,
) -> bool:
    """The 8 data bytes of a frame into ``out`` (SEQ and CRC included); returns whether a
    value was beyond its signal's range (it is then clamped to the range end). Values are
    rounded to the nearest step, halves to even."""
    word = np.int64(0)
    saturated = False
    for i in range(values.shape[0]):
        start, length = np.int64(signals[kind, i, 0]), np.int64(signals[kind, i, 1])
        raw_min, raw_max = signals[kind, i, 5], signals[kind, i, 6]
        scaled = (values[i] - signals[kind, i, 4]) / signals[kind, i, 3]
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
    return saturated


@jit
def encode_block(
    frame_id: int,
    kind: int,
    values: np.ndarray,
    first_seq: int,
    signals: np.ndarray,
    crc_table: np.ndarray,
    out: np.ndarray,
) -> np.ndarray:
    """:func:`encode_one` for each row of ``values`` (one frame kind), SEQ counting on from
    ``first_seq``: the data bytes into ``out`` (n×8), whether each saturated."""
    saturated = np.zeros(values.shape[0], dtype=np.bool_)
    for r in range(values.shape[0]):
        saturated[r] = encode_one(frame_id, kind, values[r], first_seq + r, signals, crc_table, out[r])
    return saturated


@jit
def seq_gap(last_seq: np.ndarray, kind: int, seq: int) -> int:
    """The ICD's SEQ rule for an accepted frame: frames lost before it, or −1 if it repeats
    the last SEQ, −2 if it is up to SEQ_BEHIND behind it (out of order); neither is used.
    The first frame of a kind only sets the SEQ."""
    last = last_seq[kind]
    if last >= 0:
        gap = (seq - last - 1) & 0xFF
        if gap == 0xFF:
            return -1
        if gap >= 0xFF - SEQ_BEHIND:
            return -2
    else:
        gap = 0
    last_seq[kind] = seq
    return gap


@jit
def accept_one(
    frame_id: int,
    dlc: int,
    flags: int,
    data: np.ndarray,
    id_kind: np.ndarray,
    signals: np.ndarray,
    n_signals: np.ndarray,
    crc_table: np.ndarray,
    last_seq: np.ndarray,
    values_out: np.ndarray,
) -> tuple[int, int, int]:
    """:func:`decode_one` then :func:`seq_gap`: (kind, reason code, frames lost before it)."""
    kind, reason = decode_one(frame_id, dlc, flags, data, id_kind, signals, n_signals, crc_table, values_out)
    if reason != 0:
        return kind, reason, 0
    gap = seq_gap(last_seq, kind, data[SEQ_BYTE])
    if gap < 0:
        return kind, R_REPEATED_SEQ if gap == -1 else R_OUT_OF_ORDER, 0
    return kind, 0, gap


@jit
def decode_block(
    ids: np.ndarray,
    dlc: np.ndarray,
    flags: np.ndarray,
    data: np.ndarray,
    id_kind: np.ndarray,
    signals: np.ndarray,
    n_signals: np.ndarray,
    crc_table: np.ndarray,
    last_seq: np.ndarray,
    kind_out: np.ndarray,
    reason_out: np.ndarray,
    values_out: np.ndarray,
    lost_out: np.ndarray,
) -> None:
    """:func:`accept_one` over a block of frames (``data`` n×8)."""
    for j in range(ids.shape[0]):
        kind_out[j], reason_out[j], lost_out[j] = accept_one(
            ids[j], dlc[j], flags[j], data[j], id_kind, signals, n_signals, crc_table, last_seq, values_out[j]
        )


class Codec:
    """Encodes records to ICD frames and decodes frames to records, per the DBC."""

    def __init__(self, db: cantools.database.Database) -> None:
        self.db = db
        self.layouts = compile_layouts(db)
        self._by_type = {lay.record_type: lay for lay in self.layouts.values()}
        # The layouts as the compiled decoder's tables.
        self.id_kind = np.full(2048, -1, dtype=np.int64)
        self.signals = np.zeros((len(RECORD_TYPES), MAX_SIGNALS, 7))
        self.n_signals = np.zeros(len(RECORD_TYPES), dtype=np.int64)
        for lay in self.layouts.values():
            kind = RECORD_TYPES.index(lay.record_type)
            self.id_kind[lay.frame_id] = kind
            self.n_signals[kind] = len(lay.signals)
            for i, sig in enumerate(lay.signals):
                self.signals[kind, i] = (sig.start_bit, sig.length, float(sig.signed), sig.scale, sig.offset,
                                         sig.raw_min, sig.raw_max)  # fmt: skip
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

    # -- encoding

    def encode(self, record: Record) -> tuple[bytes, bool]:
        """The 8 data bytes of ``record`` (SEQ and CRC included) and whether a value saturated.

        Values are rounded to the nearest step; a value outside the signal's range is
        clamped to the range end. NaN raises ValueError: it has no raw value.
        """
        layout = self._by_type[type(record)]
        values = record.values()
        for sig, value in zip(layout.signals, values, strict=True):
            if math.isnan(value):
                raise ValueError(f"{layout.name}.{sig.name}: cannot encode NaN")
        out = np.empty(FRAME_DLC, dtype=np.uint8)
        kind = RECORD_TYPES.index(type(record))
        saturated = encode_one(layout.frame_id, kind, np.array(values, dtype=float), record.seq, self.signals,
                               CRC8_TABLE, out)  # fmt: skip
        return out.tobytes(), bool(saturated)

    def encode_many(
        self, record_type: type, stamps_s: np.ndarray, values: np.ndarray, first_seq: int
    ) -> tuple[list[can.Message], np.ndarray]:
        """Frames of one kind from rows of values (NaN-free), SEQ counting on from
        ``first_seq``, and whether each saturated: :meth:`to_message` for many at once."""
        layout = self._by_type[record_type]
        n = len(stamps_s)
        data = np.empty((n, FRAME_DLC), dtype=np.uint8)
        values = np.ascontiguousarray(values, dtype=float).reshape(n, len(layout.signals))
        saturated = encode_block(layout.frame_id, RECORD_TYPES.index(record_type), values, first_seq, self.signals,
                                 CRC8_TABLE, data)  # fmt: skip
        raw = data.tobytes()
        fid = layout.frame_id
        msgs = [can.Message(timestamp=t, arbitration_id=fid, is_extended_id=False, data=raw[8 * i : 8 * i + 8])
                for i, t in enumerate(stamps_s.tolist())]  # fmt: skip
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
        kind, reason = decode_one(arbitration_id, len(data), flags, np.frombuffer(data8, np.uint8), *self.tables,
                                  values)  # fmt: skip
        if reason:
            return REJECT_REASONS[reason - 1]
        record_type = RECORD_TYPES[kind]
        n = int(self.n_signals[kind])
        return record_type.from_values(timestamp_s, data8[SEQ_BYTE], values[:n].tolist())  # type: ignore[no-any-return]


# ----------------------------------------------------------------------------- receiving


@dataclass
class RxStats:
    """Counts kept by a receiver; ``lost`` is inferred from SEQ jumps."""

    received: int = 0
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    lost: Counter[str] = field(default_factory=Counter)
    accepted_by_frame: Counter[str] = field(default_factory=Counter)

    def as_dict(self) -> dict[str, object]:
        return {
            "received": self.received,
            "accepted": self.accepted,
            "rejected": dict(self.rejected),
            "lost": dict(self.lost),
            "accepted_by_frame": dict(self.accepted_by_frame),
        }


@dataclass(frozen=True)
class FrameBlock:
    """Frames as columns: what the compiled decoder takes (see :func:`frames_to_block`)."""

    timestamp_s: np.ndarray  # float64
    ids: np.ndarray  # int64
    dlc: np.ndarray  # int64
    flags: np.ndarray  # int64, FLAG_* bits
    data: np.ndarray  # uint8, n×8, zero-padded

    def __len__(self) -> int:
        return int(self.ids.shape[0])


def frames_to_block(messages: list[can.Message]) -> FrameBlock:
    n = len(messages)
    dlc = np.array([len(m.data) for m in messages], dtype=np.int64)
    if n and (dlc == FRAME_DLC).all():
        payload = b"".join([m.data for m in messages])
    else:
        payload = b"".join([frame_bytes(m.data) for m in messages])
    return FrameBlock(
        np.array([m.timestamp for m in messages], dtype=float),
        np.array([m.arbitration_id for m in messages], dtype=np.int64),
        dlc,
        np.array([frame_flags(m) for m in messages], dtype=np.int64),
        np.frombuffer(payload, np.uint8).reshape(n, FRAME_DLC),
    )


@dataclass(frozen=True)
class DecodedBlock:
    """A decoded :class:`FrameBlock`: per frame its kind (index in RECORD_TYPES, −1 if not
    ours), reason code (0 if accepted) and up to MAX_SIGNALS values."""

    timestamp_s: np.ndarray
    kind: np.ndarray
    reason: np.ndarray
    values: np.ndarray
    seq: np.ndarray

    def __len__(self) -> int:
        return int(self.kind.shape[0])


class Receiver:
    """Decodes messages and applies the ICD's SEQ rule, keeping :class:`RxStats`.

    A repeated SEQ rejects the frame; a jump counts the skipped frames as lost and
    the frame itself is used. The first frame of an identifier only sets the SEQ.
    Frames come one at a time (:meth:`accept`) or as a block (:meth:`accept_block`),
    through the same compiled decoder.
    """

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.stats = RxStats()
        self._last_seq = np.full(len(RECORD_TYPES), -1, dtype=np.int64)
        self._values = np.empty(MAX_SIGNALS)

    def accept(self, msg: can.Message) -> Record | None:
        self.stats.received += 1
        data8 = frame_bytes(msg.data)
        kind, reason, lost = accept_one(msg.arbitration_id, len(msg.data), frame_flags(msg),
                                        np.frombuffer(data8, np.uint8), *self.codec.tables, self._last_seq,
                                        self._values)  # fmt: skip
        if reason:
            self.stats.rejected[REJECT_REASONS[reason - 1].value] += 1
            return None
        record_type = RECORD_TYPES[kind]
        if lost:
            self.stats.lost[record_type.FRAME] += lost
        self.stats.accepted += 1
        self.stats.accepted_by_frame[record_type.FRAME] += 1
        values = self._values[: self.codec.n_signals[kind]].tolist()
        return record_type.from_values(msg.timestamp, data8[SEQ_BYTE], values)  # type: ignore[no-any-return]

    def accept_block(self, block: FrameBlock) -> DecodedBlock:
        n = len(block)
        kind = np.empty(n, np.int64)
        reason = np.empty(n, np.int64)
        values = np.zeros((n, MAX_SIGNALS))
        lost = np.empty(n, np.int64)
        decode_block(block.ids, block.dlc, block.flags, block.data, *self.codec.tables, self._last_seq, kind, reason,
                     values, lost)  # fmt: skip
        s = self.stats
        s.received += n
        ok = reason == 0
        s.accepted += int(ok.sum())
        for code, count in enumerate(np.bincount(reason, minlength=1 + len(REJECT_REASONS))):
            if code and count:
                s.rejected[REJECT_REASONS[code - 1].value] += int(count)
        for k, (count, gone) in enumerate(zip(np.bincount(kind[ok], minlength=len(RECORD_TYPES)),
                                              np.bincount(kind[ok], lost[ok], minlength=len(RECORD_TYPES)),
                                              strict=True)):  # fmt: skip
            if count:
                s.accepted_by_frame[RECORD_TYPES[k].FRAME] += int(count)
            if gone:
                s.lost[RECORD_TYPES[k].FRAME] += int(gone)
        return DecodedBlock(
            block.timestamp_s, np.where(ok, kind, -1), reason, values, block.data[:, SEQ_BYTE]
        )
