"""The vcan suite: the real SocketCAN path on a kernel vcan0 (inside ci/vcan/vm.py's VM
when this host's kernel has no CAN). `make test-vcan` runs it."""

import dataclasses
import json
import math
import time
from pathlib import Path

import can
import pytest
from livebus import BUS, attitude_errors_deg, hil, rms, rows_of

from estimator.config import load_filter
from estimator.pipeline import run_in_process
from estimator.robustness import compare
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
    scenario and duration (the same frames, the same seed), from 30 s on. The service runs
    with no privilege (no capability at all): a raw CAN socket needs none, only making
    vcan0 does."""
    duration, speed = 90.0, 1.5
    service = live.start_service(tmp_path / "est", unprivileged=True)
    caps = live.capabilities_of(service)
    assert caps["CapEff"] == caps["CapPrm"] == 0, caps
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


def test_a_bus_off_under_the_service_is_reopened_and_said_once(seed, tmp_path, live):
    """The emulator's bus_off fault takes vcan0 down for 3 s (what the nodes see of a
    controller gone bus-off that restarts): the service says so once, reopens the bus with
    back-off when it is back, says that once, and goes on estimating from the frames after,
    back to the error of the in-process run without the fault (the figures ``hil faults``
    gives for the other faults, in bus_off.json)."""
    duration, speed, start_s, end_s = 90.0, 1.5, 20.0, 23.0
    service = live.start_service(tmp_path / "est")
    fault = f"bus_off:start_s={start_s},end_s={end_s}"
    emulate = ("emulate", *BUS, "-d", str(duration), "--speed", str(speed), "--record", str(tmp_path / "cap.log"))
    done = live.run(*hil(*emulate, "--fault", fault))
    assert "send errors" in done.stdout  # the boards' frames while the link was down: counted, not fatal
    assert "its bus was down or errored" in done.stdout  # and the emulator's own recorder went on after it
    time.sleep(1.0)
    stats = live.stop_service(service, tmp_path / "est")
    said = service.stderr.read()
    assert said.count("reopening it, with back-off") == 1 and said.count("reopened after") == 1, said
    assert stats["bus_reopens"] == 1
    assert stats["lost"], stats  # the frames not sent meanwhile, counted as lost by SEQ

    truth = read_truth(tmp_path / "cap.truth.csv")
    clean = run_in_process(with_overrides(seed, simulation={"duration_s": duration}), load_filter(),
                           tmp_path / "clean", rerun_target=None)  # fmt: skip
    assert clean.node_stats["lost"] == {}
    result = compare("bus_off, 3 s (vcan0, cold start)", (rows_of(tmp_path / "est"), truth, stats["estimator"]),
                     (rows_of(tmp_path / "clean"), truth, {}), start_s, end_s, duration)  # fmt: skip
    figures = {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in dataclasses.asdict(result).items()}
    (tmp_path / "bus_off.json").write_text(json.dumps(figures, indent=2))  # NaN: no estimate during the outage
    print(result)
    assert result.recovery_s < duration - end_s - 10.0, result  # back for good, well before the end
