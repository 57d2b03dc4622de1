"""can-utils as real peers on vcan0: candump records, canplayer plays, cangen floods."""

import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest
from livebus import BUS, START_TIMEOUT_S, hil, hil_here, needs_vcan0, rows_of

from estimator.rows import ROW, Q
from hil.icd.crc import e2e_crc
from hil.icd.profile import icd_codec
from hil.physics.quaternion import attitude_error_deg

pytestmark = needs_vcan0


def frames_in(path: Path) -> int:
    return sum(1 for line in path.read_text().splitlines() if line.startswith("("))


def disagreement_deg(rows_a: np.ndarray, rows_b: np.ndarray, after_s: float) -> np.ndarray:
    """Angle between two runs' attitudes at each row of ``rows_a`` after ``after_s``, against
    the row of ``rows_b`` of the same kind (a gyro step, a magnetometer update) nearest in
    mission time."""
    out = []
    for kind in np.unique(rows_a[:, ROW.kind]):
        a = rows_a[(rows_a[:, ROW.kind] == kind) & (rows_a[:, ROW.t_s] > after_s)]
        b = rows_b[rows_b[:, ROW.kind] == kind]
        ta, tb = a[:, ROW.t_s], b[:, ROW.t_s]
        j = np.clip(np.searchsorted(tb, ta), 1, len(tb) - 1)
        j -= np.abs(tb[j - 1] - ta) < np.abs(tb[j] - ta)  # the nearer of the two either side
        out.append(attitude_error_deg(a[:, Q], b[j][:, Q]))
    return np.concatenate(out)


def test_a_candump_capture_replays_to_the_estimates_of_python_can_s_own_capture(tmp_path, live):
    """``candump -l vcan0`` and a python-can Logger record the same session; ``hil replay``
    of either gives the same estimates. The files hold the same frames with the kernel's
    stamps, but candump truncates them to the µs and python-can rounds, so about half the
    stamps differ by 1 µs: mission times (3× the bus's at this speed) agree to 20 µs, the
    quaternions to 1e-6."""
    candump = live.spawn(["candump", "-l", "vcan0"], cwd=tmp_path)
    bus = can.Bus(interface="socketcan", channel="vcan0")
    logger = can.Logger(str(tmp_path / "python-can.log"))
    notifier = can.Notifier(bus, [logger])
    try:
        time.sleep(0.5)  # candump's socket bound
        live.run(*hil("emulate", *BUS, "-d", "60", "--speed", "3", "--truth", str(tmp_path / "truth.csv")))
        time.sleep(1.0)
    finally:
        notifier.stop()
        logger.stop()
        bus.shutdown()
        candump.send_signal(signal.SIGINT)
        candump.wait(10)
    (dump,) = tmp_path.glob("candump-*.log")
    assert frames_in(dump) == frames_in(tmp_path / "python-can.log") > 1300
    from_dump = live.replay(dump, tmp_path / "dump.replay")
    from_python_can = live.replay(tmp_path / "python-can.log", tmp_path / "python-can.replay")
    assert from_dump["bus"] == from_python_can["bus"]
    assert "late" not in from_dump["bus"]["estimator"], from_dump["bus"]
    a, b = rows_of(tmp_path / "dump.replay"), rows_of(tmp_path / "python-can.replay")
    assert a.shape == b.shape
    np.testing.assert_array_equal(a[:, ROW.kind], b[:, ROW.kind])
    np.testing.assert_array_equal(a[:, ROW.hypotheses], b[:, ROW.hypotheses])
    np.testing.assert_allclose(a[:, ROW.t_s], b[:, ROW.t_s], atol=2e-5)
    # Once one hypothesis is left (while several are, two with equal scores may swap places
    # as the best on a µs), the quaternions agree to 1e-6 (~1e-4°; an angle from acos is noisier).
    one = a[:, ROW.hypotheses] == 1
    assert one.sum() > 200  # the last ~15 s of the minute
    assert np.abs(a[one][:, Q] - b[one][:, Q]).max() < 1e-6


def test_canplayer_plays_a_capture_into_a_live_estimate(tmp_path, live):
    """A capture made elsewhere (python-can's virtual bus) played by ``canplayer`` onto
    vcan0 into ``hil estimate``: the live estimates are the offline replay's of that file
    (measured in the VM: 0.006° apart at most, from the kernel's restamping and the
    clock fit on it)."""
    capture = tmp_path / "cap.log"
    hil_here("emulate", "-i", "virtual", "-c", "made-elsewhere", "-d", "60", "--record", str(capture))
    service = live.start_service(tmp_path / "live")
    live.run(
        "canplayer", "-I", str(capture), timeout=300
    )  # the file's own timing, onto vcan0 (its interface)
    time.sleep(1.0)
    stats = live.stop_service(service, tmp_path / "live")
    offline = live.replay(capture, tmp_path / "offline")
    assert stats["received"] == stats["accepted"] == frames_in(capture)
    assert stats["lost"] == {} and "late" not in stats["estimator"], stats
    assert stats["estimates_published"] == pytest.approx(offline["bus"]["estimates_published"], abs=3)
    on_bus, off = rows_of(tmp_path / "live"), rows_of(tmp_path / "offline")
    apart = disagreement_deg(on_bus, off, 30.0)
    assert len(apart) > 550 and apart.max() < 0.05, np.percentile(apart, [50, 99, 100])


