"""A bus node that only listens: decodes every frame and keeps per-frame statistics."""

from __future__ import annotations

import threading

import can
import numpy as np

from hil.icd.codec import Codec
from hil.icd.receiver import Receiver, frames_to_block
from hil.icd.records import RECORD_TYPES
from hil.io.capture import BLOCK_FRAMES


class BusMonitor(can.Listener):
    """A python-can listener that checks each frame (DLC, CRC, SEQ) and times each stream.

    Frames are decoded a block at a time (the compiled decoder's cost per call is then
    spread over thousands of frames); every reader of the results sees them all.
    """

    def __init__(self, codec: Codec, keep: tuple[type, ...] = ()) -> None:
        self._receiver = Receiver(codec)
        self.keep = keep
        self._kept: list[object] = []
        self.first_s: dict[str, float] = {}
        self.last_s: dict[str, float] = {}
        self._pending: list[can.Message] = []
        self._keep_kinds = [RECORD_TYPES.index(t) for t in keep]
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self._pending.append(msg)
            if len(self._pending) >= BLOCK_FRAMES:
                self._decode()

    def _decode(self) -> None:
        if not self._pending:
            return
        dec = self._receiver.accept_block(frames_to_block(self._pending))
        self._pending = []
        for kind in np.unique(dec.kind[dec.kind >= 0]):
            stamps = dec.timestamp_s[dec.kind == kind]
            name = RECORD_TYPES[kind].FRAME
            self.first_s.setdefault(name, float(stamps[0]))
            self.last_s[name] = float(stamps[-1])
        if self._keep_kinds:
            n_values = self._receiver.codec.n_signals
            for i in np.flatnonzero(np.isin(dec.kind, self._keep_kinds)):
                kind = int(dec.kind[i])
                values = dec.values[i, : n_values[kind]].tolist()
                self._kept.append(
                    RECORD_TYPES[kind].from_values(float(dec.timestamp_s[i]), int(dec.seq[i]), values)
                )

    def flush(self) -> None:
        with self._lock:
            self._decode()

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
        n = self.receiver.stats.accepted_by_frame.get(frame, 0)
        span = self.last_s.get(frame, 0.0) - self.first_s.get(frame, 0.0)
        return (n - 1) / span if n > 1 and span > 0 else float("nan")
