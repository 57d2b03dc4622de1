"""Arguments and helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

from tqdm import tqdm

from hil.config.scenario import Scenario, load_scenario, with_overrides
from hil.errors import ScenarioError
from hil.resources import SEED_SCENARIO


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("CAN bus (defaults: python-can's CAN_INTERFACE, CAN_CHANNEL and config file)")
    g.add_argument("-i", "--interface", help="python-can interface: virtual, socketcan, pcan, kvaser, ...")
    g.add_argument("-c", "--channel", help="channel, e.g. vcan0, can0, PCAN_USBBUS1")
    g.add_argument("-b", "--bitrate", type=int, help="bit rate for adapters that set it (500000 per the ICD)")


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


def filter_from_args(args: argparse.Namespace):
    """The filter file given, or, with a scenario other than the seed's and no filter file, a
    filter whose model and calibration are that scenario's (with the default tuning)."""
    from hil.config.filter import filter_for_scenario, load_filter
    from hil.resources import DEFAULT_FILTER

    if args.filter is not None:
        return load_filter(args.filter)
    if Path(args.scenario).resolve() != SEED_SCENARIO.resolve():
        return filter_for_scenario(args.scenario, load_filter(DEFAULT_FILTER))
    return load_filter(DEFAULT_FILTER)


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    import dataclasses

    from hil.config.faults import parse_fault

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


def progress_bar(total_s: float, desc: str) -> tuple[Callable[[float], None], Callable[[], None]]:
    """A mission-time progress bar on stderr (only on a terminal); returns (update, close)."""
    bar = tqdm(
        total=round(total_s),
        desc=desc,
        unit="s",
        file=sys.stderr,
        mininterval=0.5,
        disable=not sys.stderr.isatty(),
        bar_format="{desc} {percentage:3.0f}%|{bar}| "
        "{n_fmt}/{total_fmt} s mission time [{elapsed}<{remaining}]",
    )
    state = {"last": 0}

    def update(t_s: float) -> None:
        whole = int(t_s)
        if whole > state["last"]:
            bar.update(whole - state["last"])
            state["last"] = whole

    return update, bar.close
