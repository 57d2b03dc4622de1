"""The estimator service on a live CAN bus (``hil estimate``).

Receives and decodes the sensor frames with the DBC, runs the filter, and publishes
ATT_QUAT, ATT_RATE and ATT_STATUS at the configured rate, until stopped (Ctrl-C, SIGTERM)
or for a given time. The counts of received, rejected (by reason) and lost frames are
written as JSON beside the estimates.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from estimator.core import Estimator
from estimator.node import CsvSink, EstimatorNode, LastRow, status_text
from estimator.rerun_log import open_rerun, rerun_file
from estimator.rows import read_rows
from estimator.verdict import Verdict, verdict_for
from hil.app.bus_profile import profile_for
from hil.app.no_estimate import why_no_estimate
from hil.app.replay import sensor_notes
from hil.app.shutdown import StopRequested
from hil.config.filter import FilterConfig
from hil.icd.profile import BusProfile
from hil.io import jsonout
from hil.io.bus import VIRTUAL_NOTE, ReopeningBus, SafeWriter, bus_name, check_record_path
from hil.io.folders import check_new_file, output_folder, refuse_aliases, write_output

SERVICE_WRITES = ("estimates.csv", "run.rrd", "stats.json")  # replaced with --force (hil.io.folders)
STATUS_PERIOD_S = 0.25
SENSOR_NOTE_AFTER_S = 10.0  # then say once if a sensor has sent nothing (a board off, a wrong bus)


@dataclass(frozen=True)
class ServiceRun:
    stats: dict[str, Any]  # the node's counts and the bus's reopens, as in stats.json
    folder: Path  # estimates.csv, run.rrd (by default) and stats.json
    verdict: Verdict  # whether the estimates can be trusted, from the frames alone
    why: str | None = None  # with no estimate at all, why (hil.app.no_estimate)


def run_service(
    cfg: FilterConfig,
    bus_config: dict[str, Any],
    *,
    out: Path | None = None,
    force: bool = False,
    record: Path | None = None,
    rerun_target: str | None = "file",
    duration_s: float | None = None,
    say: Callable[[str], None] = lambda text: None,
    on_status: Callable[[str], None] | None = None,
    profile: BusProfile | None = None,
) -> ServiceRun:
    """Serve on the bus ``bus_config`` describes until a signal, or for ``duration_s``.

    ``out``: the output folder (default a fresh ``runs/estimate-<date>-<time>``; one not
    empty only with ``force``, hil.io.folders); ``record``: a
    capture of the traffic, the estimates sent included; ``say``: where the service's
    messages go (the bus it listens on, a bus that failed and came back, the clock);
    ``on_status``: a line of live status (estimator.node.status_text), a few times a second. Every file is
    complete on return, also after SIGTERM. ``profile``: the bus profile the boards speak
    (default the filter's ``[service] profile``, else the ICD's); without estimate messages in
    it, nothing is published (said once).
    """
    default = Path("runs") / time.strftime("estimate-%Y%m%d-%H%M%S")
    if record:
        check_record_path(record)
        check_new_file(record, force, "--record")
    folder = Path(out or default)
    rrd = rerun_file(rerun_target, folder / "run.rrd")
    inputs = (cfg.source, profile.path if profile is not None else None)
    refuse_aliases([record, rrd, folder / "estimates.csv", folder / "stats.json"], inputs)
    out = output_folder(out, default, SERVICE_WRITES, force=force, inputs=(cfg.source,))
    profile = profile or profile_for(None, cfg, say=say)
    codec = profile.codec
    if not profile.publishes:
        say(
            f"profile {profile.path.name} has no [estimate] messages: the estimates are not published on the bus"
        )
    # Signals are taken from here on: a SIGTERM during the warm-up still ends with every
    # file complete and the stats written.
    with StopRequested() as stop, contextlib.ExitStack() as stack:
        writer = stack.enter_context(SafeWriter(record)) if record else None
        rerun = open_rerun(rerun_target, out / "run.rrd", stop)
        if rerun is not None:
            stack.enter_context(rerun)
        # Live: written at its name from the start, as the recording is (hil.io.folders).
        csv_sink = stack.enter_context(CsvSink(out / "estimates.csv", cfg.estimate.augmented, in_place=True))
        last = LastRow()
        estimator = Estimator(cfg, sinks=[csv_sink, last] + ([rerun.rows] if rerun else []))
        live: ReopeningBus | None = None
        channel = bus_config.get("channel")

        def publish(msg: can.Message) -> None:
            """Send an estimate frame and record it: the bus does not give it back (udp_multicast's
            loops it back, hil.io.multicast drops it), so it is recorded here, once, on the bus's
            channel as the frames received are (not the writer's default, vcan0 in a .log)."""
            assert live is not None
            live.send(msg)
            if writer is not None:
                if msg.channel is None:
                    msg.channel = channel
                writer.on_message_received(msg)

        node = EstimatorNode(codec, estimator, publish=publish, rerun=rerun, on_clock=say)
        node.warm_up()
        listeners: list[can.Listener] = [node] + ([writer] if writer else [])
        stack.callback(sys.setswitchinterval, sys.getswitchinterval())
        sys.setswitchinterval(0.0005)  # the Notifier thread gets the GIL within 0.5 ms of a frame
        live = stack.enter_context(ReopeningBus(bus_config, listeners, say=say))
        say(f"listening on {bus_name(bus_config)} (filter {cfg.source}); Ctrl-C to stop")
        if bus_config.get("interface") == "virtual":
            say(VIRTUAL_NOTE)
        started = time.monotonic()

        def done() -> bool:
            return stop.requested or (duration_s is not None and time.monotonic() - started >= duration_s)

        next_status, sensors_said = started, False
        while not done():
            live.check(done)  # a bus that failed is reopened (said once), not idled on
            time.sleep(0.05)
            if writer is not None:
                writer.maybe_flush()  # the last frames before a quiet bus reach the file too
            if not sensors_said and time.monotonic() - started >= SENSOR_NOTE_AFTER_S:
                got = node.receiver.stats.accepted_by_record
                for note in sensor_notes(got.get("GYRO_RATE", 0), got.get("MAG_FIELD", 0)):
                    say(f"after {SENSOR_NOTE_AFTER_S:g} s, {note}")
                sensors_said = True
            if on_status is not None and time.monotonic() >= next_status:
                on_status(status_text(node.receiver.stats.as_dict(), last.row))
                next_status += STATUS_PERIOD_S
    # Judged from estimates.csv, closed complete by now: a day on the bus is not held in memory.
    verdict = verdict_for(
        read_rows(out / "estimates.csv"), estimator.counts, cfg, node.receiver.stats.accepted_by_record
    )
    stats = {**node.stats(), "bus_reopens": live.reopens, "verdict": verdict.as_dict()}
    write_output(out / "stats.json", jsonout.dumps(stats) + "\n")
    why = why_no_estimate(estimator, node.receiver.stats) if verdict.empty else None
    return ServiceRun(stats, out, verdict, why)
