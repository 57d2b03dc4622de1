"""The emulator as a CANopen node (sim_bus/canopen_node.py through hil.app.emulate), judged by a
master built with the canopen library on python-can's virtual bus: the boot-up frame, the
heartbeat at the EDS's 0x1017 period, NMT stop and start gating the TPDOs (TIME, the flight
computer's, going on), and TPDO1 read through canopen's own PDO maps of example-imu.eds matching the
truth within one step of its 4 mdps."""

from __future__ import annotations

import math
import threading
import time
from datetime import timedelta

import can
import canopen
import numpy as np
import pytest
from canopen import timestamp
from canopen_peer import CANOPEN_EPOCH, CANOPEN_PROFILE, IMU_EDS, NODE_ID

from hil.app.emulate import emulate
from hil.config.scenario import Scenario, load_scenario, with_overrides
from hil.icd.profile import load_profile
from hil.io.truth_file import read_truth
from hil.physics.epoch import parse_epoch_utc
from hil.resources import LEO_IGRF_SCENARIO

HEARTBEAT = 0x700 + NODE_ID
TPDO1, TPDO2, TPDO3, TIME = 0x180 + NODE_ID, 0x280 + NODE_ID, 0x380 + NODE_ID, 0x100
TPDOS = {TPDO1, TPDO2, TPDO3}
STOPPED, OPERATIONAL = 0x04, 0x05
GYRO_STEP_RAD_S = math.radians(4e-3)  # example-canopen.toml: raw counts of 4 mdps
COMPILE_S = 600.0  # the longest the emulation may take to start
GYRO_AXES = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]])  # example-canopen.toml: omega_board = axes @ s


class Seen(can.Listener):
    """Every frame the master's bus receives, with its arrival on the monotonic clock (the
    emulator's bus keeps its own stamps: the emulation's time, not the wall's)."""

    def __init__(self) -> None:
        self.frames: list[tuple[float, int, bytes]] = []
        self.cond = threading.Condition()

    def on_message_received(self, msg: can.Message) -> None:
        with self.cond:
            self.frames.append((time.monotonic(), msg.arbitration_id, bytes(msg.data)))
            self.cond.notify_all()

    def wait(self, can_id: int, after: float, data: bytes | None = None, timeout: float = 5.0) -> float:
        """The arrival of the first frame ``can_id`` (with ``data``) after ``after``."""

        def found() -> float | None:
            return next(
                (t for t, i, d in self.frames if t > after and i == can_id and data in (None, d)), None
            )

        with self.cond:
            assert self.cond.wait_for(lambda: found() is not None, timeout), (hex(can_id), data, after)
            return found()  # type: ignore[return-value]

    def between(self, can_ids: set[int], t0: float, t1: float) -> list[tuple[float, int, bytes]]:
        with self.cond:
            return [f for f in self.frames if t0 < f[0] < t1 and f[1] in can_ids]


def sky(duration_s: float, **sections: dict) -> Scenario:
    """scenarios/leo-igrf.toml (it has an epoch_utc, which the TIME clock needs) for ``duration_s``."""
    return with_overrides(load_scenario(LEO_IGRF_SCENARIO), simulation={"duration_s": duration_s}, **sections)


def settled(count, target: int, timeout: float = 10.0) -> int:
    """``count()`` once it reaches ``target`` (the master's receive thread catching up with
    the emulation), or at ``timeout``."""
    deadline = time.monotonic() + timeout
    while count() < target and time.monotonic() < deadline:
        time.sleep(0.05)
    return count()


class Master:
    """A canopen Network on the channel with the node of example-imu.eds as a RemoteNode; the
    emulation (hil.app.emulate with the CANopen profile) in a thread beside it."""

    def __init__(self, channel: str) -> None:
        self.channel = channel
        self.seen = Seen()
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.1  # its receive thread's poll: disconnect waits for one
        self.network.listeners.append(self.seen)
        self.network.connect(interface="virtual", channel=channel)
        self.remote = self.network.add_node(NODE_ID, str(IMU_EDS))
        self.result: list = []
        self.thread: threading.Thread | None = None

    def emulate(self, sc, **kwargs) -> None:
        profile = load_profile(CANOPEN_PROFILE, sc.simulation.epoch_utc)
        config = {"interface": "virtual", "channel": self.channel}

        def run() -> None:
            try:
                self.result.append(emulate(sc, config, profile=profile, **kwargs))
            except BaseException as exc:  # re-raised by join
                self.result.append(exc)

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()

    def join(self, timeout: float = COMPILE_S):
        assert self.thread is not None
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "the emulation did not end"
        (result,) = self.result
        if isinstance(result, BaseException):
            raise result
        return result

    def close(self) -> None:
        if self.thread is not None:
            self.thread.join(COMPILE_S)
        self.network.disconnect()


@pytest.fixture
def master():
    m = Master(f"canopen-node-{time.monotonic_ns()}")
    yield m
    m.close()


