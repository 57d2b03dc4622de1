"""The ICD's messages as typed records, and the framing every message shares."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar

FRAME_DLC = 8
SEQ_BYTE = 6
CRC_BYTE = 7
MAX_SIGNALS = 4  # payload signals per frame in the ICD

Vec3 = tuple[float, float, float]

# OBC_TIME's MISSION_TIME is uint48 microseconds (8.9 years): no mission time can lie beyond it,
# so no run, and no span of one, is longer.
MAX_MISSION_S = (2**48 - 1) * 1e-6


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


class HkStatus(IntEnum):
    """Bits of a board's housekeeping STATUS byte (IntEnum, not IntFlag: numba compiles
    IntEnum members as integers)."""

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


class Mode(IntEnum):
    """ATT_STATUS MODE: the DBC's value table."""

    INIT = 0
    CONVERGING = 1
    TRACKING = 2
    DEGRADED = 3
    FAULT = 4


class Flags(IntEnum):
    """Bits of ATT_STATUS FLAGS."""

    GYRO_STALE = 0x01
    MAG_STALE = 0x02
    MEAS_REJECTED = 0x04
    RESET = 0x08
    MEAS_IMPLAUSIBLE = 0x10
    STATE_INVALID = 0x20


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

# A frame's kind, as the compiled decoder and estimator pass it: its record type's index in
# RECORD_TYPES, named by the DBC message (Kind.GYRO_RATE, ...); −1 is a frame not ours.
Kind = IntEnum("Kind", [(t.FRAME, i) for i, t in enumerate(RECORD_TYPES)])
