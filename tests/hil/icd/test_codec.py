"""The codec against the ICD's check value, cantools' own decoder, and the SEQ rules."""

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.icd.codec import RejectReason
from hil.icd.crc import crc8_sae_j1850, e2e_crc
from hil.icd.receiver import Receiver
from hil.icd.records import AttQuat, AttRate, AttStatus, GyroHk, GyroRate, MagField, MagHk, ObcTime


def reference_crc8_j1850(data: bytes) -> int:
    """Bit-by-bit CRC-8/SAE-J1850, written straight from its definition."""
    crc = 0xFF
    for byte in data:
        for bit in range(7, -1, -1):
            top = (crc >> 7) & 1
            crc = (crc << 1) & 0xFF
            if top ^ ((byte >> bit) & 1):
                crc ^= 0x1D
    return crc ^ 0xFF


def test_crc8_sae_j1850_check_value():
    assert crc8_sae_j1850(b"123456789") == 0x4B


@given(st.binary(max_size=16))
def test_table_crc_equals_the_bitwise_definition(data):
    assert crc8_sae_j1850(data) == reference_crc8_j1850(data)


def test_e2e_crc_covers_the_identifier_then_bytes_0_to_6():
    payload = bytes(range(7))
    assert e2e_crc(0x0A0, payload) == reference_crc8_j1850(b"\xa0\x00" + payload)
    assert e2e_crc(0x0A0, payload) != e2e_crc(0x0B0, payload)


SAMPLES = [
    ObcTime(0.0, 0, 5544.123456),
    GyroRate(0.0, 1, (0.0123, -1.2345, 1.99)),
    GyroHk(0.0, 2, -12.34, 0b101),
    MagField(0.0, 255, (24.113, -163.8, 100.0)),
    MagHk(0.0, 3, 40.0, 0),
    AttQuat(0.0, 4, (0.5, -0.25, 0.7)),
    AttRate(0.0, 5, (0.001, -0.002, 0.003)),
    AttStatus(0.0, 6, 1.234, 0.000456, 2, 0b1001),
]
STEP = {
    "OBC_TIME": 1e-6,
    "GYRO_RATE": 2**-14,
    "GYRO_HK": 0.01,
    "MAG_FIELD": 0.005,
    "MAG_HK": 0.01,
    "ATT_QUAT": 2**-15,
    "ATT_RATE": 2**-14,
    "ATT_STATUS": 1e-6,
}


@pytest.mark.parametrize("record", SAMPLES, ids=lambda r: r.FRAME)
def test_round_trip_is_within_half_a_step_and_agrees_with_cantools(codec, record):
    data, saturated = codec.encode(record)
    assert not saturated and len(data) == 8
    frame_id = codec.frame_id(type(record))
    decoded = codec.decode(frame_id, data, 1.5)
    assert type(decoded) is type(record) and decoded.seq == record.seq and decoded.timestamp_s == 1.5
    for got, want in zip(decoded.values(), record.values(), strict=True):
        assert abs(got - want) <= STEP[record.FRAME] / 2 * (1 + 1e-9) + 1e-12
    reference = codec.db.decode_message(frame_id, data, decode_choices=False)
    assert reference["SEQ"] == record.seq and reference["CRC"] == data[7]
    names = [s.name for s in codec.layouts[frame_id].signals]
    for name, got in zip(names, decoded.values(), strict=True):
        assert got == pytest.approx(reference[name], abs=1e-12)


def test_values_outside_the_range_saturate_at_the_range_ends(codec):
    data, saturated = codec.encode(GyroRate(0.0, 0, (5.0, -7.0, 0.0)))
    assert saturated
    decoded = codec.decode(0x0A0, data, 0.0)
    assert decoded.rate_rad_s == (2 - 2**-14, -2.0, 0.0)
    data, saturated = codec.encode(MagField(0.0, 0, (170.0, 0.0, -200.0)))
    assert saturated and codec.decode(0x0B0, data, 0.0).field_ut == (163.835, 0.0, -163.84)
    data, saturated = codec.encode(AttStatus(0.0, 0, -1.0, 1.0, 2, 0))
    assert saturated and codec.decode(0x0C2, data, 0.0).values()[:2] == (0.0, 0.065535)


