"""Receiving: frames as columns, the counter rule, and the counts a receiver keeps."""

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
    counter_of,
    decode_one,
    frame_bytes,
    frame_flags,
    frame_id_or_unknown,
)
from hil.icd.records import FRAME_DLC, MAX_SIGNALS, RECORD_TYPES, Record
from hil.icd.tables import MAX_PARTS, MSG, PART
from hil.jit import jit

# A counter up to this far behind the last is a late frame (rejected, the last kept); further
# behind, it is a jump forward after a silence (counted as lost, the frame used). A counter of
# few bits keeps a quarter of its cycle for this.
SEQ_BEHIND = 16


@jit
def seq_gap(last_seq: np.ndarray, m: int, seq: int, modulus: int) -> int:
    """The ICD's SEQ rule for an accepted frame of message m, for a counter counting modulo
    ``modulus``: frames lost before it, or −1 if it repeats the last counter, −2 if it is up
    to SEQ_BEHIND behind it (out of order); neither is used. The first frame of a message
    only sets the counter."""
    last = last_seq[m]
    if last >= 0:
        gap = (seq - last - 1) % modulus
        if gap == modulus - 1:
            return -1
        if gap >= modulus - 1 - min(SEQ_BEHIND, modulus // 4):
            return -2
    else:
        gap = 0
    last_seq[m] = seq
    return gap


@jit
def accept_one(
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
    last_seq: np.ndarray,
    values_out: np.ndarray,
) -> tuple[int, int, int, int]:
    """:func:`decode_one` then :func:`seq_gap`: (message, reason code, frames lost before
    it, its counter or −1)."""
    m, reason = decode_one(
        frame_id,
        dlc,
        flags,
        data,
        std_msg,
        ext_ids,
        ext_msg,
        msgs,
        parts,
        signals,
        crc_tables,
        crc_spec,
        values_out,
    )
    if reason != 0:
        return m, reason, 0, -1
    seq = counter_of(m, data, msgs, parts, signals)
    if seq < 0:
        return m, 0, 0, -1
    modulus = np.int64(1) << np.int64(signals[parts.shape[0] + m, 0, 1])  # the counter's length
    gap = seq_gap(last_seq, m, seq, modulus)
    if gap < 0:
        return m, R_REPEATED_SEQ if gap == -1 else R_OUT_OF_ORDER, 0, seq
    return m, 0, gap, seq


@jit
def decode_block(
    ids: np.ndarray,
    dlc: np.ndarray,
    flags: np.ndarray,
    data: np.ndarray,
    std_msg: np.ndarray,
    ext_ids: np.ndarray,
    ext_msg: np.ndarray,
    msgs: np.ndarray,
    parts: np.ndarray,
    signals: np.ndarray,
    crc_tables: np.ndarray,
    crc_spec: np.ndarray,
    last_seq: np.ndarray,
    frame_out: np.ndarray,
    msg_out: np.ndarray,
    kind_out: np.ndarray,
    reason_out: np.ndarray,
    values_out: np.ndarray,
    lost_out: np.ndarray,
    seq_out: np.ndarray,
) -> int:
    """:func:`accept_one` over a block of frames (``data`` n×8): one row per record an
    accepted frame carries, one row (kind −1) per frame not used; returns the rows."""
    values = np.zeros((MAX_PARTS, MAX_SIGNALS))
    r = 0
    for j in range(ids.shape[0]):
        m, reason, lost, seq = accept_one(
            ids[j], dlc[j], flags[j], data[j], std_msg, ext_ids, ext_msg, msgs, parts, signals,
            crc_tables, crc_spec, last_seq, values,
        )  # fmt: skip
        n_rows = 1 if reason != 0 else int(msgs[m, MSG.n_parts])
        first = 0 if reason != 0 else int(msgs[m, MSG.first_part])
        for k in range(n_rows):
            frame_out[r], msg_out[r], reason_out[r], lost_out[r], seq_out[r] = j, m, reason, lost, seq
            kind_out[r] = -1 if reason != 0 else int(parts[first + k, PART.kind])
            for i in range(MAX_SIGNALS):
                values_out[r, i] = values[k, i] if reason == 0 else 0.0
            lost = 0  # a frame's losses count once
            r += 1
    return r


@dataclass
class RxStats:
    """Counts kept by a receiver, per frame (not per record); ``lost`` is inferred from
    counter jumps. Keyed by message name."""

    received: int = 0
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    lost: Counter[str] = field(default_factory=Counter)
    accepted_by_frame: Counter[str] = field(default_factory=Counter)  # by message name
    accepted_by_record: Counter[str] = field(default_factory=Counter)  # by record (GYRO_RATE, …)

    def as_dict(self) -> dict[str, object]:
        return {
            "received": self.received,
            "accepted": self.accepted,
            "rejected": dict(self.rejected),
            "lost": dict(self.lost),
            "accepted_by_frame": dict(self.accepted_by_frame),
            "accepted_by_record": dict(self.accepted_by_record),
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
    """A decoded :class:`FrameBlock`, one row per record (a frame carrying two records gives
    two rows, a frame not used one): its frame's index and message (−1 if not ours), kind
    (hil.icd.records.Kind, −1 if not used), reason code (0 if accepted), up to MAX_SIGNALS
    values and the frame's counter (−1 if it has none)."""

    timestamp_s: np.ndarray
    kind: np.ndarray
    reason: np.ndarray
    values: np.ndarray
    seq: np.ndarray
    frame: np.ndarray
    msg: np.ndarray

    def __len__(self) -> int:
        return int(self.kind.shape[0])


class Receiver:
    """Decodes frames by a profile's codec and applies the counter rule, keeping :class:`RxStats`.

    A repeated counter rejects the frame; a jump counts the skipped frames as lost and the
    frame itself is used. The first frame of an identifier only sets the counter. Frames
    come as a block (:meth:`accept_block`; a live bus gives blocks of one), through the same
    compiled decoder.
    """

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.stats = RxStats()
        self._last_seq = np.full(max(1, len(codec.messages)), -1, dtype=np.int64)
        self._names = [lay.name for lay in codec.messages]

    def accept(self, msg: can.Message) -> Record | None:
        """The first record of one frame, or None if it is not used (tools and tests; the
        estimator takes blocks)."""
        records = self.accept_records(msg)
        return records[0] if records else None

    def accept_records(self, msg: can.Message) -> list[Record]:
        """The records of one frame ([] if it is not used)."""
        dec = self.accept_block(frames_to_block([msg]))
        if dec.kind[0] < 0:
            return []
        m = int(dec.msg[0])
        return self.codec.records_of(m, dec.values, float(dec.timestamp_s[0]), int(dec.seq[0]))

    def accept_block(self, block: FrameBlock) -> DecodedBlock:
        n = len(block) * self.codec.max_parts
        frame, msg, kind, reason, lost, seq = (np.empty(n, np.int64) for _ in range(6))
        values = np.zeros((n, MAX_SIGNALS))
        rows = decode_block(
            block.ids, block.dlc, block.flags, block.data, *self.codec.tables, self._last_seq,
            frame, msg, kind, reason, values, lost, seq,
        )  # fmt: skip
        frame, msg, kind, reason, lost, seq, values = (
            a[:rows] for a in (frame, msg, kind, reason, lost, seq, values)
        )
        self._count(len(block), frame, msg, reason, lost, kind)
        return DecodedBlock(block.timestamp_s[frame], kind, reason, values, seq, frame, msg)

    def _count(
        self,
        n: int,
        frame: np.ndarray,
        msg: np.ndarray,
        reason: np.ndarray,
        lost: np.ndarray,
        kind: np.ndarray,
    ) -> None:
        s = self.stats
        for k, count in enumerate(np.bincount(kind[kind >= 0], minlength=len(RECORD_TYPES))):
            if count:
                s.accepted_by_record[RECORD_TYPES[k].FRAME] += int(count)
        s.received += n
        first = np.ones(len(frame), dtype=bool)
        first[1:] = frame[1:] != frame[:-1]  # one row per frame for the counts
        ok = first & (reason == 0)
        s.accepted += int(ok.sum())
        for code, count in enumerate(np.bincount(reason[first], minlength=1 + len(REJECT_REASONS))):
            if code and count:
                s.rejected[REJECT_REASONS[code - 1].value] += int(count)
        n_msgs = len(self._names)
        for m, (count, gone) in enumerate(
            zip(
                np.bincount(msg[ok], minlength=n_msgs),
                np.bincount(msg[ok], lost[ok], minlength=n_msgs),
                strict=True,
            )
        ):
            if count:
                s.accepted_by_frame[self._names[m]] += int(count)
            if gone:
                s.lost[self._names[m]] += int(gone)
