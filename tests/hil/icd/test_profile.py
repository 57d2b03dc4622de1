"""Bus profiles: the ICD's reproduces the DBC's layout, a vendor's decodes as cantools decodes
its database, every mistake in a profile is one line naming the file, the key and the value."""

from __future__ import annotations

import math
import shutil

import can
import cantools
import numpy as np
import pytest
from helpers import REPO
from hypothesis import given
from hypothesis import strategies as st

from hil.errors import ProfileError
from hil.icd.crc import crc_of, e2e_crc
from hil.icd.profile import load_profile
from hil.icd.receiver import Receiver, frames_to_block
from hil.icd.records import GyroHk, GyroRate, Kind, MagField, MagHk

PROFILES = REPO / "profiles"
VENDOR = PROFILES / "example-vendor.toml"
VENDOR_DB = cantools.database.load_file(str(PROFILES / "example-vendor.dbc"), strict=True)
GYRO_AXES = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]], dtype=float)
MAG_AXES = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)


@pytest.mark.parametrize(
    ("name", "check"),
    [("crc8-sae-j1850", 0x4B), ("crc8-autosar", 0xDF), ("crc8-smbus", 0xF4), ("crc16-ccitt", 0x29B1)],
)
def test_each_crc_has_its_catalogue_check_value(name, check):
    assert crc_of(name, b"123456789") == check


def test_the_icd_profile_frames_carry_the_icds_crc_and_seq():
    codec = load_profile().codec
    msg, _ = codec.to_message(GyroRate(0.0, 200, (0.5, -0.25, 1.0)))
    assert len(msg.data) == 8 and msg.data[6] == 200 and msg.data[7] == e2e_crc(msg.arbitration_id, msg.data)


rate_deg_s = st.floats(-60.0, 60.0, allow_nan=False)


@given(st.tuples(rate_deg_s, rate_deg_s, rate_deg_s), st.integers(0, 15))
def test_vendor_gyro_frames_from_cantools_decode_to_the_board_axes(signals_deg_s, counter):
    """Big-endian, 29-bit, deg/s, permuted and negated axes: ω_board = axes · s, in rad/s."""
    msg = VENDOR_DB.get_message_by_name("IMU_GYRO")
    gx, gy, gz = signals_deg_s
    data = msg.encode({"GX": gx, "GY": gy, "GZ": gz, "GYRO_CNT": counter})
    rec = load_profile(VENDOR).codec.decode(msg.frame_id, data, 0.0, is_extended_id=True)
    assert isinstance(rec, GyroRate)
    decoded = VENDOR_DB.decode_message(msg.frame_id, data)
    expected = GYRO_AXES @ np.radians([decoded["GX"], decoded["GY"], decoded["GZ"]])
    np.testing.assert_allclose(rec.rate_rad_s, expected, rtol=0, atol=1e-12)


@given(st.tuples(*[st.floats(-1600.0, 1600.0, allow_nan=False)] * 3))
def test_our_vendor_mag_frames_decode_in_cantools_to_the_signals(board_mg):
    """Little-endian mG: our encoder's frame, read by cantools, gives s = axesᵀ · b within a step."""
    codec = load_profile(VENDOR).codec
    board_ut = MAG_AXES @ (np.array(board_mg) / 10.0)  # any board vector whose signals are in range
    msg, saturated = codec.to_message(MagField(0.0, 3, tuple(board_ut)))
    assert msg.is_extended_id and not saturated
    decoded = VENDOR_DB.decode_message(msg.arbitration_id, msg.data)
    np.testing.assert_allclose([decoded[s] for s in ("MX", "MY", "MZ")], board_mg, atol=0.025 + 1e-9)
    assert decoded["MAG_CNT"] == 3


