"""A bus node that only listens: decodes every frame and keeps per-frame statistics."""

from __future__ import annotations

import math
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field

import can
import numpy as np

from hil.icd.codec import REJECT_REASONS, Codec
from hil.icd.receiver import Receiver, frames_to_block
from hil.icd.records import RECORD_TYPES, Kind, Record
from hil.io.capture import BLOCK_FRAMES

RATE_WINDOW_S = 5.0  # the recent window a stream's rate is measured over


@dataclass(frozen=True)
class FrameStats:
    """One identifier's counts as a :class:`BusMonitor` saw them.

    ``received`` counts every frame on the identifier, rejected ones included; ``rate_hz``
    is their rate over the recent window (NaN with fewer than two frames in it),
    ``mean_rate_hz`` over the whole run; ``lost`` the frames inferred from SEQ jumps;
    ``rejected`` the frames not used, by :class:`RejectReason` value; ``last`` the last
    accepted frame's record.
    """

    frame: str
    frame_id: int
    received: int = 0
    accepted: int = 0
    lost: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    rate_hz: float = math.nan
    mean_rate_hz: float = math.nan
    last: Record | None = None


@dataclass(frozen=True)
class MonitorSnapshot:
    """Every identifier of RECORD_TYPES (in that order) and the bus's totals at one moment.

    ``foreign`` counts frames whose identifier is not in the DBC; ``window_s`` is the window
    the rates are measured over, ``elapsed_s`` the wall time the caller had listened.
    """

    frames: tuple[FrameStats, ...]
    received: int
    foreign: int
    window_s: float
    elapsed_s: float


def rate_of(stamps_s: list[float]) -> float:
    """Frames per second of a stream from its timestamps: (n − 1) / span, NaN below two."""
    if len(stamps_s) < 2:
        return math.nan
    span = max(stamps_s) - min(stamps_s)
    return (len(stamps_s) - 1) / span if span > 0 else math.nan


def record_label(message: str, record_type: type) -> str:
    """How a record is named in a snapshot: the ICD's message name, or the record and the
    profile's message that carries it (``GYRO_RATE (IMU_GYRO)``)."""
    return record_type.FRAME if message == record_type.FRAME else f"{record_type.FRAME} ({message})"