def test_heartbeat_at_its_period_and_nmt_stop_and_start_gate_the_tpdos(master):
    """Boot-up 0x00, then the heartbeat every 0x1017 ms (1000, read by SDO), OPERATIONAL (a stop
    to another node changes nothing); NMT stop to the node's id: no TPDO after it, TIME frames
    on, heartbeat 0x04; NMT start to all (node 0): TPDOs back, heartbeat 0x05; reset
    communication: the boot-up frame again, and TPDOs; the summary counts what was withheld."""
    sc = sky(10.0)
    t0 = time.monotonic()
    master.emulate(sc, speed=1.0)
    seen = master.seen
    # The compiled kernels load in a second; compiling them, after an edit, takes minutes.
    boot = seen.wait(HEARTBEAT, t0, b"\x00", timeout=COMPILE_S)
    first = seen.wait(TPDO1, boot, timeout=COMPILE_S)
    # PRE-OPERATIONAL after the boot-up, then OPERATIONAL by itself (auto_start)
    assert seen.between({HEARTBEAT}, boot, math.inf)[0][2] in (b"\x7f", b"\x05")
    assert master.remote.sdo[0x1017].raw == 1000  # the EDS's producer heartbeat time, over SDO
    master.network.send_message(0, [0x02, NODE_ID + 1])  # a stop to another node: not this one's
    beats = [seen.wait(HEARTBEAT, first, timeout=2.5)]
    while len(beats) < 3:  # timed once the emulation runs (a kernel compiling holds the GIL)
        beats.append(seen.wait(HEARTBEAT, beats[-1], timeout=2.5))
    np.testing.assert_allclose(np.diff(beats), 1.0, atol=0.1)
    assert {d for _, _, d in seen.between({HEARTBEAT}, first, math.inf)} == {bytes([OPERATIONAL])}

    stop = time.monotonic()
    master.remote.nmt.state = "STOPPED"  # [0x02, 0x12] on 0x000
    seen.wait(HEARTBEAT, stop, bytes([STOPPED]), timeout=2.5)
    time.sleep(max(0.0, stop + 2.0 - time.monotonic()))
    start = time.monotonic()
    master.network.nmt.state = "OPERATIONAL"  # [0x01, 0x00]: to every node
    assert seen.between(TPDOS, stop + 0.1, start) == []
    assert len(seen.between({TIME}, stop + 0.1, start)) >= 1  # TIME at 1 Hz: not the node's
    assert seen.wait(TPDO1, start, timeout=1.0) - start < 0.5
    seen.wait(HEARTBEAT, start, bytes([OPERATIONAL]), timeout=2.5)
    reset = time.monotonic()
    master.remote.nmt.state = "RESET COMMUNICATION"  # [0x82, 0x12]: boot-up again, then started
    seen.wait(HEARTBEAT, reset, b"\x00", timeout=0.5)
    seen.wait(TPDO1, reset, timeout=0.5)

    summary = master.join().summary
    assert summary.sent["TIME"] == 11  # 10 s at 1 Hz, both ends
    withheld = summary.withheld
    assert set(withheld) == {"TPDO1", "TPDO2", "TPDO3"}, withheld
    assert 18 <= withheld["TPDO1"] <= 30, withheld  # 10 Hz for the 2 s to 2.6 s it was stopped
    received = settled(lambda: len(seen.between({TPDO1}, 0.0, math.inf)), summary.sent["TPDO1"])
    assert received == summary.sent["TPDO1"] == 101 - withheld["TPDO1"]


def test_a_master_reading_tpdo1_through_canopen_s_pdo_maps_gets_the_gyro_model_of_the_truth(master, tmp_path):
    """Noiseless boards, flat out: each TPDO1 canopen's PDO map of example-imu.eds decodes (read from
    the EDS, a callback per frame) is the gyro model applied to the truth, within one step;
    its mission time from the TIME frames, decoded with canopen's TIME_OF_DAY format."""
    sc = sky(60.0, gyro={"noise_rad_s": 0.0, "temp_noise_degc": 0.0}, mag={"noise_ut": 0.0})
    remote = master.remote
    remote.tpdo.read(from_od=True)
    gyro: list[tuple[float, list[int]]] = []
    remote.tpdo[1].add_callback(
        lambda pdo: gyro.append((pdo.timestamp, [pdo[f"GyroRate.{a}"].raw for a in "XYZ"]))
    )
    times: list[tuple[float, float]] = []
    epoch = parse_epoch_utc(sc.simulation.epoch_utc)

    def on_time(can_id: int, data: bytearray, stamp: float) -> None:
        ms, days = timestamp.TIME_OF_DAY_STRUCT.unpack(bytes(data))
        utc = CANOPEN_EPOCH + timedelta(days=days, milliseconds=ms)
        times.append((stamp, (utc - epoch).total_seconds()))

    master.network.subscribe(TIME, on_time)
    master.emulate(sc, truth_csv=tmp_path / "truth.csv")
    summary = master.join().summary
    assert settled(lambda: len(gyro), summary.sent["TPDO1"]) == summary.sent["TPDO1"] == 601
    assert len(times) == 61 and not summary.withheld

    truth = read_truth(tmp_path / "truth.csv")
    offset = np.median([stamp - mission for stamp, mission in times])
    t_s = np.array([stamp - offset for stamp, _ in gyro])
    rows = np.searchsorted(truth["t_s"], t_s - 1e-4)
    np.testing.assert_allclose(truth["t_s"][rows], t_s, atol=1e-4)  # a truth row at each reading
    misalignment = np.array(sc.gyro.misalignment) + np.array(sc.residuals.gyro_misalignment)
    omega = np.column_stack([truth[f"omega_{a}_rad_s"][rows] for a in "xyz"])
    drift = np.column_stack([truth[f"gyro_drift_{a}_rad_s"][rows] for a in "xyz"])
    expected = np.linalg.solve(misalignment, omega.T).T + drift
    decoded = np.array([raws for _, raws in gyro]) @ GYRO_AXES.T * GYRO_STEP_RAD_S
    np.testing.assert_allclose(decoded, expected, atol=GYRO_STEP_RAD_S)
    assert np.abs(decoded - expected).max() <= 0.5 * GYRO_STEP_RAD_S + 1e-9  # rounded, not truncated
