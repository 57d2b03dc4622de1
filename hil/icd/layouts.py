"""A bus's messages as plain layouts: where each reading sits in a frame and how it scales.

A bus profile (hil.icd.profile) is compiled into these, whatever it came from (the ICD's DBC,
a vendor's DBC or KCD, a CANopen node's TPDO maps): one :class:`MessageLayout` per
identifier, each carrying one or more :class:`PartLayout` (a record's worth of values: a gyro
reading, a temperature, the mission time) and optionally a counter and a CRC. hil.icd.tables
turns them into the flat arrays the compiled codec reads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hil.icd.records import RECORD_TYPES

IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
Axes = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """One signal: its raw integer's bits and how it becomes a value in the record's unit,
    ``value = (raw · scale + offset) · unit_scale + unit_offset``.

    ``start_bit`` follows cantools (and the DBC): for a little-endian signal its least
    significant bit, for a big-endian one its most significant bit in the DBC's numbering.
    """

    name: str
    start_bit: int
    length: int
    signed: bool
    scale: float
    offset: float
    raw_min: int
    raw_max: int
    big_endian: bool = False
    unit_scale: float = 1.0
    unit_offset: float = 0.0

    def value_of(self, raw: int) -> float:
        return (raw * self.scale + self.offset) * self.unit_scale + self.unit_offset

    @property
    def magnitude_limit(self) -> float:
        """The smallest |value| at either end of the raw range: beyond it a reading may have
        been clipped by the board."""
        return min(abs(self.value_of(self.raw_min)), abs(self.value_of(self.raw_max)))


def bits_of(sig: SignalLayout) -> set[int]:
    """Every bit position ``8·byte + bit`` a signal occupies."""
    if not sig.big_endian:
        return set(range(sig.start_bit, sig.start_bit + sig.length))
    msb = 8 * (sig.start_bit // 8) + (7 - sig.start_bit % 8)
    return {8 * (k // 8) + 7 - k % 8 for k in range(msb, msb + sig.length)}


@dataclass(frozen=True, slots=True)
class PartLayout:
    """A record's values in a message: ``kind`` (hil.icd.records.Kind), its signals in the
    record's order, and for a 3-vector the board axes from the signals (``v_board = axes · s``)."""

    kind: int
    signals: tuple[SignalLayout, ...]
    axes: Axes = IDENTITY
    combine: str = "each"  # "each": one value per signal; "sum": one value, the signals' sum

    @property
    def record_type(self) -> type:
        return RECORD_TYPES[self.kind]  # type: ignore[no-any-return]

    @property
    def rotated(self) -> bool:
        return self.axes != IDENTITY

    @property
    def n_values(self) -> int:
        return 1 if self.combine == "sum" else len(self.signals)


CRC_KINDS = ("crc8-sae-j1850", "crc8-autosar", "crc8-smbus", "crc16-ccitt")


@dataclass(frozen=True, slots=True)
class CrcLayout:
    """A CRC signal (whole bytes) over the message's other bytes in order, after the
    identifier (little-endian, 2 bytes for 11 bits, 4 for 29) when ``covers_id``."""

    signal: SignalLayout
    kind: str
    covers_id: bool = False

    @property
    def first_byte(self) -> int:
        return min(bits_of(self.signal)) // 8

    @property
    def n_bytes(self) -> int:
        return self.signal.length // 8


@dataclass(frozen=True, slots=True)
class MessageLayout:
    """One identifier's frame: its DLC, the parts it carries, its counter and CRC."""

    frame_id: int
    name: str
    dlc: int
    parts: tuple[PartLayout, ...]
    extended: bool = False
    counter: SignalLayout | None = None
    crc: CrcLayout | None = None
    cycle_time_ms: int | None = None

    @property
    def kinds(self) -> tuple[int, ...]:
        return tuple(p.kind for p in self.parts)

    @property
    def record_type(self) -> type:
        """The record type of a message with one part (every ICD message)."""
        if len(self.parts) != 1:
            raise ValueError(f"{self.name} carries {len(self.parts)} records")
        return self.parts[0].record_type

    @property
    def signals(self) -> tuple[SignalLayout, ...]:
        """Every value signal of its parts, in order (not the counter or CRC)."""
        return tuple(s for p in self.parts for s in p.signals)

    @property
    def seq_modulus(self) -> int:
        return 0 if self.counter is None else 1 << self.counter.length


def raw_range(length: int, signed: bool) -> tuple[int, int]:
    if signed:
        return -(1 << (length - 1)), (1 << (length - 1)) - 1
    return 0, (1 << length) - 1


def limited_raw_range(
    length: int, signed: bool, scale: float, offset: float, minimum: float | None, maximum: float | None
) -> tuple[int, int]:
    """The raw range of a signal, narrowed to the database's [minimum, maximum] if it gives one."""
    lo, hi = raw_range(length, signed)
    if scale < 0:  # a negative factor swaps which raw end is the minimum
        minimum, maximum = maximum, minimum
    if minimum is not None:
        lo = max(lo, math.ceil((minimum - offset) / scale - 1e-9))
    if maximum is not None:
        hi = min(hi, math.floor((maximum - offset) / scale + 1e-9))
    return lo, hi