class BusMonitor(can.Listener):
    """A python-can listener that checks each frame (DLC, CRC, SEQ) and times each stream.

    Frames are decoded a block at a time (the compiled decoder's cost per call is then
    spread over thousands of frames); every reader of the results sees them all. Besides the
    receiver's counts it keeps, per identifier, the frames received and rejected (by reason),
    the last decoded record and the recent timestamps (:meth:`snapshot`).
    """

    def __init__(self, codec: Codec, keep: tuple[type, ...] = (), window_s: float = RATE_WINDOW_S) -> None:
        self._receiver = Receiver(codec)
        # a message's first record's kind: where a rejected frame of it is counted
        self._first_kind = np.array([lay.parts[0].kind for lay in codec.messages] or [-1], dtype=np.int64)
        self.keep = keep
        self.window_s = window_s
        self._kept: list[object] = []
        self.first_s: dict[str, float] = {}
        self.last_s: dict[str, float] = {}
        self._pending: list[can.Message] = []
        self._keep_kinds = [Kind[t.FRAME] for t in keep]
        self._lock = threading.Lock()
        n = len(RECORD_TYPES)
        self._received_by_kind = np.zeros(n, np.int64)
        self._rejected_by_kind: list[Counter[str]] = [Counter() for _ in range(n)]
        self._span_s: list[tuple[float, float] | None] = [None] * n  # first, last frame on the id
        self._recent_s: list[deque[float]] = [deque() for _ in range(n)]
        self._last: list[Record | None] = [None] * n
        self._foreign = 0
        self._clock: tuple[float, float] | None = None  # (newest timestamp, monotonic then)

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self._pending.append(msg)
            if len(self._pending) >= BLOCK_FRAMES:
                self._decode()

    def warm_up(self) -> None:
        """Compile the block decoder now (an empty block), not at the first frames."""
        with self._lock:
            self._receiver.accept_block(frames_to_block([]))

    def _decode(self) -> None:
        if not self._pending:
            return
        block = frames_to_block(self._pending)
        dec = self._receiver.accept_block(block)
        self._pending = []
        for kind in np.unique(dec.kind[dec.kind >= 0]):
            stamps = dec.timestamp_s[dec.kind == kind]
            name = RECORD_TYPES[kind].FRAME
            self.first_s.setdefault(name, float(stamps[0]))
            self.last_s[name] = float(stamps[-1])
        self._tally(dec.msg, dec.timestamp_s, dec.reason, dec.kind, dec.values, dec.seq)
        if self._keep_kinds:
            n_values = self._receiver.codec.n_signals
            for i in np.flatnonzero(np.isin(dec.kind, self._keep_kinds)):
                kind = int(dec.kind[i])
                values = dec.values[i, : n_values[kind]].tolist()
                self._kept.append(
                    RECORD_TYPES[kind].from_values(float(dec.timestamp_s[i]), int(dec.seq[i]), values)
                )

    def _tally(
        self,
        msgs: np.ndarray,
        stamps_s: np.ndarray,
        reason: np.ndarray,
        accepted_kind: np.ndarray,
        values: np.ndarray,
        seq: np.ndarray,
    ) -> None:
        """The per-identifier counts, recent timestamps and last records of a decoded block."""
        first_kind = self._first_kind
        kind = np.where(msgs >= 0, first_kind[np.maximum(msgs, 0)], -1)
        kind = np.where(accepted_kind >= 0, accepted_kind, kind)
        self._foreign += int((kind < 0).sum())
        self._received_by_kind += np.bincount(kind[kind >= 0], minlength=len(RECORD_TYPES))
        for k in np.unique(kind[kind >= 0]).tolist():
            on_id = kind == k
            stamps = stamps_s[on_id]
            span = self._span_s[k]
            self._span_s[k] = (span[0] if span else float(stamps.min()), float(stamps.max()))
            self._recent_s[k].extend(stamps.tolist())
            for code, count in Counter(reason[on_id & (reason != 0)].tolist()).items():
                self._rejected_by_kind[k][REJECT_REASONS[code - 1].value] += count
            used = np.flatnonzero(accepted_kind == k)
            if used.size:
                i = int(used[-1])
                n_values = int(self._receiver.codec.n_signals[k])
                self._last[k] = RECORD_TYPES[k].from_values(
                    float(stamps_s[i]), int(seq[i]), values[i, :n_values].tolist()
                )
        if len(stamps_s):
            newest = float(stamps_s.max())
            self._clock = (newest, time.monotonic())
            for recent in self._recent_s:  # bounded: nothing older than the window is kept
                while recent and recent[0] < newest - self.window_s:
                    recent.popleft()

    def flush(self) -> None:
        with self._lock:
            self._decode()

    def snapshot(self, elapsed_s: float = math.nan) -> MonitorSnapshot:
        """Every frame so far, counted per identifier; the rates over the last ``window_s``
        of the frames' clock (their newest timestamp carried on by the wall time since it
        was decoded, so a stream that stops ages out of the window even on a silent bus).
        ``elapsed_s``: how long the caller has listened, carried in the snapshot."""
        with self._lock:
            self._decode()
            now = time.monotonic()
            now_s = self._clock[0] + (now - self._clock[1]) if self._clock else math.nan
            stats = self._receiver.stats
            frames = []
            codec = self._receiver.codec
            for k, rtype in enumerate(RECORD_TYPES):
                if not codec.carries(rtype):  # a profile without estimates, or without a clock
                    continue
                name = codec.message_of(rtype).name
                label = record_label(name, rtype)
                recent = [t for t in self._recent_s[k] if t > now_s - self.window_s]
                span = self._span_s[k]
                received = int(self._received_by_kind[k])
                mean = (received - 1) / (span[1] - span[0]) if span and span[1] > span[0] else math.nan
                frames.append(
                    FrameStats(
                        frame=label,
                        frame_id=codec.frame_id(rtype),
                        received=received,
                        accepted=stats.accepted_by_frame.get(name, 0),
                        lost=stats.lost.get(name, 0),
                        rejected=dict(self._rejected_by_kind[k]),
                        rate_hz=rate_of(recent),
                        mean_rate_hz=mean,
                        last=self._last[k],
                    )
                )
            return MonitorSnapshot(tuple(frames), stats.received, self._foreign, self.window_s, elapsed_s)

    @property
    def receiver(self) -> Receiver:
        """The receiver, with every frame so far decoded (its ``stats``)."""
        self.flush()
        return self._receiver

    @property
    def kept(self) -> list[object]:
        self.flush()
        return self._kept

    @property
    def received(self) -> int:
        return self.receiver.stats.received

    def rate_hz(self, frame: str) -> float:
        """Mean rate of one frame stream over the frames seen, from their timestamps."""
        n = self.receiver.stats.accepted_by_record.get(frame, 0)
        span = self.last_s.get(frame, 0.0) - self.first_s.get(frame, 0.0)
        return (n - 1) / span if n > 1 and span > 0 else float("nan")
