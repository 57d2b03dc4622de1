"""A bus node that only listens: decodes every frame and keeps per-frame statistics."""

from __future__ import annotations

import threading

import can

from hil.codec import Codec, Receiver


class BusMonitor(can.Listener):
    """A python-can listener that checks each frame (DLC, CRC, SEQ) and times each stream."""

    def __init__(self, codec: Codec, keep: tuple[type, ...] = ()) -> None:
        self.receiver = Receiver(codec)
        self.keep = keep
        self.kept: list[object] = []
        self.first_s: dict[str, float] = {}
        self.last_s: dict[str, float] = {}
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            record = self.receiver.accept(msg)
            if record is not None:
                if isinstance(record, self.keep):
                    self.kept.append(record)
                self.first_s.setdefault(record.FRAME, msg.timestamp)
                self.last_s[record.FRAME] = msg.timestamp

    @property
    def received(self) -> int:
        return self.receiver.stats.received

    def rate_hz(self, frame: str) -> float:
        """Mean rate of one frame stream over the frames seen, from their timestamps."""
        n = self.receiver.stats.accepted_by_frame.get(frame, 0)
        span = self.last_s.get(frame, 0.0) - self.first_s.get(frame, 0.0)
        return (n - 1) / span if n > 1 and span > 0 else float("nan")
