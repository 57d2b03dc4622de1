"""Frames of one bus profile re-encoded into another's (``hil replay --to-bus --to-profile``):
a capture in one dialect played to a flight computer that speaks another."""

from __future__ import annotations

import can
import numpy as np

from hil.icd.codec import Codec
from hil.icd.receiver import Receiver, frames_to_block
from hil.icd.records import RECORD_TYPES, AttQuat, AttRate, AttStatus, Kind

ESTIMATES = (AttQuat, AttRate, AttStatus)  # the replay publishes its own


class Reencoder:
    """Decodes each frame by ``source`` and encodes each record it carries by ``target``, with
    a counter of its own per record (the source's may have another width). A record the
    target has no message for is dropped, as are estimates (``keep_estimates`` keeps them)."""

    def __init__(self, source: Codec, target: Codec, *, keep_estimates: bool = False) -> None:
        self.receiver = Receiver(source)
        self.target = target
        self._drop = frozenset(Kind[t.FRAME] for t in ESTIMATES) if not keep_estimates else frozenset()
        self._seq = np.zeros(len(RECORD_TYPES), dtype=np.int64)

    def frames(self, msg: can.Message) -> list[can.Message]:
        dec = self.receiver.accept_block(frames_to_block([msg]))
        # a record riding in another's frame goes first, so that frame carries it
        rows = sorted(range(len(dec)), key=lambda r: dec.kind[r] < 0 or not self._rides(int(dec.kind[r])))
        out: list[can.Message] = []
        for r in rows:
            kind = int(dec.kind[r])
            if kind < 0 or kind in self._drop or not self.target.carries(RECORD_TYPES[kind]):
                continue
            rtype = RECORD_TYPES[kind]
            n = int(self.target.n_signals[kind])
            msgs, _ = self.target.encode_many(
                rtype, dec.timestamp_s[r : r + 1], dec.values[r : r + 1, :n], int(self._seq[kind])
            )
            self._seq[kind] += 1
            for m in msgs:
                m.channel = msg.channel
            out += msgs
        return out

    def _rides(self, kind: int) -> bool:
        return self.target.carries(RECORD_TYPES[kind]) and self.target.rides(RECORD_TYPES[kind])
