"""The estimator service on a live CANopen bus: ``run_service`` with the CANopen profile on
python-can's virtual bus, and beside it a CANopen node played by the canopen library itself (a
``LocalNode`` of example-imu.eds: boot-up, heartbeat, its TPDO maps transmitting) sending the first
120 s of the foreign capture sky-1200 as tests/canopen_peer.py converts it, with the TIME frames,
in order and 20 times faster than real time. The service takes every TPDO and TIME frame,
rejects only the node's NMT frames (foreign to it), keeps mission time on the TIME clock and
writes estimates; the profile has no [estimate] messages, so nothing goes on the bus."""

from __future__ import annotations

import threading
import time
from collections import Counter

import can
import canopen
from canopen_peer import CANOPEN_PROFILE, IMU_EDS, NODE_ID, icd_to_canopen
from helpers import FOREIGN, foreign_filter

from estimator.rows import read_rows
from hil.app.bus_profile import profile_for
from hil.app.service import run_service

SKY = "sky-1200"
SKY_EPOCH = "2026-04-10T06:02:00.000000Z"  # sky-1200.json
REPLAY_S = 120.0  # of the capture's mission time
SPEED = 20.0
TIME_COB_ID = 0x100
# The service's warm-up loads the compiled kernels in a second; compiling them, after an edit
# of the estimator, takes minutes on a slow machine.
START_TIMEOUT_S = 600.0


class Received(can.Listener):
    """What the peer's bus receives: only the service could send it."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)


def play(channel: str, frames: list[can.Message], listening: threading.Event, sent: Counter, heard: Received):
    """The CANopen node of example-imu.eds on ``channel``: boot-up, heartbeat (0x1017) and OPERATIONAL,
    canopen's way; then each TPDO of ``frames`` through its own TPDO map (the map's data set,
    ``transmit``) and each TIME frame as the flight computer's, paced at SPEED."""
    assert listening.wait(START_TIMEOUT_S), "the service never said it listens"
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.1  # its receive thread's poll: disconnect waits for one
    network.listeners.append(heard)
    network.connect(interface="virtual", channel=channel)
    node = canopen.LocalNode(NODE_ID, canopen.import_od(str(IMU_EDS), NODE_ID))
    network.add_node(node)
    try:
        node.tpdo.read(from_od=True)
        maps = {m.cob_id: m for m in node.tpdo.map.values() if m.enabled}
        node.nmt.state = "INITIALISING"  # the boot-up frame
        node.nmt.state = "PRE-OPERATIONAL"  # canopen starts the heartbeat here
        node.nmt.state = "OPERATIONAL"
        wall0, stamp0 = time.monotonic(), frames[0].timestamp
        for msg in frames:
            delay = wall0 + (msg.timestamp - stamp0) / SPEED - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if msg.arbitration_id in maps:
                pdo = maps[msg.arbitration_id]
                pdo.data[:] = msg.data
                pdo.transmit()
            else:
                assert msg.arbitration_id == TIME_COB_ID, msg
                network.send_message(TIME_COB_ID, msg.data)
            sent[msg.arbitration_id] += 1
    finally:
        node.nmt.stop_heartbeat()
        network.disconnect()


def test_the_service_estimates_from_a_live_canopen_node(tmp_path):
    converted = tmp_path / "sky-canopen.log"
    icd_to_canopen(FOREIGN / f"{SKY}.log", converted, IMU_EDS, NODE_ID, SKY_EPOCH)
    with can.LogReader(converted) as reader:
        every = list(reader)
    frames = [m for m in every if m.timestamp - every[0].timestamp <= REPLAY_S]
    cfg = foreign_filter(SKY)  # its epoch: the TIME clock's mission time
    said: list[str] = []
    listening = threading.Event()
    sent: Counter = Counter()
    heard = Received()
    channel = f"canopen-live-{time.monotonic_ns()}"

    def say(text: str) -> None:
        said.append(text)
        if text.startswith("listening"):
            listening.set()

    failed: list[BaseException] = []

    def peer_run() -> None:
        try:
            play(channel, frames, listening, sent, heard)
        except BaseException as exc:  # re-raised below, in the test's thread
            failed.append(exc)

    peer = threading.Thread(target=peer_run)
    peer.start()
    try:
        served = run_service(
            cfg,
            {"interface": "virtual", "channel": channel},
            out=tmp_path / "est",
            rerun_target=None,
            duration_s=REPLAY_S / SPEED + 2.0,
            say=say,
            profile=profile_for(CANOPEN_PROFILE, cfg),
        )
    finally:
        listening.set()  # a service that failed to start leaves the peer waiting no longer
        peer.join(60)
    assert not peer.is_alive()
    if failed:
        raise failed[0]

    stats = served.stats
    tpdo1, tpdo2, tpdo3 = (0x180 + NODE_ID, 0x280 + NODE_ID, 0x380 + NODE_ID)
    assert sent[tpdo1] > 1000 and sent[tpdo2] > 1000 and sent[TIME_COB_ID] > 100, sent
    got = stats["accepted_by_record"]
    assert got["GYRO_RATE"] == sent[tpdo1] and got["MAG_FIELD"] == sent[tpdo2], (got, sent)
    assert got["GYRO_HK"] == got["MAG_HK"] == sent[tpdo3] and got["OBC_TIME"] == sent[TIME_COB_ID], got
    # The node's boot-up and heartbeats (0x712) are all it rejects: not frames of the profile.
    assert set(stats["rejected"]) == {"unknown_id"} and stats["rejected"]["unknown_id"] >= 1 + 5, stats
    assert stats["lost"] == {}
    assert stats["clock"]["source"] == "obc", stats["clock"]
    assert len(read_rows(served.folder / "estimates.csv")) > 0
    assert sum("no [estimate] messages" in line for line in said) == 1, said
    assert heard.frames == [], heard.frames[:3]  # the service sent nothing onto the bus
