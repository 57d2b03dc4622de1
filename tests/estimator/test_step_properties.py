"""Properties of the filter step over frames a board could never send but that pass every
check of the bus: the emulator's frames with some payloads (or stamps) replaced by any bytes
(or any float), their CRC made valid. Whatever comes, the estimator never raises, every
estimate row is finite or says FAULT, what it publishes decodes to values the ICD allows,
and its state is finite or it has reset (no filter)."""

from __future__ import annotations

import math
from functools import cache

import can
import numpy as np
import pytest
from helpers import examples
from hypothesis import given
from hypothesis import strategies as st

from estimator.core import Estimator
from estimator.layout import AUGMENTED, STATE
from estimator.model import FilterModel
from estimator.published import PUBLISHED, PUBLISHED_ROW_COLUMNS
from estimator.rows import ROW, csv_columns
from hil.config.filter import FilterConfig, load_filter
from hil.config.scenario import load_scenario, with_overrides
from hil.icd.crc import e2e_crc
from hil.icd.profile import icd_codec
from hil.icd.receiver import Receiver, frames_to_block
from hil.icd.records import AttQuat, AttStatus, Mode
from hil.resources import DEFAULT_FILTER, FLIGHT_FILTER, SEED_SCENARIO
from sim_bus.emulator import Emulator

CODEC = icd_codec()
DURATION_S = 20.0  # the filter starts within 2 s and selects its hypothesis within 20


@cache
def clean_frames() -> tuple[can.Message, ...]:
    sc = with_overrides(load_scenario(SEED_SCENARIO), simulation={"duration_s": DURATION_S})
    return tuple(m for _, instant in Emulator(sc, CODEC).frames(DURATION_S) for m in instant)


@cache
def filter_and_model(name: str) -> tuple[FilterConfig, FilterModel]:
    cfg = load_filter({"seed": DEFAULT_FILTER, "flight": FLIGHT_FILTER}[name])
    return cfg, FilterModel.from_config(cfg)


def with_payload(msg: can.Message, payload6: bytes) -> can.Message:
    """``msg`` carrying ``payload6`` in bytes 0..5, its SEQ kept and its CRC made valid."""
    data = bytes(payload6) + bytes(msg.data[6:7])
    data += bytes((e2e_crc(msg.arbitration_id, data),))
    return can.Message(
        timestamp=msg.timestamp, arbitration_id=msg.arbitration_id, is_extended_id=False, data=data
    )


def restamped(msg: can.Message, stamp_s: float) -> can.Message:
    return can.Message(
        timestamp=stamp_s, arbitration_id=msg.arbitration_id, is_extended_id=False, data=msg.data
    )


def run(name: str, msgs: list[can.Message], block_frames: int) -> tuple[Estimator, list]:
    """The frames through a receiver into an estimator, ``block_frames`` at a time (1: as the
    live service takes them); the estimator and what each block produced."""
    cfg, model = filter_and_model(name)
    est, rx = Estimator(cfg, model), Receiver(CODEC)
    produced = []
    for at in range(0, len(msgs), block_frames):
        dec = rx.accept_block(frames_to_block(msgs[at : at + block_frames]))
        produced.append(est.process_block(dec.kind, dec.timestamp_s, dec.values))
    return est, produced


def assert_rows_finite_or_fault(est: Estimator, produced: list) -> None:
    layout = est.model.layout
    cols = csv_columns(*(a for a in AUGMENTED if layout.has(a)))
    for out in produced:
        for row in out.rows:
            assert np.isfinite(row[cols]).all() or row[ROW.mode] == Mode.FAULT, (
                f"a non-finite row not marked FAULT: mode {row[ROW.mode]:g}, t {row[ROW.t_s]!r}"
            )