@settings(max_examples=300)
@given(
    st.sampled_from([0x010, 0x0A0, 0x0A1, 0x0B0, 0x0B1, 0x0C0, 0x0C1, 0x0C2]),
    st.binary(min_size=7, max_size=7),
)
def test_any_payload_with_a_valid_crc_decodes_as_cantools_decodes_it(codec, frame_id, payload):
    data = payload + bytes((e2e_crc(frame_id, payload),))
    ours = codec.decode(frame_id, data, 0.0)
    reference = codec.db.decode_message(frame_id, data, decode_choices=False)
    names = [s.name for s in codec.layouts[frame_id].signals]
    assert ours.seq == reference["SEQ"]
    for name, got in zip(names, ours.values(), strict=True):
        assert got == pytest.approx(reference[name], rel=1e-12, abs=1e-12)


@settings(max_examples=300)
@given(st.binary(min_size=8, max_size=8), st.integers(0, 7), st.integers(0, 7))
def test_any_single_bit_flip_is_caught_by_the_crc(codec, payload, byte, bit):
    good = payload[:7] + bytes((e2e_crc(0x0A0, payload[:7]),))
    bad = bytearray(good)
    bad[byte] ^= 1 << bit
    assert codec.decode(0x0A0, bytes(bad), 0.0) is RejectReason.BAD_CRC


def _frame(codec, record, **overrides):
    msg, _ = codec.to_message(record)
    for key, value in overrides.items():
        setattr(msg, key, value)
    return msg


def test_receiver_rejects_and_counts_bad_frames_without_raising(codec):
    rx = Receiver(codec)
    good = _frame(codec, GyroRate(0.0, 7, (0.1, 0.2, 0.3)))
    short = can.Message(arbitration_id=0x0A0, data=good.data[:6], is_extended_id=False)
    corrupt = can.Message(
        arbitration_id=0x0A0, data=bytes(good.data[:7]) + bytes((good.data[7] ^ 1,)), is_extended_id=False
    )
    foreign = can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False)
    extended = can.Message(arbitration_id=0x0A0, data=good.data, is_extended_id=True)
    for msg in (short, corrupt, foreign, extended, good, good):
        assert rx.accept(msg) is None or msg is good
    assert rx.stats.rejected == {
        "wrong_dlc": 1,
        "bad_crc": 1,
        "unknown_id": 1,
        "not_data": 1,
        "repeated_seq": 1,
    }
    assert rx.stats.accepted == 1 and rx.stats.received == 6


def test_a_seq_jump_counts_lost_frames_and_uses_the_frame_and_seq_wraps(codec):
    rx = Receiver(codec)
    seqs = [250, 251, 252, 255, 0, 1, 5]  # 253, 254 lost; 255 → 0 wraps; 2, 3, 4 lost
    used = [rx.accept(_frame(codec, MagField(0.0, s, (1.0, 2.0, 3.0)))) for s in seqs]
    assert all(r is not None for r in used)
    assert rx.stats.lost == {"MAG_FIELD": 5}
    assert not rx.stats.rejected
    # SEQ is per identifier: the gyro's own count starts afresh.
    assert rx.accept(_frame(codec, GyroRate(0.0, 5, (0.0, 0.0, 0.0)))) is not None
    assert rx.stats.lost == {"MAG_FIELD": 5}


@settings(max_examples=30, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from([0x010, 0x0A0, 0x0A1, 0x0B0, 0x0B1, 0x0C0, 0x0C2, 0x123, 0x7FF]),
            st.integers(0, 8),
            st.binary(min_size=8, max_size=8),
            st.booleans(),
        ),
        min_size=1,
        max_size=60,
    )
)
def test_a_block_decodes_as_its_frames_do_one_by_one(codec, frames):
    """Half the frames get a valid CRC (so SEQ and values are exercised), the rest are garbage."""
    from hil.icd.receiver import frames_to_block
    from hil.icd.records import RECORD_TYPES

    msgs = []
    for frame_id, dlc, payload, fix_crc in frames:
        data = bytearray(payload)
        if fix_crc:
            data[7] = e2e_crc(frame_id, data)
        msgs.append(can.Message(arbitration_id=frame_id, is_extended_id=False, data=bytes(data[:dlc])))
    one_by_one = Receiver(codec)
    records = [one_by_one.accept(m) for m in msgs]
    block = Receiver(codec)
    dec = block.accept_block(frames_to_block(msgs))
    assert block.stats.as_dict() == one_by_one.stats.as_dict()
    for i, rec in enumerate(records):
        if rec is None:
            assert dec.kind[i] == -1
        else:
            assert RECORD_TYPES[dec.kind[i]] is type(rec) and dec.seq[i] == rec.seq
            assert list(dec.values[i, : len(rec.values())]) == list(rec.values())
