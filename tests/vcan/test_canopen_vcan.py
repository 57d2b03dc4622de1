"""The vcan suite on a CANopen bus: ``hil emulate`` and ``hil estimate`` with the CANopen profile
(profiles/example-canopen.toml, its node example-imu.eds) as two processes on vcan0. The emulator is
that node (sim_bus/canopen_node.py: boot-up, heartbeat by the kernel's broadcast manager, its
TPDOs) and sends the TIME frames; the service takes every TPDO and TIME frame, keeps mission
time on the TIME clock and estimates."""

from __future__ import annotations

from collections import Counter

import can
from canopen_peer import CANOPEN_PROFILE, NODE_ID
from livebus import BUS, Service, hil, needs_vcan0, rows_of

from hil.config.scenario import load_scenario
from hil.resources import FLIGHT_FILTER, LEO_IGRF_SCENARIO

pytestmark = needs_vcan0

SCENARIO = LEO_IGRF_SCENARIO  # an epoch_utc, which the TIME clock needs
HEARTBEAT, TPDO1, TPDO2, TPDO3, TIME = (
    0x700 + NODE_ID,
    0x180 + NODE_ID,
    0x280 + NODE_ID,
    0x380 + NODE_ID,
    0x100,
)


def flight_filter_on(scenario, folder):
    """filters/flight.toml on ``scenario``'s model (``hil estimate`` has no --scenario): the
    epoch that maps the TIME frames' UTC to mission time is the scenario's."""
    text = FLIGHT_FILTER.read_text(encoding="utf-8")
    line = 'scenario = "../scenarios/seed.toml"'
    assert text.count(line) == 1
    path = folder / "flight-leo-igrf.toml"
    path.write_text(text.replace(line, f'scenario = "{scenario}"'), encoding="utf-8")
    return path


def test_emulate_and_estimate_on_the_canopen_profile_as_separate_processes(tmp_path, live):
    """60 s of leo-igrf at twice real time: the service accepts each TPDO and TIME frame the
    emulator's capture holds, rejects only the node's boot-up and heartbeats (not the profile's
    frames), takes mission time from TIME, writes estimates and publishes nothing (no
    [estimate] messages in the profile), saying so once."""
    duration, speed = 60.0, 2.0
    out = tmp_path / "est"
    profile = ("--profile", str(CANOPEN_PROFILE))
    flt = flight_filter_on(SCENARIO, tmp_path)
    service = Service(hil("estimate", *BUS, "-f", str(flt), *profile, "--rerun", "none", "-o", str(out)))
    live.procs.append(service.proc)
    service.wait_listening()
    capture = tmp_path / "cap.log"
    live.run(
        *hil(
            "emulate",
            *BUS,
            *profile,
            "-s",
            str(SCENARIO),
            "-d",
            str(duration),
            "--speed",
            str(speed),
            "--record",
            str(capture),
        )
    )
    stats = live.stop_service(service, out)

    with can.LogReader(capture) as reader:
        frames = list(reader)
    on_bus = Counter(m.arbitration_id for m in frames)
    beats = [bytes(m.data) for m in frames if m.arbitration_id == HEARTBEAT]
    assert beats[0] == b"\x00" and set(beats[1:]) <= {b"\x7f", b"\x05"}, beats[:3]  # boot-up, then started
    assert len(beats) >= duration / speed - 2  # one a second (0x1017)
    sc = load_scenario(SCENARIO)
    assert on_bus[TPDO1] == duration * sc.gyro.rate_hz + 1, on_bus  # both ends
    assert on_bus[TIME] == duration * sc.simulation.obc_time_rate_hz + 1, on_bus
    got = stats["accepted_by_record"]
    assert got["GYRO_RATE"] == on_bus[TPDO1] and got["MAG_FIELD"] == on_bus[TPDO2], (got, on_bus)
    assert got["GYRO_HK"] == got["MAG_HK"] == on_bus[TPDO3] and got["OBC_TIME"] == on_bus[TIME], (got, on_bus)
    assert stats["rejected"] == {"unknown_id": len(beats)} and stats["lost"] == {}, stats
    assert stats["clock"]["source"] == "obc", stats["clock"]
    assert len(rows_of(out)) > 0
    assert service.said().count("no [estimate] messages") == 1, service.said()
    assert set(on_bus) == {HEARTBEAT, TPDO1, TPDO2, TPDO3, TIME}, on_bus  # the service sent nothing
