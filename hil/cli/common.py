"""Arguments shared by the subcommands, and their interpretation: the scenario, the filter
and the bus they name, and a progress bar to show.

Loading a scenario or a filter imports the compiled physics, so those imports are made
when the arguments are read, never when the parser is built: ``hil --help`` starts fast.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.errors import ScenarioError
from hil.resources import FLIGHT_FILTER, SEED_SCENARIO

if TYPE_CHECKING:
    from hil.config.filter import FilterConfig
    from hil.config.scenario import Scenario


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("CAN bus (defaults: python-can's CAN_INTERFACE, CAN_CHANNEL and config file)")
    g.add_argument("-i", "--interface", help="python-can interface: virtual, socketcan, pcan, kvaser, ...")
    g.add_argument("-c", "--channel", help="channel, e.g. vcan0, can0, PCAN_USBBUS1")
    g.add_argument("-b", "--bitrate", type=int, help="bit rate for adapters that set it (500000 per the ICD)")


def add_flight_filter_argument(p: argparse.ArgumentParser) -> None:
    """``-f/--filter`` for the commands that take real boards' frames (estimate, replay)."""
    p.add_argument(
        "-f",
        "--filter",
        type=Path,
        default=FLIGHT_FILTER,
        help="filter file (default: filters/flight.toml, the filter for real boards, which "
        "estimates the gyro bias and hard iron a calibration misses; filters/seed.toml is the study's)",
    )


def final_error_lines(final: dict[str, list[float]]) -> list[tuple[str, str]]:
    """The summary's ``final_errors`` (the last estimate minus the truth, per axis) as
    (label with unit, worst axis), for the states present."""
    labels = {"gyro_bias_deg_s": ("final gyro-bias error, worst axis, deg/s", ".4f"),
              "mag_offset_ut": ("final hard-iron error, worst axis, µT", ".3f")}  # fmt: skip
    return [
        (label, format(max(abs(v) for v in final[key]), spec))
        for key, (label, spec) in labels.items()
        if key in final
    ]


def add_scenario_arguments(p: argparse.ArgumentParser, *, faults: bool = True) -> None:
    p.add_argument(
        "-s",
        "--scenario",
        type=Path,
        default=SEED_SCENARIO,
        help="scenario TOML file (default: the study's, scenarios/seed.toml)",
    )
    p.add_argument(
        "-d",
        "--duration",
        type=positive_float,
        metavar="S",
        help="mission seconds to run (default: the scenario's duration_s)",
    )
    if not faults:
        return
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND[:KEY=VALUE,...]",
        help="inject a fault, beside the scenario's [[faults]] (repeatable); KIND one of "
        "loss, silent, stuck, spike, bitflip, wrong_dlc, duplicate, late, temperature, bus_off (socketcan); keys sensor "
        "(gyro, mag, both), start_s, end_s, probability, magnitude; e.g. spike:sensor=gyro,probability=0.01,magnitude=0.5",
    )


def bus_config_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """python-can's configuration for ``--interface``, ``--channel`` and ``--bitrate``."""
    from hil.io.bus import resolve_bus_config  # in-function, for start-up time: it imports python-can

    return resolve_bus_config(args.interface, args.channel, bitrate=args.bitrate)


def filter_from_args(args: argparse.Namespace) -> FilterConfig:
    """The filter file given, or, with a scenario other than the seed's and no filter file, a
    filter whose model and calibration are that scenario's (with the default tuning)."""
    from hil.config.filter import filter_for_run  # in-function, for start-up time: it imports numba

    return filter_for_run(args.filter, args.scenario)


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """``--scenario`` with ``--duration`` and every ``--fault`` applied."""
    # In-function, for start-up time: the scenario schema imports hil.physics, hence numba.
    from hil.config.faults import parse_fault
    from hil.config.scenario import load_scenario, with_overrides

    sc = load_scenario(args.scenario)
    if args.duration is not None:
        sc = with_overrides(sc, simulation={"duration_s": args.duration})
    faults = []
    for text in getattr(args, "fault", []):
        try:
            faults.append(parse_fault(text))
        except ValueError as exc:
            raise ScenarioError(str(exc)) from None
    return dataclasses.replace(sc, faults=sc.faults + tuple(faults)) if faults else sc


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def speed_arg(text: str) -> float:
    """A factor of real time, or ``max`` (as fast as possible), returned as 0."""
    if text.lower() in ("max", "0", "inf"):
        return 0.0
    return positive_float(text)


@contextlib.contextmanager
def progress_bar(
    total_s: float, desc: str, *, shown: bool = True
) -> Iterator[Callable[[float], None] | None]:
    """A mission-time progress bar on stderr (only on a terminal), from the first update on
    (an error while the run is set up is then the only line), closed on exit. Yields its
    update(t_s), or None when not ``shown``."""
    if not shown:
        yield None
        return
    # Imported now, not at the first update: a paced run must not stall after its first
    # instant (importing tqdm takes ~0.3 s in the vcan suite's VM: the OBC_TIME stream's first
    # gap, which its clock fit then takes for a jump).
    from tqdm import tqdm  # in-function, for start-up time

    bar: Any = None
    last = 0

    def update(t_s: float) -> None:
        nonlocal bar, last
        if bar is None:
            bar = _mission_time_bar(tqdm, total_s, desc)
        whole = int(t_s)
        if whole > last:
            bar.update(whole - last)
            last = whole

    try:
        yield update
    finally:
        if bar is not None:
            bar.close()


def _mission_time_bar(tqdm: Any, total_s: float, desc: str) -> Any:
    return tqdm(
        total=round(total_s),
        desc=desc,
        unit="s",
        file=sys.stderr,
        mininterval=0.5,
        disable=not sys.stderr.isatty(),
        bar_format="{desc} {percentage:3.0f}%|{bar}| "
        "{n_fmt}/{total_fmt} s mission time [{elapsed}<{remaining}]",
    )
