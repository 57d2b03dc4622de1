"""The emulation run (``hil emulate``): both sensor boards and the OBC clock on a CAN bus,
recorded with python-can's writers, the truth in a file beside the capture (never on the bus)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.app.shutdown import StopRequested
from hil.config.scenario import Scenario
from hil.icd.profile import BusProfile, icd_codec
from hil.io.bus import Recorder, check_record_path, open_bus
from hil.io.folders import check_new_file, check_output_path, refuse_aliases
from hil.io.truth_file import TruthWriter, truth_json_path, truth_metadata, truth_paths
from sim_bus.canopen_node import CanopenNode
from sim_bus.emulator import Emulator, RunSummary, run_on_bus
from sim_bus.faults import BusOff


@dataclass(frozen=True)
class Emulation:
    summary: RunSummary
    capture: Path | None
    truth: Path | None
    stopped_by: str | None  # the signal that ended the run early (SIGINT, SIGTERM), if one did


def pace_for(speed: float | None, bus_config: dict[str, Any]) -> float | None:
    """``run_on_bus``'s speed for a requested one: a factor of real time, 0 for as fast as
    possible, or None for the bus's own default (flat out on the virtual bus, real time on
    real buses). None back means as fast as possible."""
    if speed is None:
        return None if bus_config["interface"] == "virtual" else 1.0
    return speed or None


def emulate(
    sc: Scenario,
    bus_config: dict[str, Any],
    *,
    speed: float | None = None,
    record: Path | None = None,
    truth_csv: Path | None = None,
    on_progress: Callable[[float], None] | None = None,
    profile: BusProfile | None = None,
    force: bool = False,
) -> Emulation:
    """Run the emulator on the bus ``bus_config`` describes; every file is complete on return.

    ``speed`` as :func:`pace_for` takes it. With ``record``, the bus is recorded there and the
    truth goes beside it (``truth_csv`` is then not used); without, the truth goes to
    ``truth_csv`` if given. ``on_progress`` sees the mission time after each instant.
    ``profile``: the bus profile the boards speak (default the ICD's); a CANopen profile's
    boards are its node as well (sim_bus.canopen_node: boot-up, heartbeat, NMT), whose TPDOs
    are withheld while it is not OPERATIONAL (counted in the summary's ``withheld``).
    ``force``: an existing ``record`` (or truth) is replaced; without, it is refused.
    """
    pace = pace_for(speed, bus_config)
    truth_csv = truth_paths(record)[0] if record else truth_csv
    if record:
        check_record_path(record)
        check_new_file(record, force, "--record")
    truth_json = truth_json_path(truth_csv) if truth_csv else None
    if truth_csv is not None and not record:
        check_new_file(truth_csv, force, "--truth")
    # Every output checked before any is made: a refused run leaves the files as they were.
    refuse_aliases([record, truth_csv, truth_json], (sc.source, profile.path if profile else None))
    for path in (truth_csv, truth_json):
        if path is not None:
            check_output_path(path)
    codec = icd_codec() if profile is None else profile.codec
    # Signals are taken from here on: one while the bus and files are opened still ends the run
    # with every file complete.
    with StopRequested() as stop, contextlib.ExitStack() as stack:
        bus = stack.enter_context(open_bus(bus_config, preserve_timestamps=True))
        recorder = stack.enter_context(Recorder(bus_config, record)) if record else None
        truth = (
            stack.enter_context(TruthWriter(truth_csv, truth_metadata(sc), in_place=True))
            if truth_csv
            else None
        )
        emulator = Emulator(sc, codec, truth_writer=truth)
        # After the recorder, so that the capture has the boot-up frame; closed before the bus.
        node = (
            stack.enter_context(CanopenNode.for_profile(bus, profile))
            if profile is not None and profile.canopen_node_id is not None
            else None
        )
        bus_off = BusOff(sc.faults, bus_config)

        def progress_and_bus_off(t_s: float) -> None:
            bus_off.at(t_s)
            if on_progress is not None:
                on_progress(t_s)

        progress = progress_and_bus_off if bus_off.windows else on_progress
        # A run that ends inside a bus-off window (its duration, a signal, an error) leaves the
        # link up again.
        with bus_off:
            summary = run_on_bus(
                emulator,
                bus,
                sc.simulation.duration_s,
                speed=pace,
                recorder=recorder,
                should_stop=stop,
                on_progress=progress,
                may_send=node.may_send if node is not None else None,
            )
    return Emulation(summary, record, truth_csv, stop.signal_name if stop.requested else None)
