"""The DBC's messages checked against the ICD's framing and compiled into signal layouts."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cantools

from hil.errors import DbcError
from hil.icd.records import CRC_BYTE, FRAME_DLC, RECORD_TYPES, SEQ_BYTE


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
