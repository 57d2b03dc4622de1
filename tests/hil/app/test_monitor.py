"""The monitor's table and JSON: a snapshot made by hand, the DBC's names and units."""

import math

from hil.app.monitor import render_table, signal_formats, snapshot_dict, table_rows
from hil.icd.records import AttStatus, Flags, GyroHk, GyroRate, HkStatus, MagField, Mode
from hil.io.monitor import FrameStats, MonitorSnapshot


def hand_made_snapshot():
    hk = GyroHk(5.0, 9, 41.25, HkStatus.SATURATED | HkStatus.OVERTEMP)
    status = AttStatus(5.1, 3, 0.25, 2e-5, Mode.TRACKING, Flags.GYRO_STALE | Flags.RESET)
    return MonitorSnapshot(
        (
            FrameStats("GYRO_RATE", 0x0A0, 412, 409, 2, {"bad_crc": 3}, 40.04, 39.9, GyroRate(5.0, 7, (0.5, -0.25, 1e-3))),
            FrameStats("MAG_FIELD", 0x0B0, 200, 199, 0, {"wrong_dlc": 1}, 20.0, 20.0, MagField(5.0, 1, (-12.5, 40.0, 3.25))),
            FrameStats("GYRO_HK", 0x0A1, 5, 5, 0, {}, 1.0, 1.0, hk),
            FrameStats("ATT_STATUS", 0x0C2, 50, 50, 0, {}, 10.0, 10.0, status),
            FrameStats("ATT_QUAT", 0x0C0),
        ),
        received=668,
        foreign=1,
        window_s=5.0,
        elapsed_s=5.5,
    )  # fmt: skip


def test_the_table_names_each_frame_with_its_counts_and_last_value_in_the_dbc_s_units(codec):
    formats = signal_formats(codec)
    text = render_table(hand_made_snapshot(), formats, "virtual:bench")
    lines = text.splitlines()
    assert lines[0].startswith("hil monitor: virtual:bench, 5.5 s")
    rows = {line.split()[0]: line for line in lines[2:-1]}
    assert list(rows) == ["GYRO_RATE", "GYRO_HK", "MAG_FIELD", "ATT_QUAT", "ATT_STATUS"]  # by identifier
    assert rows["GYRO_RATE"].split()[1:7] == ["0x0A0", "40.0", "412", "2", "3", "0"]
    assert rows["GYRO_RATE"].endswith("RATE (+0.50000, -0.25000, +0.00100) rad/s")
    assert rows["MAG_FIELD"].endswith("wrong_dlc 1     FIELD (-12.500, +40.000, +3.250) µT")
    assert rows["GYRO_HK"].endswith("TEMP 41.25 °C  STATUS SATURATED|OVERTEMP")
    assert rows["ATT_STATUS"].endswith(
        "SIGMA_ATT 0.250 deg  SIGMA_RATE 0.000020 rad/s  MODE TRACKING  FLAGS GYRO_STALE|RESET"
    )
    assert rows["ATT_QUAT"].split()[1:] == ["0x0C0", "–", "0", "0", "0", "0", "–"]
    assert (
        lines[-1]
        == "total: received 668, accepted 663, lost 2, rejected: bad_crc 3, unknown_id 1, wrong_dlc 1"
    )
    # The columns line up: each value of the last column starts where its header does.
    start = lines[1].index("LAST VALUE")
    assert all(line[start - 2 : start] == "  " and line[start] != " " for line in lines[1:-1])
    assert len(table_rows(hand_made_snapshot(), formats)) == 6


def test_a_fault_estimate_s_unknown_sigmas_are_said_so(codec):
    fault = AttStatus(1.0, 0, 65.535, 0.065535, Mode.FAULT, Flags.STATE_INVALID | 0x40)
    snap = MonitorSnapshot(
        (FrameStats("ATT_STATUS", 0x0C2, 1, 1, 0, {}, math.nan, math.nan, fault),), 1, 0, 5.0, 1.0
    )
    row = render_table(snap, signal_formats(codec), "x").splitlines()[2]
    assert row.endswith("SIGMA_ATT unknown  SIGMA_RATE unknown  MODE FAULT  FLAGS STATE_INVALID|0x40")


def test_the_json_gives_each_frame_s_units_as_the_dbc_has_them(codec):
    out = snapshot_dict(hand_made_snapshot(), signal_formats(codec), "virtual:bench")
    for name, frame in out["frames"].items():
        msg = codec.db.get_message_by_name(name)
        dbc_units = {s.name: s.unit for s in msg.signals if s.unit}
        assert frame["units"] == dbc_units
    status = out["frames"]["ATT_STATUS"]["last"]
    assert status["labels"] == {"MODE": "TRACKING", "FLAGS": "GYRO_STALE|RESET"}
    assert status["signals"]["SIGMA_RATE"] == 2e-5
    assert out["rejected"] == {"bad_crc": 3, "unknown_id": 1, "wrong_dlc": 1}
    assert out["frames"]["ATT_QUAT"]["last"] is None


def test_a_vendor_profile_is_shown_in_its_own_names_and_units():
    """hil monitor --profile: the vendor's frames (cantools' encoder) under the vendor's message
    and signal names, their values back in its units and its signals' axes."""
    import can
    import cantools
    from helpers import REPO

    from hil.icd.profile import load_profile
    from hil.io.monitor import BusMonitor

    profiles = REPO / "profiles"
    db = cantools.database.load_file(str(profiles / "example-vendor.dbc"))
    codec = load_profile(profiles / "example-vendor.toml").codec
    gyro, mag = db.get_message_by_name("IMU_GYRO"), db.get_message_by_name("MAG_VEC")
    frames = [
        can.Message(timestamp=1.0, arbitration_id=gyro.frame_id, is_extended_id=True,
                    data=gyro.encode({"GX": 1.5, "GY": -0.25, "GZ": 0.002, "GYRO_CNT": 3})),
        can.Message(timestamp=1.0, arbitration_id=mag.frame_id, is_extended_id=True,
                    data=mag.encode({"MX": 120.0, "MY": -300.5, "MZ": 5.0, "MAG_CNT": 3})),
    ]  # fmt: skip
    monitor = BusMonitor(codec)
    for msg in frames:
        monitor.on_message_received(msg)
    text = render_table(monitor.snapshot(1.0), signal_formats(codec), "virtual:x")
    rows = {line.split("  ")[0]: line for line in text.splitlines()[2:-1]}
    assert rows["GYRO_RATE (IMU_GYRO)"].endswith("GX 1.500 deg/s  GY -0.250 deg/s  GZ 0.002 deg/s")
    assert rows["MAG_FIELD (MAG_VEC)"].endswith("MX 120.00 mG  MY -300.50 mG  MZ 5.00 mG")
    assert "0x18FF1021" in rows["GYRO_RATE (IMU_GYRO)"]
