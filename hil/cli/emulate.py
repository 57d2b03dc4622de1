"""``hil emulate``: play the gyro board, the magnetometer board and the OBC clock on a bus."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.app.shutdown import StopRequested
from hil.cli.common import (
    add_bus_arguments,
    add_scenario_arguments,
    progress_bar,
    scenario_from_args,
    speed_arg,
)
from hil.icd.codec import Codec
from hil.io.bus import Recorder, check_record_path, open_bus, resolve_bus_config
from hil.io.truth_file import TruthWriter, truth_metadata, truth_paths
from sim_bus.emulator import Emulator, RunSummary, run_on_bus
from sim_bus.faults import BusOff


def add_subparser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "emulate",
        help="run the sensor boards on a CAN bus",
        description="Run both sensor boards and the OBC clock on a CAN bus from a scenario. "
        "The truth goes to a file beside the capture, never onto the bus.",
    )
    add_bus_arguments(p)
    add_scenario_arguments(p)
    p.add_argument(
        "--speed",
        type=speed_arg,
        default=None,
        help="factor of real time, or 'max' (default: max on the virtual bus, 1 elsewhere)",
    )
    p.add_argument(
        "-r",
        "--record",
        type=Path,
        metavar="PATH",
        help="record the bus with python-can's writer for the extension (.log candump, .blf, .asc, ...); "
        "the truth goes beside it as PATH-stem.truth.csv/.json",
    )
    p.add_argument("--truth", type=Path, metavar="CSV", help="truth file when not recording (default: none)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    sc = scenario_from_args(args)
    config = resolve_bus_config(args.interface, args.channel, bitrate=args.bitrate)
    speed = args.speed or None  # 0 means as fast as possible
    if args.speed is None:  # real time on real buses; the virtual bus runs flat out
        speed = None if config["interface"] == "virtual" else 1.0
    truth_csv = truth_paths(args.record)[0] if args.record else args.truth
    if args.record:
        check_record_path(args.record)
    summary = emulate(sc, config, speed=speed, record=args.record, truth_csv=truth_csv)
    print(format_summary(summary, args.record, truth_csv))
    return 0


def emulate(
    sc,
    config: dict,
    *,
    speed: float | None,
    record: Path | None,
    truth_csv: Path | None,
    show_progress: bool = True,
) -> RunSummary:
    """Run the emulator on the bus ``config`` describes; every file is complete on return."""
    codec = Codec.load()
    bus = open_bus(config, preserve_timestamps=True)
    recorder = truth = None
    try:
        recorder = Recorder(config, record) if record else None
        truth = TruthWriter(truth_csv, truth_metadata(sc)) if truth_csv else None
        emulator = Emulator(sc, codec, truth_writer=truth)
        update, close_bar = (
            progress_bar(sc.simulation.duration_s, "emulate") if show_progress else (None, None)
        )
        bus_off = BusOff(sc.faults, config)
        if bus_off.windows:
            bar = update

            def update(t_s: float) -> None:  # type: ignore[misc]
                bus_off.at(t_s)
                if bar is not None:
                    bar(t_s)

        with StopRequested() as stop:
            try:
                summary = run_on_bus(
                    emulator,
                    bus,
                    sc.simulation.duration_s,
                    speed=speed,
                    recorder=recorder,
                    should_stop=stop,
                    on_progress=update,
                )
            finally:
                if close_bar:
                    close_bar()
                bus_off.restore()  # a run that ended inside a window leaves the link up
        if stop.requested:
            print(f"hil emulate: stopped by {stop.signal_name}; files closed", file=sys.stderr)
        return summary
    finally:
        if recorder is not None:
            recorder.close()
        if truth is not None:
            truth.close()
        bus.shutdown()


def format_summary(s: RunSummary, record: Path | None, truth_csv: Path | None) -> str:
    ratio = s.mission_time_s / s.wall_time_s if s.wall_time_s > 0 else float("inf")
    lines = [
        f"emulated {s.mission_time_s:.1f} s of mission time in {s.wall_time_s:.2f} s "
        f"({ratio:.1f}× real time)",
        "frames sent: "
        + ", ".join(f"{k} {v}" for k, v in sorted(s.sent.items()))
        + f" (total {s.frames_sent})",
    ]
    if s.send_errors:
        lines.append(f"send errors: {s.send_errors}")
    if s.stalls:
        lines.append(
            f"pacing stalled {s.stalls} times ({s.stalled_s:.2f} s in all): resumed from there, no burst"
        )
    if record:
        errors = f"; its bus was down or errored {s.record_errors} times" if s.record_errors else ""
        lines.append(f"capture: {record} ({s.recorded} frames{errors})")
    if truth_csv:
        lines.append(f"truth:   {truth_csv}")
    return "\n".join(lines)
