"""Receiving: frames as columns, the ICD's SEQ rule, and the counts a receiver keeps."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import can
import numpy as np

from hil.icd.codec import (
    R_OUT_OF_ORDER,
    R_REPEATED_SEQ,
    REJECT_REASONS,
    Codec,
    decode_one,
    frame_bytes,
    frame_flags,
    frame_id_or_unknown,
)
from hil.icd.records import FRAME_DLC, MAX_SIGNALS, RECORD_TYPES, SEQ_BYTE, Record
from hil.jit import jit

# A SEQ up to this far behind the last is a late frame (rejected, the last SEQ kept); further
# behind, it is a jump forward after a silence (counted as lost, the frame used).
SEQ_BEHIND = 16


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


def _frame_ids(messages: list[can.Message]) -> np.ndarray:
    ids = [m.arbitration_id for m in messages]
    try:
        return np.array(ids, dtype=np.int64)  # beyond 29 bits, the decoder's bound check says not ours
    except OverflowError:  # beyond 64 bits
        return np.array([frame_id_or_unknown(i) for i in ids], dtype=np.int64)


def frames_to_block(messages: list[can.Message]) -> FrameBlock:
    n = len(messages)
    dlc = np.array([len(m.data) for m in messages], dtype=np.int64)
    if n and (dlc == FRAME_DLC).all():
        payload = b"".join([m.data for m in messages])
    else:
        payload = b"".join([frame_bytes(m.data) for m in messages])
    return FrameBlock(
        np.array([m.timestamp for m in messages], dtype=float),
        _frame_ids(messages),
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
        kind, reason, lost = accept_one(
            frame_id_or_unknown(msg.arbitration_id),
            len(msg.data),
            frame_flags(msg),
            np.frombuffer(data8, np.uint8),
            *self.codec.tables,
            self._last_seq,
            self._values,
        )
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
        decode_block(
            block.ids,
            block.dlc,
            block.flags,
            block.data,
            *self.codec.tables,
            self._last_seq,
            kind,
            reason,
            values,
            lost,
        )
        s = self.stats
        s.received += n
        ok = reason == 0
        s.accepted += int(ok.sum())
        for code, count in enumerate(np.bincount(reason, minlength=1 + len(REJECT_REASONS))):
            if code and count:
                s.rejected[REJECT_REASONS[code - 1].value] += int(count)
        for k, (count, gone) in enumerate(
            zip(
                np.bincount(kind[ok], minlength=len(RECORD_TYPES)),
                np.bincount(kind[ok], lost[ok], minlength=len(RECORD_TYPES)),
                strict=True,
            )
        ):
            if count:
                s.accepted_by_frame[RECORD_TYPES[k].FRAME] += int(count)
            if gone:
                s.lost[RECORD_TYPES[k].FRAME] += int(gone)
        return DecodedBlock(
            block.timestamp_s, np.where(ok, kind, -1), reason, values, block.data[:, SEQ_BYTE]
        )
