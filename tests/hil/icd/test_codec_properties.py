"""Properties of the codec over any input: decoding never raises and yields only finite
values its signals' bits can hold, encoding round-trips within half a step, and a value that has no raw value is
refused, never encoded as another."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import examples
from hypothesis import given
from hypothesis import strategies as st

from hil.icd.codec import RejectReason
from hil.icd.crc import e2e_crc
from hil.icd.layouts import MessageLayout
from hil.icd.profile import icd_codec
from hil.icd.records import RECORD_TYPES

CODEC = icd_codec()
LAYOUTS = sorted(CODEC.layouts.values(), key=lambda lay: lay.frame_id)
OUR_IDS = [lay.frame_id for lay in LAYOUTS]

# Any identifier a reader could hand over: ours, any 11- or 29-bit one, and any integer at all
# (python-can's text readers take a hex field of any length: 2**64 is a line of a .log away).
identifiers = st.one_of(
    st.sampled_from(OUR_IDS),
    st.integers(0, 0x7FF),
    st.integers(0, 2**29 - 1),
    st.integers(-(2**80), 2**80),
    st.sampled_from([-1, 2**29, 2**63 - 1, 2**63, 2**64 + 0x0A0, -(2**63) - 1]),
)


def value_range(layout: MessageLayout) -> list[tuple[float, float]]:
    """Each payload signal's lowest and highest encodable value."""
    return [(s.raw_min * s.scale + s.offset, s.raw_max * s.scale + s.offset) for s in layout.signals]


def bit_range(layout: MessageLayout) -> list[tuple[float, float]]:
    """Each payload signal's lowest and highest value its bits can hold (the DBC's range may be
    narrower: ATT_STATUS MODE is 0..4 in 8 bits; a decoder passes a foreign 5 through)."""
    out = []
    for s in layout.signals:
        lo, hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.signed else (0, (1 << s.length) - 1)
        out.append((lo * s.scale + s.offset, hi * s.scale + s.offset))
    return out


def record_of(layout: MessageLayout, timestamp_s: float, seq: int, values: list[float]) -> object:
    """A record of the layout's type holding ``values`` as they are (no rounding, NaN kept)."""
    rtype = layout.record_type
    if len(values) == 3:  # one vector field (rate, field, qv, ω)
        return rtype(timestamp_s, seq, tuple(values))
    return rtype(timestamp_s, seq, *values)


@st.composite
def in_range_records(draw: st.DrawFn) -> tuple[MessageLayout, object]:
    layout = draw(st.sampled_from(LAYOUTS))
    values = [draw(st.floats(lo, hi)) for lo, hi in value_range(layout)]
    seq = draw(st.integers(0, 255))
    return layout, layout.record_type.from_values(0.0, seq, values)


def assert_a_record_of_finite_values(decoded: object, frame_id: int) -> None:
    layout = CODEC.layouts[frame_id]
    assert type(decoded) is layout.record_type
    for value, (lo, hi) in zip(decoded.values(), bit_range(layout), strict=True):
        assert math.isfinite(value) and lo <= value <= hi


@examples(300)
@given(
    identifiers,
    st.binary(max_size=64),
    st.booleans(),
    st.booleans(),
    st.booleans(),
    st.booleans(),
    st.floats(),
)
def test_any_bytes_with_any_identifier_decode_without_raising(
    frame_id, data, valid_crc, extended, remote, error, stamp_s
):
    if valid_crc and len(data) >= 8 and 0 <= frame_id <= 0x7FF:
        data = data[:7] + bytes((e2e_crc(frame_id, data[:7]),)) + data[8:]
    decoded = CODEC.decode(
        frame_id, data, stamp_s, is_extended_id=extended, is_remote_frame=remote, is_error_frame=error
    )
    if not isinstance(decoded, RejectReason):
        assert frame_id in CODEC.layouts and len(data) == 8 and not (extended or remote or error)
        assert_a_record_of_finite_values(decoded, frame_id)


