"""``hil estimate`` and ``hil emulate`` as two processes on python-can's udp_multicast, the bus
between processes on a machine without CAN (docs/cli.md, buses). The multicast loops the
service's estimate frames back to it: its recording still has each one once, on the group's
name (it had each twice, on a channel named vcan0). The test takes a group and a port no other
socket holds, so that parallel runs never mix."""

from __future__ import annotations

import itertools
import json
import signal
import socket
import subprocess
import sys
import threading
from collections import defaultdict

import can

from hil.icd.profile import icd_codec
from hil.icd.records import AttQuat, AttRate, AttStatus
from hil.resources import DEFAULT_FILTER

# The service's warm-up loads the compiled kernels in seconds; compiling them (a cold cache,
# after an edit of the sources) takes minutes on a slow machine.
START_TIMEOUT_S = 600.0
MISSION_S = 20
SPEED = 4


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
        s.bind(("::", 0))
        return s.getsockname()[1]


def hil(*args: str) -> list[str]:
    return [sys.executable, "-m", "hil", *args]


class Said:
    """A process's stderr, drained by a thread as it comes (a full pipe would stall it)."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self.listening = threading.Event()
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen) -> None:
        for line in proc.stderr:
            self.lines.append(line)
            if "listening" in line:
                self.listening.set()
        self.listening.set()  # it has exited without saying so

    def text(self) -> str:
        self._thread.join(10)
        return "".join(self.lines)


def test_two_processes_on_udp_multicast_record_each_estimate_once_on_the_group(tmp_path):
    port = free_udp_port()
    group = f"ff11::4849:ffff:{port:x}"
    bus = ("-i", "udp_multicast", "-c", group, "--bus-kwargs", f"port={port}")
    out, capture = tmp_path / "est", tmp_path / "capture.log"
    estimate = hil("estimate", *bus, "-f", str(DEFAULT_FILTER), "--rerun", "none", "-o", str(out))
    service = subprocess.Popen([*estimate, "-r", str(capture)], stderr=subprocess.PIPE, text=True)
    said = Said(service)
    try:
        assert said.listening.wait(START_TIMEOUT_S) and service.poll() is None, said.text()
        emulate = hil("emulate", *bus, "-d", str(MISSION_S), "--speed", str(SPEED))
        done = subprocess.run(emulate, capture_output=True, text=True, timeout=START_TIMEOUT_S)
        assert done.returncode == 0, done.stderr
    finally:
        service.send_signal(signal.SIGTERM)
        rc = service.wait(120)
    assert rc == 0, said.text()
    stats = json.loads((out / "stats.json").read_text())
    with can.LogReader(capture) as reader:
        frames = list(reader)

    codec = icd_codec()
    estimate_ids = {codec.frame_id(r) for r in (AttQuat, AttRate, AttStatus)}
    published = [m for m in frames if m.arbitration_id in estimate_ids]
    assert stats["estimates_published"] > 5 * MISSION_S  # at 10 Hz, after the filter's start
    assert len(published) == 3 * stats["estimates_published"]  # each estimate once, not twice
    assert len(frames) - len(published) == stats["received"] > 0  # and every frame received, once
    assert not stats["estimator"].get("estimate_frames_ignored")  # its own frames never came back
    assert not set(stats["lost"]) & {"ATT_QUAT", "ATT_RATE", "ATT_STATUS"}
    seqs = defaultdict(list)  # SEQ, byte 6 of each estimate frame: one up from the one before
    for m in published:
        seqs[m.arbitration_id].append(m.data[6])
    for frame_seqs in seqs.values():
        assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(frame_seqs))
    last_seen: dict[tuple[int, bytes], float] = {}
    for m in frames:  # no frame twice within 0.1 s (the loop-back came ~30 ms after the frame)
        key = (m.arbitration_id, bytes(m.data))
        assert m.timestamp - last_seen.get(key, -1.0) > 0.1, m
        last_seen[key] = m.timestamp
    assert {m.channel for m in frames} == {group}  # the group, not the writer's default vcan0