class Frames(can.Listener):
    """Every frame on the bus, (stamp, identifier, data), and whether a board's has come."""

    def __init__(self) -> None:
        self.frames: list[tuple[float, int, bytes]] = []
        self.messages: list[can.Message] = []
        self.boards_on = threading.Event()

    def on_message_received(self, msg: can.Message) -> None:
        data = bytes(msg.data)
        self.messages.append(msg)
        self.frames.append((msg.timestamp, msg.arbitration_id, data))
        if ours(msg.arbitration_id, data) and msg.arbitration_id not in ESTIMATES:
            self.boards_on.set()


CODEC = icd_codec()
ESTIMATES = {i for i, lay in CODEC.layouts.items() if lay.name.startswith("ATT_")}


def ours(frame_id: int, data: bytes) -> bool:
    """One of the ICD's frames, with a good CRC (a random frame is one by chance ~1e-5)."""
    return frame_id in CODEC.layouts and len(data) == 8 and e2e_crc(frame_id, data[:7]) == data[7]


def test_the_estimator_keeps_its_accuracy_through_a_cangen_flood(tmp_path, live):
    """``cangen`` floods random frames (random identifiers and payloads, seven bytes: every ICD
    frame has eight, so none can pass for one by chance, as one in a few hundred runs of random
    lengths did) and frames on MAG_FIELD's identifier with a bad CRC beside the boards, from the boards' first frame
    until before their last (an independent listener checks it: in the VM a process takes
    ~35 s to start, longer than a flood begun with it would last): every one is counted as
    foreign or bad, none is used, and the attitude is the one the boards' frames alone give.
    "Alone" is the boards' frames as the listener saw them, kernel stamps and all, replayed
    offline: in the VM the flood's load moves those stamps (a minute's cold start from a run
    without the flood measured 1.4 deg against 3.2 deg), which is the bus's timing, not a
    flood frame used."""
    random_frames, bad_crc_frames = 1250, 100  # each 25 s long, inside the boards' 40 s
    garbage = bytes.fromhex("0102030405060708")
    assert e2e_crc(0x0B0, garbage[:7]) != garbage[7]  # so the CRC check must reject it
    service = live.start_service(tmp_path / "live")
    bus = can.Bus(interface="socketcan", channel="vcan0")
    seen = Frames()
    notifier = can.Notifier(bus, [seen])
    try:
        emulate = live.spawn(
            hil("emulate", *BUS, "-d", "60", "--speed", "1.5"),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        assert seen.boards_on.wait(START_TIMEOUT_S), "no board frame on vcan0"
        floods = [
            live.spawn(
                ["cangen", "vcan0", "-g", "20", "-I", "r", "-L", "7", "-D", "r", "-n", str(random_frames)]
            ),
            live.spawn(
                [
                    "cangen",
                    "vcan0",
                    "-g",
                    "250",
                    "-I",
                    "0B0",
                    "-L",
                    "8",
                    "-D",
                    garbage.hex(),
                    "-n",
                    str(bad_crc_frames),
                ]
            ),
        ]
        emulated, _ = emulate.communicate(timeout=300)
        assert emulate.returncode == 0, emulated
        assert all(flood.wait(60) == 0 for flood in floods)
        time.sleep(1.0)
    finally:
        notifier.stop()
        bus.shutdown()
    stats = live.stop_service(service, tmp_path / "live")
    boards = [t for t, i, d in seen.frames if ours(i, d) and i not in ESTIMATES]
    foreign = [t for t, i, d in seen.frames if not ours(i, d)]
    assert len(foreign) == random_frames + bad_crc_frames
    assert boards[0] < min(foreign) and max(foreign) < boards[-1]  # the floods were beside the boards
    sent = int(re.search(r"\(total (\d+)\)", emulated).group(1))
    rejected = stats["rejected"]
    assert stats["received"] == sent + random_frames + bad_crc_frames, stats
    assert sum(rejected.values()) == random_frames + bad_crc_frames, stats
    assert rejected["bad_crc"] >= bad_crc_frames and rejected["unknown_id"] > 0.9 * random_frames, stats
    assert stats["accepted"] == sent and "late" not in stats["estimator"], stats
    with can.Logger(str(tmp_path / "boards.log")) as boards_only:
        for msg in seen.messages:
            if ours(msg.arbitration_id, bytes(msg.data)) and msg.arbitration_id not in ESTIMATES:
                boards_only(msg)
    alone = live.replay(tmp_path / "boards.log", tmp_path / "alone")
    assert alone["bus"]["accepted"] == sent, alone["bus"]
    apart = disagreement_deg(rows_of(tmp_path / "live"), rows_of(tmp_path / "alone"), 30.0)
    assert len(apart) > 550 and apart.max() < 0.05, np.percentile(apart, [50, 99, 100])