def test_two_temperatures_in_one_message_give_two_records_and_ride_together():
    codec = load_profile(VENDOR).codec
    assert codec.rides(MagHk) and not codec.rides(GyroHk)
    assert codec.encode_many(MagHk, np.array([0.5]), np.array([[-12.5, 0.0]]), 0)[0] == []  # rides, no frame
    (msg,), _ = codec.encode_many(GyroHk, np.array([1.0]), np.array([[21.0, 0.0]]), 5)
    assert VENDOR_DB.decode_message(msg.arbitration_id, msg.data) == pytest.approx(
        {"GYRO_T": 294.15, "MAG_T": -12.5, "TEMP_CNT": 5}
    )
    dec = Receiver(codec).accept_block(frames_to_block([msg]))
    assert dec.kind.tolist() == [Kind.GYRO_HK, Kind.MAG_HK]
    assert dec.values[:, 0] == pytest.approx([21.0, -12.5])


def test_a_4_bit_counter_is_the_seq_rule_modulo_16():
    codec = load_profile(VENDOR).codec
    msgs = [
        codec.to_message(MagField(float(i), c, (10.0, 20.0, 30.0)))[0]
        for i, c in enumerate([14, 15, 0, 0, 3])
    ]
    rx = Receiver(codec)
    dec = rx.accept_block(frames_to_block(msgs))
    assert (dec.kind >= 0).tolist() == [True, True, True, False, True]  # a repeat, then two lost
    assert rx.stats.rejected["repeated_seq"] == 1 and rx.stats.lost["MAG_VEC"] == 2


def test_a_frame_of_the_wrong_dlc_or_id_format_is_counted_not_used():
    codec = load_profile(VENDOR).codec
    good = codec.to_message(MagField(0.0, 1, (10.0, 20.0, 30.0)))[0]
    short = can.Message(arbitration_id=good.arbitration_id, is_extended_id=True, data=good.data[:7])
    standard = can.Message(arbitration_id=good.arbitration_id & 0x7FF, is_extended_id=False, data=good.data)
    rx = Receiver(codec)
    dec = rx.accept_block(frames_to_block([short, standard]))
    assert (dec.kind < 0).all() and rx.stats.rejected["wrong_dlc"] == 1


def test_a_reflection_in_axes_is_accepted_with_a_note(tmp_path):
    path = _vendor_copy(
        tmp_path,
        lambda t: t.replace(
            "axes = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]", "axes = [[0, 1, 0], [1, 0, 0], [0, 0, 1]]"
        ),
    )
    notes = load_profile(path).notes
    assert len(notes) == 1 and "gyro.axes" in notes[0] and "reflection" in notes[0]


def _edited_copy(tmp_path, profile, beside, edit):
    """A copy of a shipped profile, edited, with the file it names (``beside``) next to it."""
    shutil.copy(PROFILES / beside, tmp_path / beside)
    text = (PROFILES / profile).read_text()
    edited = edit(text)
    assert edited != text, "the edit must change the profile"
    (tmp_path / "p.toml").write_text(edited)
    return tmp_path / "p.toml"


def _vendor_copy(tmp_path, edit):
    return _edited_copy(tmp_path, "example-vendor.toml", "example-vendor.dbc", edit)


