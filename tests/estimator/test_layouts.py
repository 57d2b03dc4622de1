"""The compiled code's layouts against the DBC they must follow, and against themselves.

Frame kinds, MODE and the FLAGS and STATUS bits are declared once (hil.icd.records) and
compiled into the codec and the engine as integers; the DBC is the contract they must match.
"""

from __future__ import annotations

import re

import cantools
import numpy as np
import pytest

from estimator import engine
from estimator.layout import CLOCK, CLOCK_HEADER, N_STATE, SETTINGS, STATE, X, flat_array, offsets
from estimator.rows import CSV_HEADER, N_ROW, ROW, ROW_FIELDS
from hil.icd.codec import Codec
from hil.icd.records import RECORD_TYPES, Flags, HkStatus, Kind, Mode
from hil.resources import DEFAULT_DBC


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DEFAULT_DBC), strict=True)


def bits_in_comment(comment: str) -> dict[str, int]:
    """``bit0 NAME, bit1 NAME, …`` in a DBC signal comment, as {NAME: mask}."""
    return {name: 1 << int(bit) for bit, name in re.findall(r"bit(\d) ([A-Z_]+)", comment)}


def test_each_kind_is_a_dbc_message_and_the_codec_maps_its_identifier_to_it(db):
    codec = Codec(db)
    assert [k.name for k in Kind] == [t.FRAME for t in RECORD_TYPES]
    for kind in Kind:
        msg = db.get_message_by_name(kind.name)
        assert codec.id_kind[msg.frame_id] == kind
        assert RECORD_TYPES[kind] is codec.layouts[msg.frame_id].record_type


def test_mode_is_the_dbc_value_table(db):
    choices = db.get_message_by_name("ATT_STATUS").get_signal_by_name("MODE").choices
    assert {str(name): int(value) for value, name in choices.items()} == {m.name: m.value for m in Mode}


def test_flags_are_the_bits_the_dbc_names(db):
    comment = db.get_message_by_name("ATT_STATUS").get_signal_by_name("FLAGS").comment
    assert bits_in_comment(comment) == {f.name: f.value for f in Flags}


@pytest.mark.parametrize("message", ["GYRO_HK", "MAG_HK"])
def test_housekeeping_status_bits_are_the_bits_the_dbc_names(db, message):
    comment = db.get_message_by_name(message).get_signal_by_name("STATUS").comment
    assert bits_in_comment(comment) == {s.name: s.value for s in HkStatus}


def test_the_comment_parser_reads_what_a_wrong_dbc_would_say():
    assert bits_in_comment("bit0 GYRO_STALE, bit3 RESET; bits 4..7 zero.") == {"GYRO_STALE": 1, "RESET": 8}


def test_offsets_are_consecutive_and_sized():
    layout, total = offsets("L", a=1, b=3, c=2)
    assert tuple(layout) == (0, 1, 4) and total == 6
    assert flat_array(layout, a=1.0, b=(2.0, 3.0, 4.0), c=(5.0, 6.0)).tolist() == [1, 2, 3, 4, 5, 6]
    with pytest.raises(TypeError, match="not \\['c'\\]"):
        flat_array(layout, a=1.0, b=(2.0, 3.0, 4.0))
    with pytest.raises(ValueError, match="b has 2 values"):
        flat_array(layout, a=1.0, b=(2.0, 3.0), c=(5.0, 6.0))


def test_the_engine_arrays_are_as_long_as_their_layouts():
    assert engine.new_state().shape == (N_STATE,)
    assert STATE.z_mag + 4 == N_STATE  # the last field, 4 long
    assert engine.new_clock(8).shape == (CLOCK_HEADER + 2 * 8,)
    assert max(CLOCK) < CLOCK_HEADER
    assert len(SETTINGS) == len(set(SETTINGS)) and X.rate == 3


def test_rows_name_each_column_once_and_the_csv_header_is_their_names():
    assert sorted(ROW) == list(range(N_ROW)) and len(set(ROW_FIELDS)) == N_ROW
    assert ",".join(ROW_FIELDS) + "\n" == CSV_HEADER
    assert ROW_FIELDS[ROW.nis] == "nis"


def test_the_engine_writes_each_row_column_where_the_schema_says():
    """One gyro step through the engine's row writer, checked column by column."""
    out = np.full(N_ROW, np.nan)
    x = np.array([0.0, 0.0, 0.0, 0.1, 0.2, 0.3])
    p = np.diag([1e-4, 2e-4, 3e-4, 4e-6, 5e-6, 6e-6])
    q_ref = np.array([0.0, 1.0, 0.0, 0.0])  # 180° about x; the row's q0 ≥ 0 stays 0 here
    engine.write_row(
        out,
        12.5,
        Kind.MAG_FIELD,
        x,
        p,
        q_ref,
        np.array([1.0, 2.0, 3.0]),
        np.array([4.0, 5.0]),
        Mode.TRACKING.value,
        Flags.RESET.value,
        1,
    )
    assert out[ROW.t_s] == 12.5 and out[ROW.kind] == 1
    np.testing.assert_allclose(out[[ROW.q0, ROW.q1, ROW.q2, ROW.q3]], [0.0, 1.0, 0.0, 0.0], atol=1e-12)
    assert out[[ROW.omega_x_rad_s, ROW.omega_y_rad_s, ROW.omega_z_rad_s]].tolist() == [0.1, 0.2, 0.3]
    assert out[[ROW.p_q1, ROW.p_wz]].tolist() == [1e-4, 6e-6]
    assert out[[ROW.nu_x, ROW.nu_z, ROW.nis, ROW.logdet_s]].tolist() == [1.0, 3.0, 4.0, 5.0]
    assert out[[ROW.mode, ROW.flags, ROW.hypotheses]].tolist() == [2, 8, 1]
    assert not np.isnan(out).any()