@examples(300)
@given(st.sampled_from(OUR_IDS), st.binary(min_size=7, max_size=7))
def test_any_payload_with_a_valid_crc_decodes_to_finite_values(frame_id, payload):
    decoded = CODEC.decode(frame_id, payload + bytes((e2e_crc(frame_id, payload),)), 0.0)
    assert_a_record_of_finite_values(decoded, frame_id)
    assert decoded.seq == payload[6]


@examples(300)
@given(in_range_records())
def test_a_value_in_range_round_trips_within_half_a_step(layout_and_record):
    layout, record = layout_and_record
    data, saturated = CODEC.encode(record)
    decoded = CODEC.decode(layout.frame_id, data, record.timestamp_s)
    assert type(decoded) is type(record) and decoded.seq == record.seq
    for sig, got, want in zip(layout.signals, decoded.values(), record.values(), strict=True):
        assert abs(got - want) <= sig.scale / 2 + 4 * math.ulp(abs(want) + sig.scale)
    # Within range by more than half a step, nothing is clamped (at the very end, the
    # division by the scale may land a hair beyond it and be clamped to the same value).
    inside = all(
        lo + s.scale / 2 < v < hi - s.scale / 2
        for s, v, (lo, hi) in zip(layout.signals, record.values(), value_range(layout), strict=True)
    )
    assert not (inside and saturated)


@examples(200)
@given(
    st.sampled_from(LAYOUTS),
    st.data(),
    st.floats(allow_nan=False, allow_infinity=False).filter(lambda v: abs(v) > 0.0),
)
def test_a_finite_value_beyond_its_range_is_refused_or_clamped_to_its_end(layout, data, beyond):
    ranges = value_range(layout)
    i = data.draw(st.integers(0, len(ranges) - 1))
    values = [(lo + hi) / 2 for lo, hi in ranges]
    lo, hi = ranges[i]
    values[i] = (hi + abs(beyond)) if beyond > 0 else (lo - abs(beyond))
    if lo <= values[i] <= hi:  # too small a step to leave the range at that magnitude
        return
    record = record_of(layout, 0.0, 0, values)
    try:
        encoded, saturated = CODEC.encode(record)
    except ValueError:
        return  # refused: also keeps the contract
    assert saturated
    decoded = CODEC.decode(layout.frame_id, encoded, 0.0).values()
    assert decoded[i] == pytest.approx(hi if values[i] > hi else lo, abs=1e-12)


non_finite = st.sampled_from([math.nan, math.inf, -math.inf])


@examples(100)
@given(st.sampled_from(LAYOUTS), st.data(), non_finite)
def test_a_non_finite_value_is_refused_by_the_encoder(layout, data, bad):
    """NaN and ±inf have no raw value: encoding one as the range end (or as 0) would put a
    valid-looking frame on the bus."""
    values = [(lo + hi) / 2 for lo, hi in value_range(layout)]
    values[data.draw(st.integers(0, len(values) - 1))] = bad
    with pytest.raises(ValueError):
        CODEC.encode(record_of(layout, 0.0, 0, values))


@examples(100)
@given(st.sampled_from(LAYOUTS), st.integers(1, 5), st.data(), non_finite)
def test_a_non_finite_value_is_refused_by_the_block_encoder(layout, n, data, bad):
    """encode_many, which the estimator's published rows go through (Estimates.messages)."""
    values = np.tile([(lo + hi) / 2 for lo, hi in value_range(layout)], (n, 1))
    values[data.draw(st.integers(0, n - 1)), data.draw(st.integers(0, values.shape[1] - 1))] = bad
    with pytest.raises(ValueError):
        CODEC.encode_many(layout.record_type, np.zeros(n), values, 0)


def test_every_record_type_has_a_layout():
    assert {lay.record_type for lay in LAYOUTS} == set(RECORD_TYPES)
