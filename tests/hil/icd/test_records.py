"""Frame kinds, MODE and the FLAGS and STATUS bits against the DBC they must follow.

They are declared once (hil.icd.records) and compiled into the codec and the engine as
integers; the DBC is the contract they must match."""

from __future__ import annotations

import re

import cantools
import pytest

from hil.icd.profile import icd_codec
from hil.icd.records import MAX_MISSION_S, RECORD_TYPES, Flags, HkStatus, Kind, Mode
from hil.resources import DEFAULT_DBC


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DEFAULT_DBC), strict=True)


def bits_in_comment(comment: str) -> dict[str, int]:
    """``bit0 NAME, bit1 NAME, …`` in a DBC signal comment, as {NAME: mask}."""
    return {name: 1 << int(bit) for bit, name in re.findall(r"bit(\d) ([A-Z_]+)", comment)}


def test_each_kind_is_a_dbc_message_and_the_codec_maps_its_identifier_to_it(db):
    codec = icd_codec()
    assert [k.name for k in Kind] == [t.FRAME for t in RECORD_TYPES]
    for kind in Kind:
        msg = db.get_message_by_name(kind.name)
        assert codec.layouts[msg.frame_id].kinds == (kind,)
        assert RECORD_TYPES[kind] is codec.layouts[msg.frame_id].record_type


def test_the_longest_mission_is_obc_times_range(db):
    signal = db.get_message_by_name("OBC_TIME").get_signal_by_name("MISSION_TIME")
    assert signal.length == 48 and not signal.is_signed
    assert MAX_MISSION_S == (2**signal.length - 1) * signal.scale == signal.maximum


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
