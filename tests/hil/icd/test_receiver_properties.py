"""Properties of the receiver over any sequence of frames: it never raises, and its counts add
up (every frame received is accepted or rejected for one reason, every accepted one counted
under its frame), one frame at a time or a block at a time."""

from __future__ import annotations

import math

import can
from helpers import examples
from hypothesis import given
from hypothesis import strategies as st

from hil.icd.crc import e2e_crc
from hil.icd.profile import icd_codec
from hil.icd.receiver import Receiver, RxStats, frames_to_block

CODEC = icd_codec()
OUR_IDS = sorted(CODEC.layouts)


@st.composite
def frames(draw: st.DrawFn) -> can.Message:
    """A frame as a reader could hand it over: mostly ours with a valid CRC (so that SEQ and
    the values are exercised), else any identifier, length, flags and stamp."""
    frame_id = draw(
        st.one_of(
            st.sampled_from(OUR_IDS),
            st.integers(0, 2**29 - 1),
            st.sampled_from([-1, 2**29, 2**63, 2**64 + OUR_IDS[0], -(2**63) - 1]),
        )
    )
    data = bytearray(draw(st.one_of(st.binary(min_size=8, max_size=8), st.binary(max_size=64))))
    if len(data) >= 8 and 0 <= frame_id <= 0x7FF and draw(st.booleans()):
        data[7] = e2e_crc(frame_id, data[:7])
    flags = draw(st.sampled_from([(False, False, False)] * 3 + [(True, False, False), (False, True, False)]))
    return can.Message(
        timestamp=draw(st.floats()),
        arbitration_id=frame_id,
        is_extended_id=flags[0],
        is_remote_frame=flags[1],
        is_error_frame=draw(st.booleans()) and draw(st.booleans()) and not flags[1],
        data=bytes(data),
        is_fd=len(data) > 8,
        check=False,
    )


def assert_counts_add_up(stats: RxStats, n: int) -> None:
    assert stats.received == n
    assert stats.accepted + sum(stats.rejected.values()) == n
    assert stats.accepted == sum(stats.accepted_by_frame.values())
    # A SEQ jump counts at most 255 lost frames before the frame that made it.
    for name, lost in stats.lost.items():
        assert 0 < lost <= 255 * stats.accepted_by_frame[name]


@examples(200)
@given(st.lists(frames(), max_size=40))
def test_any_frames_one_at_a_time_are_counted_and_never_raise(msgs):
    rx = Receiver(CODEC)
    records = [rx.accept(m) for m in msgs]
    assert_counts_add_up(rx.stats, len(msgs))
    used = [r for r in records if r is not None]
    assert len(used) == rx.stats.accepted
    assert all(math.isfinite(v) for r in used for v in r.values())


@examples(200)
@given(st.lists(st.lists(frames(), max_size=40), max_size=3))
def test_any_frames_a_block_at_a_time_are_counted_and_never_raise(blocks):
    rx = Receiver(CODEC)
    for msgs in blocks:
        decoded = rx.accept_block(frames_to_block(msgs))
        assert len(decoded) == len(msgs)
        used = decoded.kind >= 0
        assert int(used.sum()) == int((decoded.reason == 0).sum())
    assert_counts_add_up(rx.stats, sum(map(len, blocks)))
