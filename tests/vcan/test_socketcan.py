"""The vcan suite: the real SocketCAN path on a kernel vcan0 (inside ci/vcan/vm.py's VM
when this host's kernel has no CAN). `make test-vcan` runs it."""

import dataclasses
import json
import math
import os
import subprocess
import time

import can
import numpy as np
import pytest
from livebus import (
    BUS,
    NO_CAPABILITIES,
    START_TIMEOUT_S,
    STUDY_RUN_S,
    VCAN0,
    attitude_errors_deg,
    errors_deg_at,
    hil,
    hil_here,
    needs_vcan0,
    rms,
    rows_of,
)

from hil.app.robustness import compare
from hil.icd.profile import icd_codec
from hil.icd.records import AttQuat, AttStatus, ObcTime
from hil.io.monitor import BusMonitor
from hil.io.truth_file import read_truth

pytestmark = needs_vcan0


def listened_errors_deg(kept: list, truth: dict, after_s: float) -> np.ndarray:
    """The attitude error of the estimates a listener decoded off the bus: each ATT_QUAT's
    bus stamp put on mission time by a straight line through the OBC_TIME frames' (stamp,
    mission time), its quaternion against the truth then, after ``after_s``."""
    clock = np.array([(r.timestamp_s, r.mission_time_s) for r in kept if isinstance(r, ObcTime)])
    slope, offset = np.polyfit(clock[:, 0], clock[:, 1], 1)
    quats = [r for r in kept if isinstance(r, AttQuat)]
    t_s = offset + slope * np.array([r.timestamp_s for r in quats])
    return errors_deg_at(t_s, np.array([r.q_orb2b for r in quats]), truth, after_s)


def test_emulate_and_estimate_as_separate_processes_match_the_in_process_run(study_run_90s, tmp_path, live):
    """``hil emulate`` and ``hil estimate`` on vcan0 with kernel timestamps, a third python-can
    listener decoding the estimates: the accuracy of the estimates it decoded is the
    in-process run's of the same scenario and duration (the same frames, the same seed),
    from 30 s on, and so is the service's own record's. The service runs with no privilege
    (no capability at all): a raw CAN socket needs none, only making vcan0 does."""
    duration, speed = 90.0, 1.5
    service = live.start_service(tmp_path / "est", unprivileged=True)
    caps = live.capabilities_of(service)
    assert caps["CapEff"] == caps["CapPrm"] == 0, caps
    bus = can.Bus(interface="socketcan", channel="vcan0")
    monitor = BusMonitor(icd_codec(), keep=(ObcTime, AttQuat, AttStatus))
    notifier = can.Notifier(bus, [monitor])
    try:
        live.run(
            *hil(
                "emulate",
                *BUS,
                "-d",
                str(duration),
                "--speed",
                str(speed),
                "--record",
                str(tmp_path / "cap.log"),
            )
        )
        time.sleep(2.0)
    finally:
        notifier.stop()
        bus.shutdown()
    stats = live.stop_service(service, tmp_path / "est")
    # Every frame received and used, estimates at 10 Hz decoded by an independent node.
    assert stats["rejected"] == {} and stats["lost"] == {} and "late" not in stats["estimator"], stats
    statuses = [r for r in monitor.kept if isinstance(r, AttStatus)]
    assert len(statuses) == stats["estimates_published"] > 0.97 * duration * 10, stats
    truth = read_truth(tmp_path / "cap.log.truth.csv")
    inproc, inproc_folder = study_run_90s
    assert duration == STUDY_RUN_S
    assert inproc.node_stats["estimates_published"] == pytest.approx(stats["estimates_published"], rel=0.01)
    live_err = attitude_errors_deg(rows_of(tmp_path / "est"), truth, 30.0)
    inproc_err = attitude_errors_deg(rows_of(inproc_folder), truth, 30.0)
    bus_err = listened_errors_deg(monitor.kept, truth, 30.0)
    assert len(live_err) == pytest.approx(len(inproc_err), abs=5)
    assert len(bus_err) == pytest.approx((duration - 30.0) * 10, abs=5)  # the estimates at 10 Hz
    assert rms(live_err) < 1.2 * rms(inproc_err) + 0.1, (rms(live_err), rms(inproc_err))
    assert rms(bus_err) < 1.2 * rms(inproc_err) + 0.1, (rms(bus_err), rms(inproc_err))