def assert_published_frames_carry_their_rows(produced: list) -> None:
    """Every estimate frame decodes to its row's values (within half a step, or clamped at its
    range's end), and a row the ICD cannot carry goes out as a FAULT (ATT_STATUS alone): no
    NaN goes out as 0 or as a range end. A published estimate's frames share one SEQ,
    first_seq counting on (20 s at 10 Hz: fewer than 256 in a block)."""
    layouts = {lay.record_type: lay for lay in CODEC.layouts.values()}
    columns = {rtype: [PUBLISHED_ROW_COLUMNS[c] for c in cols] for rtype, cols in PUBLISHED}
    for out in produced:
        for msg in out.messages(CODEC):
            rec = CODEC.decode(msg.arbitration_id, msg.data, msg.timestamp)
            r = int(out.published_rows[(rec.seq - out.first_seq) & 0xFF])
            want = out.rows[r, columns[type(rec)]] if r >= 0 else None
            if isinstance(rec, AttStatus) and (want is None or rec.mode == Mode.FAULT):
                assert rec.mode == Mode.FAULT and rec.flags != 0
                continue
            assert want is not None, f"{type(rec).__name__} published for a FAULT"
            for sig, got, value in zip(layouts[type(rec)].signals, rec.values(), want, strict=True):
                lo, hi = sig.raw_min * sig.scale, sig.raw_max * sig.scale
                assert math.isfinite(value), f"{type(rec).__name__} published from a row holding {value}"
                assert abs(got - min(max(value, lo), hi)) <= sig.scale / 2 + 1e-12
            if isinstance(rec, AttQuat):  # ICD: q0 = √(1 − |qv|²) is implied
                assert sum(v * v for v in rec.qv) <= 1.0 + 1e-4


def assert_state_finite_or_reset(est: Estimator) -> None:
    n_bank = int(est.state[STATE.n_bank])
    for h in est.bank[:n_bank]:
        assert np.isfinite(h.x).all() and np.isfinite(h.p).all() and np.isfinite(h.q_ref).all()
        assert (np.diag(h.p) > 0).all()


def with_garbage(seed: int, share: float, chosen: list[tuple[int, bytes]]) -> list[can.Message]:
    """The clean frames with a ``share`` of them (drawn by a generator seeded ``seed``) and the
    ``chosen`` ones (index, payload) carrying any payload, their CRC valid."""
    msgs = list(clean_frames())
    rng = np.random.default_rng(seed)
    for i in np.flatnonzero(rng.random(len(msgs)) < share):
        msgs[i] = with_payload(msgs[i], rng.bytes(6))
    for i, payload in chosen:
        msgs[i % len(msgs)] = with_payload(msgs[i % len(msgs)], payload)
    return msgs


def with_stamps(chosen: list[tuple[int, float]]) -> list[can.Message]:
    """The clean frames with the ``chosen`` ones (index, stamp) stamped anything."""
    msgs = list(clean_frames())
    for i, stamp_s in chosen:
        msgs[i % len(msgs)] = restamped(msgs[i % len(msgs)], stamp_s)
    return msgs


FILTERS = st.sampled_from(["seed", "flight"])
HOSTILE_STAMPS = [math.nan, math.inf, -math.inf, 1e300, -1e300, -1e9, 1e9, 0.0]


@pytest.mark.parametrize("name", ["seed", "flight"])
def test_the_clean_frames_give_finite_rows_and_a_finite_state(name):
    """The reference the properties below disturb."""
    est, produced = run(name, list(clean_frames()), 4096)
    assert sum(len(out.rows) for out in produced) > 300
    assert_rows_finite_or_fault(est, produced)
    assert_published_frames_carry_their_rows(produced)
    assert_state_finite_or_reset(est)
    assert int(est.state[STATE.n_bank]) >= 1


@examples(20)
@given(
    FILTERS,
    st.integers(0, 2**32 - 1),
    st.sampled_from([0.0, 0.02, 0.2, 0.5, 1.0]),
    st.lists(st.tuples(st.integers(0, 10**6), st.binary(min_size=6, max_size=6)), max_size=10),
    st.sampled_from([1, 64, 4096]),
)
def test_any_payload_with_a_valid_crc_leaves_rows_finite_or_fault_and_the_state_finite(
    name, seed, share, chosen, block_frames
):
    est, produced = run(name, with_garbage(seed, share, chosen), block_frames)
    assert_rows_finite_or_fault(est, produced)
    assert_published_frames_carry_their_rows(produced)
    assert_state_finite_or_reset(est)


@examples(20)
@given(
    FILTERS,
    st.lists(
        st.tuples(st.integers(0, 10**6), st.one_of(st.sampled_from(HOSTILE_STAMPS), st.floats())),
        min_size=1,
        max_size=8,
    ),
    st.sampled_from([1, 4096]),
)
def test_any_stamp_leaves_rows_finite_or_fault_and_the_state_finite(name, chosen, block_frames):
    est, produced = run(name, with_stamps(chosen), block_frames)
    assert_rows_finite_or_fault(est, produced)
    assert_published_frames_carry_their_rows(produced)
    assert_state_finite_or_reset(est)
