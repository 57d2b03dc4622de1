"""The DBC implements ../shared/ICD.md exactly. The ICD's values are written out here by hand."""

import cantools
import pytest

from hil.resources import DEFAULT_DBC

Q15 = 2**-15
Q14 = 2**-14  # 6.103515625e-05 rad/s

# (id, name, sender, cycle ms, [(signal, start bit, length, signed, factor, min, max, unit)])
ICD = [
    (0x010, "OBC_TIME", "OBC", 1000, [("MISSION_TIME", 0, 48, False, 1e-6, 0, (2**48 - 1) * 1e-6, "s")]),
    (
        0x0A0,
        "GYRO_RATE",
        "GYRO",
        100,
        [(f"RATE_{a}", 16 * i, 16, True, Q14, -2, 2 - Q14, "rad/s") for i, a in enumerate("XYZ")],
    ),
    (
        0x0A1,
        "GYRO_HK",
        "GYRO",
        1000,
        [("TEMP", 0, 16, True, 0.01, -327.68, 327.67, "degC"), ("STATUS", 16, 8, False, 1, 0, 255, None)],
    ),
    (
        0x0B0,
        "MAG_FIELD",
        "MAG",
        100,
        [(f"FIELD_{a}", 16 * i, 16, True, 0.005, -163.84, 163.835, "uT") for i, a in enumerate("XYZ")],
    ),
    (
        0x0B1,
        "MAG_HK",
        "MAG",
        1000,
        [("TEMP", 0, 16, True, 0.01, -327.68, 327.67, "degC"), ("STATUS", 16, 8, False, 1, 0, 255, None)],
    ),
    (
        0x0C0,
        "ATT_QUAT",
        "ESTIMATOR",
        100,
        [(f"QV_{a}", 16 * i, 16, True, Q15, -1, 1 - Q15, None) for i, a in enumerate("XYZ")],
    ),
    (
        0x0C1,
        "ATT_RATE",
        "ESTIMATOR",
        100,
        [(f"W_{a}", 16 * i, 16, True, Q14, -2, 2 - Q14, "rad/s") for i, a in enumerate("XYZ")],
    ),
    (
        0x0C2,
        "ATT_STATUS",
        "ESTIMATOR",
        100,
        [
            ("SIGMA_ATT", 0, 16, False, 0.001, 0, 65.535, "deg"),
            ("SIGMA_RATE", 16, 16, False, 1e-6, 0, 0.065535, "rad/s"),
            ("MODE", 32, 8, False, 1, 0, 4, None),
            ("FLAGS", 40, 8, False, 1, 0, 255, None),
        ],
    ),
]


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DEFAULT_DBC), strict=True)


def test_the_dbc_holds_exactly_the_icd_messages(db):
    assert sorted(m.frame_id for m in db.messages) == sorted(row[0] for row in ICD)


@pytest.mark.parametrize("frame_id, name, sender, cycle_ms, signals", ICD, ids=[r[1] for r in ICD])
def test_each_message_matches_the_icd(db, frame_id, name, sender, cycle_ms, signals):
    msg = db.get_message_by_frame_id(frame_id)
    assert (msg.name, msg.length, msg.is_extended_frame, msg.senders) == (name, 8, False, [sender])
    assert msg.cycle_time == cycle_ms  # GenMsgCycleTime, what restbus tools read
    by_name = {s.name: s for s in msg.signals}
    for sig_name, start, length, signed, factor, lo, hi, unit in signals:
        s = by_name.pop(sig_name)
        assert (s.start, s.length, s.byte_order, s.is_signed) == (start, length, "little_endian", signed), (
            sig_name
        )
        assert s.scale == pytest.approx(factor, rel=1e-15) and s.offset == 0, sig_name
        assert (s.minimum, s.maximum) == (pytest.approx(lo, rel=1e-12), pytest.approx(hi, rel=1e-12)), (
            sig_name
        )
        assert s.unit == unit, sig_name
    seq, crc = by_name.pop("SEQ"), by_name.pop("CRC")
    assert (seq.start, seq.length, seq.is_signed) == (48, 8, False)
    assert (crc.start, crc.length, crc.is_signed) == (56, 8, False)
    assert not by_name, f"signals not in the ICD: {sorted(by_name)}"
    receivers = {r for s in msg.signals for r in s.receivers}
    assert receivers == ({"OBC"} if sender == "ESTIMATOR" else {"ESTIMATOR"})


def test_mode_has_the_icd_names(db):
    mode = db.get_message_by_name("ATT_STATUS").get_signal_by_name("MODE")
    assert {int(k): str(v) for k, v in mode.choices.items()} == {
        0: "INIT",
        1: "CONVERGING",
        2: "TRACKING",
        3: "DEGRADED",
        4: "FAULT",
    }
