"""The vcan suite: the real SocketCAN path on a kernel vcan0 (inside ci/vcan/vm.py's VM
when this host's kernel has no CAN). `make test-vcan` runs it."""

import time
from pathlib import Path

import can
import pytest
from livebus import BUS, attitude_errors_deg, hil, rms, rows_of

from estimator.config import load_filter
from estimator.pipeline import run_in_process
from hil.codec import AttStatus, Codec
from hil.monitor import BusMonitor
from hil.scenario import with_overrides
from hil.truth import read_truth

pytestmark = pytest.mark.skipif(
    not Path("/sys/class/net/vcan0").exists(), reason="needs a real vcan0: make test-vcan"
)


def test_emulate_and_estimate_as_separate_processes_match_the_in_process_run(seed, tmp_path, live):
    """``hil emulate`` and ``hil estimate`` on vcan0 with kernel timestamps, a third python-can
    listener decoding the estimates: the accuracy is the in-process run's of the same
    scenario and duration (the same frames, the same seed), from 30 s on."""
    duration, speed = 90.0, 1.5
    service = live.start_service(tmp_path / "est")
    bus = can.Bus(interface="socketcan", channel="vcan0")
    monitor = BusMonitor(Codec.load(), keep=(AttStatus,))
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
    assert len(monitor.kept) == stats["estimates_published"] > 0.97 * duration * 10, stats
    truth = read_truth(tmp_path / "cap.truth.csv")
    inproc = run_in_process(with_overrides(seed, simulation={"duration_s": duration}), load_filter(),
                            tmp_path / "inproc", rerun_target=None)  # fmt: skip
    assert inproc.node_stats["estimates_published"] == pytest.approx(stats["estimates_published"], rel=0.01)
    live_err = attitude_errors_deg(rows_of(tmp_path / "est"), truth, 30.0)
    inproc_err = attitude_errors_deg(rows_of(tmp_path / "inproc"), truth, 30.0)
    assert len(live_err) == pytest.approx(len(inproc_err), abs=5)
    assert rms(live_err) < 1.2 * rms(inproc_err) + 0.1, (rms(live_err), rms(inproc_err))


def test_a_bus_off_under_the_service_is_reopened_and_said_once(tmp_path, live):
    """The emulator's bus_off fault takes vcan0 down for 3 s (what the nodes see of a
    controller gone bus-off that restarts): the service says so once, reopens the bus with
    back-off when it is back, says that once, and goes on estimating from the frames after."""
    service = live.start_service(tmp_path / "est")
    done = live.run(
        *hil("emulate", *BUS, "-d", "30", "--speed", "1", "--fault", "bus_off:start_s=10,end_s=13")
    )
    assert "send errors" in done.stdout  # the boards' frames while the link was down: counted, not fatal
    time.sleep(1.0)
    stats = live.stop_service(service, tmp_path / "est")
    said = service.stderr.read()
    assert said.count("reopening it, with back-off") == 1 and said.count("reopened after") == 1, said
    assert stats["bus_reopens"] == 1
    t = rows_of(tmp_path / "est")[:, 0]
    assert t.max() > 25.0  # estimates from the frames after the outage
    assert stats["lost"], stats  # the frames not sent meanwhile, counted as lost by SEQ