BAD = [
    (
        'message = "IMU_GYRO"',
        'message = "IMU_GYR"',
        "gyro.message: 'IMU_GYR' is not a message of example-vendor.dbc",
    ),
    (
        'signals = ["GX", "GY", "GZ"]',
        'signals = ["GX", "GY", "GQ"]',
        "gyro.signals: 'GQ' is not a signal of IMU_GYRO",
    ),
    ('unit = "deg/s"', 'unit = "deg"', "gyro.unit: 'deg' is not a unit of angular rate"),
    ('unit = "mG"', 'unit = "Oe"', "mag.unit: 'Oe' is not a unit of magnetic field"),
    (
        "axes = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]",
        "axes = [[0, 1, 0], [1, 0, 0], [0, 0.5, -1]]",
        "gyro.axes: [[0, 1, 0], [1, 0, 0], [0, 0.5, -1]]: not a rotation or permutation",
    ),
    (
        "axes = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]",
        "axes = [[0, 1], [1, 0]]",
        "gyro.axes: [[0, 1], [1, 0]]: expected three rows of three numbers",
    ),
    (
        'counter = "GYRO_CNT"',
        'counter = "MAG_CNT"',
        "integrity.IMU_GYRO.counter: 'MAG_CNT' is not a signal of IMU_GYRO",
    ),
    (
        'counter = "GYRO_CNT"',
        'counter = "GX"',
        "integrity.IMU_GYRO.counter: 'GX': a counter or CRC is a raw signal, this one has scale 0.002",
    ),
    (
        'counter = "GYRO_CNT"',
        'counter = "GYRO_CNT"\ncrc = "GYRO_CNT"\ncrc_kind = "crc9"',
        "integrity.IMU_GYRO.crc_kind: 'crc9': expected one of",
    ),
    (
        'counter = "GYRO_CNT"',
        'counter = "GYRO_CNT"\ncrc = "GYRO_CNT"',
        "integrity.IMU_GYRO.crc: 'GYRO_CNT': expected an unsigned 8-bit signal of whole bytes",
    ),
    (
        "[integrity.IMU_GYRO]",
        "[integrity.NOT_OURS]",
        "integrity.NOT_OURS: names a message that carries none of the profile's readings",
    ),
    (
        'database = "example-vendor.dbc"',
        'database = "missing.dbc"',
        "database: 'missing.dbc': no such file beside the profile",
    ),
    ("[gyro]", "[gyro]\nrange = 3", "gyro.range: unknown key"),
]


@pytest.mark.parametrize(("old", "new", "said"), BAD, ids=[b[2].split(":")[0] for b in BAD])
def test_a_mistake_is_one_line_naming_file_key_and_value(tmp_path, old, new, said):
    path = _vendor_copy(tmp_path, lambda t: t.replace(old, new, 1))
    with pytest.raises(ProfileError) as err:
        load_profile(path)
    text = str(err.value)
    assert "\n" not in text and text.startswith(f"{path}: ") and said in text, text


def test_a_signal_too_short_for_its_range_is_refused(tmp_path):
    dbc = (PROFILES / "example-vendor.dbc").read_text()
    short = dbc.replace(
        "SG_ GX : 7|16@0- (0.002,0) [-65.536|65.534]", "SG_ GX : 7|16@0- (0.002,0) [-200|200]"
    )
    assert short != dbc
    (tmp_path / "example-vendor.dbc").write_text(short)
    (tmp_path / "p.toml").write_text(VENDOR.read_text())
    with pytest.raises(
        ProfileError, match=r"gyro.signals: 'GX': 16 bits at 0.002 cannot reach its range's end"
    ):
        load_profile(tmp_path / "p.toml")


def test_the_saturation_limit_is_the_smallest_rail_of_a_reading():
    codec = load_profile(VENDOR).codec
    assert codec.saturation(GyroRate) == pytest.approx(math.radians(65.534))
    assert codec.saturation(MagField) == pytest.approx(163.835)
    assert load_profile().codec.saturation(GyroRate) == 2.0 - 2.0**-14  # the ICD's, as before profiles


def test_the_cli_refuses_a_bad_profile_in_one_line_exit_2(tmp_path):
    from helpers import run_hil

    path = _vendor_copy(tmp_path, lambda t: t.replace('unit = "deg/s"', 'unit = "furlongs"', 1))
    done = run_hil(
        "replay", REPO / "tests/data/foreign/noobc-600.log", "--profile", path, "-o", tmp_path / "o"
    )
    line = done.one_line_error("replay", f"{path}: gyro.unit: 'furlongs'")
    assert "is not a unit of angular rate" in line
    assert not (tmp_path / "o").exists()


