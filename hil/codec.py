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


_CRC8_J1850 = _crc8_table(0x1D)


def crc8_sae_j1850(data: bytes | bytearray, crc: int = 0xFF) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, not reflected, xorout 0xFF."""
    table = _CRC8_J1850
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


def e2e_crc(arbitration_id: int, payload7: bytes | bytearray) -> int:
    """The ICD's CRC: over the 11-bit identifier as little-endian uint16, then bytes 0..6."""
    return crc8_sae_j1850(bytes((arbitration_id & 0xFF, arbitration_id >> 8)) + bytes(payload7[:7]))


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


class Codec:
    """Encodes records to ICD frames and decodes frames to records, per the DBC."""

    def __init__(self, db: cantools.database.Database) -> None:
        self.db = db
        self.layouts = compile_layouts(db)
        self._by_type = {lay.record_type: lay for lay in self.layouts.values()}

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
        word = 0
        saturated = False
        for sig, value in zip(layout.signals, record.values(), strict=True):
            if math.isnan(value):
                raise ValueError(f"{layout.name}.{sig.name}: cannot encode NaN")
            scaled = (value - sig.offset) / sig.scale
            if scaled > sig.raw_max:
                raw, saturated = sig.raw_max, True
            elif scaled < sig.raw_min:
                raw, saturated = sig.raw_min, True
            else:
                raw = round(scaled)
            word |= (raw & ((1 << sig.length) - 1)) << sig.start_bit
        payload = word.to_bytes(SEQ_BYTE, "little") + bytes((record.seq & 0xFF,))
        return payload + bytes((e2e_crc(layout.frame_id, payload),)), saturated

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
        layout = self.layouts.get(arbitration_id)
        if layout is None:
            return RejectReason.UNKNOWN_ID
        if is_extended_id or is_remote_frame or is_error_frame:
            return RejectReason.NOT_DATA
        if len(data) != FRAME_DLC:
            return RejectReason.WRONG_DLC
        if e2e_crc(arbitration_id, data) != data[CRC_BYTE]:
            return RejectReason.BAD_CRC
        word = int.from_bytes(data[:SEQ_BYTE], "little")
        values = []
        for sig in layout.signals:
            raw = (word >> sig.start_bit) & ((1 << sig.length) - 1)
            if sig.signed and raw >> (sig.length - 1):
                raw -= 1 << sig.length
            values.append(raw * sig.scale + sig.offset)
        return layout.record_type.from_values(timestamp_s, data[SEQ_BYTE], values)  # type: ignore[no-any-return]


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


class Receiver:
    """Decodes messages and applies the ICD's SEQ rule, keeping :class:`RxStats`.

    A repeated SEQ rejects the frame; a jump counts the skipped frames as lost and
    the frame itself is used. The first frame of an identifier only sets the SEQ.
    """

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.stats = RxStats()
        self._last_seq: dict[int, int] = {}

    def accept(self, msg: can.Message) -> Record | None:
        self.stats.received += 1
        result = self.codec.decode(
            msg.arbitration_id,
            msg.data,
            msg.timestamp,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame,
        )
        if isinstance(result, RejectReason):
            self.stats.rejected[result.value] += 1
            return None
        last = self._last_seq.get(msg.arbitration_id)
        if last is not None:
            gap = (result.seq - last - 1) & 0xFF
            if gap == 0xFF:  # seq == last
                self.stats.rejected[RejectReason.REPEATED_SEQ.value] += 1
                return None
            if gap:
                self.stats.lost[result.FRAME] += gap
        self._last_seq[msg.arbitration_id] = result.seq
        self.stats.accepted += 1
        self.stats.accepted_by_frame[result.FRAME] += 1
        return result