@pytest.mark.skipif(os.geteuid() != 0, reason="the bus_off fault takes vcan0 down and up: root only")
def test_a_bus_off_under_the_service_is_reopened_and_said_once(study_run_90s, tmp_path, live):
    """The emulator's bus_off fault takes vcan0 down for 3 s (what the nodes see of a
    controller gone bus-off that restarts): the service says so once, reopens the bus with
    back-off when it is back, says that once, and goes on estimating from the frames after,
    back to the error of the in-process run without the fault (the figures ``hil faults``
    gives for the other faults, in bus_off.json)."""
    duration, speed, start_s, end_s = 90.0, 1.5, 20.0, 23.0
    service = live.start_service(tmp_path / "est")
    fault = f"bus_off:start_s={start_s},end_s={end_s}"
    emulate = (
        "emulate",
        *BUS,
        "-d",
        str(duration),
        "--speed",
        str(speed),
        "--record",
        str(tmp_path / "cap.log"),
    )
    done = live.run(*hil(*emulate, "--fault", fault))
    assert "send errors" in done.stdout  # the boards' frames while the link was down: counted, not fatal
    assert "its bus was down or errored" in done.stdout  # and the emulator's own recorder went on after it
    time.sleep(1.0)
    stats = live.stop_service(service, tmp_path / "est")
    said = service.said()
    assert said.count("reopening it, with back-off") == 1 and said.count("reopened after") == 1, said
    assert stats["bus_reopens"] == 1
    assert stats["lost"], stats  # the frames not sent meanwhile, counted as lost by SEQ

    truth = read_truth(tmp_path / "cap.log.truth.csv")
    clean, clean_folder = study_run_90s
    assert duration == STUDY_RUN_S
    assert clean.node_stats["lost"] == {}
    result = compare(
        "bus_off, 3 s (vcan0, cold start)",
        (rows_of(tmp_path / "est"), truth, stats["estimator"]),
        (rows_of(clean_folder), truth, {}),
        start_s,
        end_s,
        duration,
    )
    figures = {
        k: None if isinstance(v, float) and math.isnan(v) else v
        for k, v in dataclasses.asdict(result).items()
    }
    (tmp_path / "bus_off.json").write_text(
        json.dumps(figures, indent=2)
    )  # NaN: no estimate during the outage
    print(result)
    assert result.recovery_s < duration - end_s - 10.0, result  # back for good, well before the end


@pytest.mark.skipif(os.geteuid() != 0, reason="the bus_off fault takes vcan0 down and up: root only")
def test_a_run_that_ends_inside_a_bus_off_window_brings_vcan0_back_up(tmp_path):
    """A window with no end (bus_off:start_s=2) would otherwise leave vcan0 down after the run."""
    said = hil_here("emulate", *BUS, "-d", "4", "--speed", "4", "--fault", "bus_off:start_s=2")
    assert "send errors" in said  # it was down for the run's last 2 s
    assert (VCAN0 / "operstate").read_text().strip() != "down"


def test_a_bus_off_fault_without_the_right_to_take_the_link_down_is_one_line(tmp_path):
    """Without CAP_NET_ADMIN (as any user but root) ``ip link set`` fails: the emulator says
    so in one line and exits 2, no traceback."""
    drop = NO_CAPABILITIES if os.geteuid() == 0 else ()
    cmd = [*drop, *hil("emulate", *BUS, "-d", "3", "--fault", "bus_off:start_s=0,end_s=1")]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=START_TIMEOUT_S)
    assert done.returncode == 2, done.stderr
    (line,) = done.stderr.strip().splitlines()[-1:]
    assert line.startswith("hil emulate: error: bus_off fault: `ip link set vcan0 down` failed"), done.stderr
    assert "Traceback" not in done.stderr
