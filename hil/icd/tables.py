"""Message layouts compiled into the flat arrays the compiled codec reads.

Whatever a profile came from, decoding a frame is then the same few integer operations:
find the identifier's message, check DLC, CRC and counter, take each signal's bits out of
the frame read as a little- or a big-endian 64-bit word, scale it into the record's unit
and, for a 3-vector in other axes than the board's, rotate it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from hil.icd.crc import CRC_NAMES, CRC_SPEC, CRC_TABLES
from hil.icd.layouts import MessageLayout, SignalLayout, bits_of
from hil.icd.records import MAX_SIGNALS
from hil.offsets import flat_array, offsets

MAX_PARTS = 4  # records one message may carry (a gyro, a magnetometer, two temperatures)
N_STANDARD_IDS = 2048

MSG, N_MSG = offsets(
    "Message", dlc=1, n_parts=1, first_part=1, counter=1, crc_kind=1, crc_byte=1, crc_bytes=1, crc_id_bytes=1
)
PART, N_PART = offsets("Part", kind=1, n_signals=1, summed=1, rotated=1, axes=9)
SIGNAL, N_SIGNAL = offsets(
    "Signal",
    shift=1,
    length=1,
    signed=1,
    big=1,
    scale=1,
    offset=1,
    raw_min=1,
    raw_max=1,
    unit_scale=1,
    unit_offset=1,
)


class CodecTables(NamedTuple):
    """The arrays of one profile, in the order the compiled codec takes them (``*tables``).

    ``std_msg[id]``: the message index of an 11-bit identifier (−1: not ours); ``ext_ids``
    (sorted) and ``ext_msg``: the same for 29-bit ones. ``msgs[m]`` by :data:`MSG`;
    ``parts[p]`` by :data:`PART`; ``signals[p, i]`` by :data:`SIGNAL`, and row
    ``signals[n_parts + m, 0]`` message m's counter (length 0: none) and ``[n_parts + m, 1]``
    its CRC signal."""

    std_msg: np.ndarray
    ext_ids: np.ndarray
    ext_msg: np.ndarray
    msgs: np.ndarray
    parts: np.ndarray
    signals: np.ndarray
    crc_tables: np.ndarray
    crc_spec: np.ndarray


def shift_of(sig: SignalLayout) -> int:
    """Where the signal's least significant bit sits in the frame read as one 64-bit word:
    little-endian (byte 0 lowest) for an Intel signal, big-endian (byte 0 highest) for a
    Motorola one."""
    if not sig.big_endian:
        return sig.start_bit
    msb = 8 * (7 - sig.start_bit // 8) + sig.start_bit % 8  # in the big-endian word
    return msb - sig.length + 1


def _signal_row(sig: SignalLayout | None) -> np.ndarray:
    if sig is None:
        return np.zeros(N_SIGNAL)
    return flat_array(
        SIGNAL,
        shift=shift_of(sig),
        length=sig.length,
        signed=float(sig.signed),
        big=float(sig.big_endian),
        scale=sig.scale,
        offset=sig.offset,
        raw_min=sig.raw_min,
        raw_max=sig.raw_max,
        unit_scale=sig.unit_scale,
        unit_offset=sig.unit_offset,
    )


def compile_tables(messages: list[MessageLayout]) -> CodecTables:
    std_msg = np.full(N_STANDARD_IDS, -1, dtype=np.int64)
    ext = sorted((lay.frame_id, m) for m, lay in enumerate(messages) if lay.extended)
    n_parts = sum(len(lay.parts) for lay in messages)
    msgs = np.zeros((len(messages), N_MSG))
    parts = np.zeros((n_parts, N_PART))
    signals = np.zeros((n_parts + len(messages), MAX_SIGNALS, N_SIGNAL))
    p = 0
    for m, lay in enumerate(messages):
        if not lay.extended:
            std_msg[lay.frame_id] = m
        crc = lay.crc
        msgs[m] = flat_array(
            MSG,
            dlc=lay.dlc,
            n_parts=len(lay.parts),
            first_part=p,
            counter=lay.counter is not None,
            crc_kind=0 if crc is None else 1 + CRC_NAMES.index(crc.kind),
            crc_byte=0 if crc is None else crc.first_byte,
            crc_bytes=0 if crc is None else crc.n_bytes,
            crc_id_bytes=0 if crc is None or not crc.covers_id else (4 if lay.extended else 2),
        )
        signals[n_parts + m, 0] = _signal_row(lay.counter)
        signals[n_parts + m, 1] = _signal_row(None if crc is None else crc.signal)
        for part in lay.parts:
            parts[p] = flat_array(
                PART,
                kind=part.kind,
                n_signals=len(part.signals),
                summed=float(part.combine == "sum"),
                rotated=float(part.rotated),
                axes=np.array(part.axes, dtype=float).ravel(),
            )
            for i, sig in enumerate(part.signals):
                signals[p, i] = _signal_row(sig)
            p += 1
    return CodecTables(
        std_msg,
        np.array([i for i, _ in ext], dtype=np.int64),
        np.array([m for _, m in ext], dtype=np.int64),
        msgs,
        parts,
        signals,
        CRC_TABLES,
        CRC_SPEC,
    )


def overlapping(signals: list[SignalLayout]) -> tuple[str, str] | None:
    """The first two signals that share a bit, if any."""
    seen: dict[int, str] = {}
    for sig in signals:
        for b in bits_of(sig):
            if b in seen:
                return seen[b], sig.name
            seen[b] = sig.name
    return None