def _canopen_copy(tmp_path, edit):
    return _edited_copy(tmp_path, "example-canopen.toml", "example-imu.eds", edit)


EPOCH = "2026-03-20T12:00:00Z"
BAD_CANOPEN = [
    (
        'objects = ["GyroRate.X", "GyroRate.Y", "GyroRate.Z"]',
        'objects = ["GyroRate.X", "GyroRate.Y", "GyroRate.W"]',
        "gyro.objects: GyroRate.W",
    ),
    ('object = "0x6002:01"', 'object = "0x6002:07"', "gyro.temperature.object: 0x6002:07"),
    ('object = "0x6002:01"', 'object = "0x1017"', "gyro.temperature.object: 0x1017 is mapped by no TPDO"),
    (
        'objects = ["GyroRate.X", "GyroRate.Y", "GyroRate.Z"]',
        'objects = ["GyroRate.X", "GyroRate.Y", "MagField.Z"]',
        "gyro.objects: ['GyroRate.X', 'GyroRate.Y', 'MagField.Z']: expected objects of one TPDO",
    ),
    ("node_id = 0x12", "node_id = 200", "canopen.node_id: 200: expected a node id 1..127"),
    ("[gyro]", '[gyro]\nmessage = "IMU"', "gyro.message: unknown key"),
    (
        "[mag]",
        '[integrity.TPDO1]\ncounter = "X"\n[mag]',
        "integrity: a CANopen node's TPDOs carry no counter",
    ),
    ('eds = "example-imu.eds"', 'eds = "none.eds"', "none.eds"),
]


@pytest.mark.parametrize(
    ("old", "new", "said"), BAD_CANOPEN, ids=[b[2].split(":")[0] + str(i) for i, b in enumerate(BAD_CANOPEN)]
)
def test_a_canopen_mistake_is_one_line_naming_file_key_and_value(tmp_path, old, new, said):
    path = _canopen_copy(tmp_path, lambda t: t.replace(old, new, 1))
    with pytest.raises(ProfileError) as err:
        load_profile(path, EPOCH)
    text = str(err.value)
    assert "\n" not in text and said in text, text


def test_a_canopen_time_clock_needs_the_filters_epoch(tmp_path):
    with pytest.raises(ProfileError, match=r"canopen.time: the TIME object is UTC: .* needs an epoch_utc"):
        load_profile(PROFILES / "example-canopen.toml")
    codec = load_profile(PROFILES / "example-canopen.toml", EPOCH).codec
    from hil.icd.records import ObcTime

    (msg,), _ = codec.encode_many(ObcTime, np.array([0.0]), np.array([[3600.25]]), 0)
    assert msg.arbitration_id == 0x100 and len(msg.data) == 6
    ms = int.from_bytes(msg.data[:4], "little") & 0x0FFFFFFF
    days = int.from_bytes(msg.data[4:6], "little")
    assert (days, ms) == (15419, (12 * 3600 + 3600) * 1000 + 250)  # 2026-03-20 is day 15419 after 1984-01-01
    assert codec.decode(0x100, msg.data, 0.0).mission_time_s == pytest.approx(3600.25, abs=1e-6)


def test_a_riding_record_sent_one_at_a_time_rides_at_its_own_time():
    """An emulator's housekeeping comes a frame at a time; the carrier's frames of a later block
    each carry the riding value of their own time, not the block's last."""
    codec = load_profile(VENDOR).codec
    stamps = np.arange(5.0)
    for t in stamps:
        codec.encode_many(MagHk, np.array([t]), np.array([[10.0 + t, 0.0]]), 0)
    msgs, _ = codec.encode_many(GyroHk, stamps + 0.5, np.full((5, 2), 20.0), 0)
    mag_t = [VENDOR_DB.decode_message(m.arbitration_id, m.data)["MAG_T"] for m in msgs]
    assert mag_t == pytest.approx([10.0, 11.0, 12.0, 13.0, 14.0])
