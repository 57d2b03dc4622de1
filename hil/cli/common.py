"""Arguments shared by the subcommands, and their interpretation: the scenario, the filter
and the bus they name, and a progress bar to show.

Loading a scenario or a filter imports the compiled physics, so those imports are made
when the arguments are read, never when the parser is built: ``hil --help`` starts fast.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import shutil
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from hil.errors import ScenarioError
from hil.icd.records import MAX_MISSION_S
from hil.resources import FLIGHT_FILTER, SEED_SCENARIO

if TYPE_CHECKING:
    from estimator.verdict import Verdict
    from hil.config.filter import FilterConfig
    from hil.config.scenario import Scenario


class OneLineParser(argparse.ArgumentParser):
    """A parser whose mistakes are one line on stderr and exit status 2, as every other
    mistake's (argparse's own prints the whole usage first). No option is taken from its
    prefix: ``--realtim`` is a mistake, not ``--realtime`` (a 20-minute real-time replay)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class SubcommandParser(OneLineParser):
    """A subcommand's parser whose costly arguments are added only when it is used: python-can's
    bus arguments import python-can (about 1 s with its MF4 reader), which ``hil --help`` and
    every other subcommand need not pay."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._deferred: list[Callable[[argparse.ArgumentParser], None]] = []

    def defer(self, add: Callable[[argparse.ArgumentParser], None]) -> None:
        self._deferred.append(add)

    def complete(self) -> SubcommandParser:
        """Add the deferred arguments now (before parsing or printing help)."""
        while self._deferred:
            self._deferred.pop(0)(self)
        return self

    def parse_known_args(self, *args: Any, **kwargs: Any) -> Any:
        return self.complete()._parse_known(*args, **kwargs)

    def _parse_known(self, *args: Any, **kwargs: Any) -> Any:
        return super().parse_known_args(*args, **kwargs)

    def format_help(self) -> str:
        return super(SubcommandParser, self.complete()).format_help()

    def format_usage(self) -> str:
        return super(SubcommandParser, self.complete()).format_usage()


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    """python-can's own bus arguments (``can.cli``: -i, -c, -b, --fd, --data-bitrate, --timing,
    --bus-kwargs), and ``--can-filter`` for python-can's ``--filter`` (our ``-f`` is the filter
    file). Unset, each falls back to python-can's CAN_INTERFACE, CAN_CHANNEL and config file.
    On a :class:`SubcommandParser`, added when that subcommand is used."""
    if isinstance(p, SubcommandParser):
        p.defer(_add_bus_arguments)
    else:
        _add_bus_arguments(p)


def _add_bus_arguments(p: argparse.ArgumentParser) -> None:
    import can.cli  # in-function, for start-up time: python-can imports every reader, asammdf too

    title = "CAN bus (python-can's arguments; defaults: CAN_INTERFACE, CAN_CHANNEL, ~/.canrc)"
    can.cli.add_bus_arguments(p, filter_arg=False, group_title=title)
    for action in p._actions:  # python-can's -i lists two dozen interfaces as its metavar
        if action.dest == "interface" and action.choices:
            action.help = "python-can interface, one of: " + ", ".join(action.choices)
            action.metavar = "INTERFACE"
    p.add_argument(
        "--can-filter",
        nargs="+",
        type=can_filter,
        metavar="ID:MASK",
        help="receive only these CAN IDs, as python-can's --filter (hex; ID:MASK matches when "
        "id & MASK == ID & MASK, ID~MASK when it does not; default: every frame)",
    )


def can_filter(text: str) -> dict[str, Any]:
    """One of python-can's CAN filters, written as its command line does (hex ``ID:MASK`` or
    ``ID~MASK``, the second inverted, as candump's). Not python-can's own parser: in 4.6 its
    ``ID~MASK`` drops the mask, and it prints to stdout."""
    sep = ":" if ":" in text else "~" if "~" in text else None
    try:
        if sep is None:
            raise ValueError
        can_id, mask = (int(part, 16) for part in text.split(sep))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ID:MASK or ID~MASK in hex, got {text!r}") from None
    if sep == "~":
        can_id |= 0x20000000  # python-can's CAN_INV_FILTER, as its --filter sets it
    return {"can_id": can_id, "can_mask": mask, "extended": False}


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every option's default in its help, where the help does not already say it (an option
    that is off unless given, or unset unless given, says so in its own words)."""

    def _format_text(self, text: str) -> str:  # descriptions are docstrings: no reST quotes
        return super()._format_text(text.replace("``", ""))

    def _get_help_string(self, action: argparse.Action) -> str:
        text = (action.help or "").replace("``", "")
        if "default" in text or action.default in (None, False, argparse.SUPPRESS, []):
            return text
        if not action.option_strings and action.nargs not in ("?", "*"):
            return text
        return f"{text} (default: %(default)s)"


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


def add_profile_argument(p: argparse.ArgumentParser, *, with_filter: bool = True) -> None:
    """``--profile FILE``: the bus profile the boards speak (docs/bus-profiles.md); its
    default is the filter file's ``[service] profile`` for a command that takes one."""
    default = (
        "the filter file's [service] profile, else profiles/icd.toml" if with_filter else "profiles/icd.toml"
    )
    p.add_argument(
        "--profile",
        type=Path,
        default=None,
        metavar="FILE",
        help=f"bus profile: which messages of which DBC or CANopen node carry the readings "
        f"(docs/bus-profiles.md; default: {default}, the ICD)",
    )


def add_out_arguments(p: argparse.ArgumentParser, default: str) -> None:
    """``-o/--out DIR`` (``default`` says where otherwise) and ``--force`` (hil.io.folders)."""
    p.add_argument("-o", "--out", type=Path, help=f"output folder, new or empty (default: {default})")
    p.add_argument(
        "--force",
        action="store_true",
        help="with -o, write into a folder that is not empty: the files this command writes are "
        "replaced, the rest left as they are",
    )


def fmt(value: object, spec: str, missing: str = "—") -> str:
    """A figure, or a word when there is none (None, NaN, ±inf): a summary never says nan."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return missing
    return format(value, spec)


NEVER = "never"  # a convergence time that never came
NOT_CONVERGED = "not converged"  # a figure "after convergence" of a run that never converged
NOT_ESTIMATED = "not estimated"  # a state the filter does not have


def add_flight_arguments(p: argparse.ArgumentParser) -> None:
    """``-f/--filter`` (default flight.toml) and ``--mission-start``, for real boards' frames."""
    add_flight_filter_argument(p)
    p.add_argument(
        "--mission-start",
        type=finite_float,
        metavar="S",
        help="without OBC_TIME frames: the mission time of the first sensor frame, the rest from "
        "the bus stamps (default: the filter file's [service] mission_start_s, 0)",
    )
    p.add_argument(
        "--clock",
        choices=("auto", "obc", "bus"),
        help="mission time from OBC_TIME (obc), from the bus stamps (bus), or OBC_TIME unless none "
        "comes within 2 s of the first sensor frame (auto) (default: the filter file's [service] "
        "clock, auto)",
    )


def flight_filter_from_args(args: argparse.Namespace) -> FilterConfig:
    """The filter file given, with ``--mission-start`` and ``--clock`` applied."""
    from hil.config.filter import load_filter  # in-function, for start-up time: numba

    cfg = load_filter(args.filter)
    given = {"mission_start_s": args.mission_start, "clock": args.clock}
    changed = {k: v for k, v in given.items() if v is not None}
    return dataclasses.replace(cfg, service=dataclasses.replace(cfg.service, **changed)) if changed else cfg


def finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or abs(value) > 1e9:
        raise argparse.ArgumentTypeError(f"expected a number within ±1e9, got {text!r}")
    return value


def final_error_lines(final: dict[str, list[float]]) -> list[tuple[str, str]]:
    """The summary's ``final_errors`` (the last estimate minus the truth, per axis) as
    (label with unit, worst axis), for the states present."""
    labels = {
        "gyro_bias_deg_s": ("final gyro-bias error, worst axis, deg/s", ".4f"),
        "mag_offset_ut": ("final hard-iron error, worst axis, µT", ".3f"),
    }
    return [
        (label, format(max(abs(v) for v in final[key]), spec))
        for key, (label, spec) in labels.items()
        if key in final
    ]


def add_scenario_arguments(
    p: argparse.ArgumentParser, *, faults: bool = True, duration_default: str = "the scenario's duration_s"
) -> None:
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
        type=mission_seconds,
        metavar="S",
        help=f"mission seconds to run (default: {duration_default})",
    )
    if not faults:
        return
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND[:KEY=VALUE,...]",
        help="inject a fault, beside the scenario's [[faults]] (repeatable; default: none); KIND one of "
        "loss, silent, stuck, spike, bitflip, wrong_dlc, duplicate, late, temperature, bus_off (socketcan); keys sensor "
        "(gyro, mag, both), start_s, end_s, probability, magnitude; e.g. spike:sensor=gyro,probability=0.01,magnitude=0.5",
    )


def bus_config_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """python-can's configuration for the bus arguments given, merged with its environment
    and config file (as ``can.cli.create_bus_from_namespace`` does, through hil.io.bus)."""
    from hil.io.bus import resolve_bus_config  # in-function, for start-up time: it imports python-can

    given = vars(args)
    extra = {k: given[k] for k in ("bitrate", "fd", "data_bitrate", "timing") if k in given}
    if getattr(args, "can_filter", None):
        extra["can_filters"] = args.can_filter
    extra.update(given.get("bus_kwargs", {}))
    return resolve_bus_config(given.get("interface"), given.get("channel"), **extra)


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


def number_in(lo: float, hi: float, *, lo_open: bool = False, why: str = "") -> Callable[[str], float]:
    """An argparse type: a number in [lo, hi] (lo itself excluded when ``lo_open``);
    ``why`` says where the bounds come from, in the error."""

    def parse(text: str) -> float:
        value = positive_float(text) if lo_open and lo == 0 else _number(text)
        if not (lo < value if lo_open else lo <= value) or not value <= hi:
            bracket = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(
                f"expected a number in {bracket}{lo:.10g}, {hi:.10g}]{why}, got {text!r}"
            )
        return value

    return parse


def integer_in(lo: int, hi: int, *, why: str = "") -> Callable[[str], int]:
    """An argparse type: an integer in [lo, hi]; ``why`` as :func:`number_in`'s."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"expected an integer in [{lo:,}, {hi:,}]{why}, got {text!r}")
        return value

    return parse


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


mission_seconds = number_in(0.0, MAX_MISSION_S, lo_open=True, why=" (OBC_TIME's range, 8.9 years)")
# Pacing: below a thousandth of real time a second of frames takes 17 minutes; above a
# million times it is as fast as possible anyway ('max').
SPEEDS = (1e-3, 1e6)
paced_speed = number_in(*SPEEDS, why=" times real time")
_paced_or_max = number_in(*SPEEDS, why=" times real time, or 'max'")


def speed_arg(text: str) -> float:
    """A factor of real time, or ``max`` (as fast as possible), returned as 0. Only the word
    says it: 0 and inf are numbers outside the range, refused as 1e307 is."""
    if text.strip().lower() == "max":
        return 0.0
    return _paced_or_max(text)


class StatusLine:
    """One line of status on stderr, rewritten in place at most every ``interval_s``, only on
    a terminal (a log gets no carriage returns); cleared on exit. Call it with the text."""

    def __init__(self, prefix: str, interval_s: float = 0.25) -> None:
        self.prefix, self.interval_s = prefix, interval_s
        self.shown = sys.stderr.isatty()
        self._last = -math.inf
        self._written = False

    def __call__(self, text: str, *, now: bool = False) -> None:
        t = time.monotonic()
        if not self.shown or (not now and t - self._last < self.interval_s):
            return
        self._last = t
        width = shutil.get_terminal_size().columns - 1
        sys.stderr.write("\r" + f"{self.prefix}{text}"[:width] + "\x1b[K")
        sys.stderr.flush()
        self._written = True

    def clear(self) -> None:
        """Clear the line (before other text goes to stderr); the next call writes it again."""
        if self._written:
            sys.stderr.write("\r\x1b[K")
            sys.stderr.flush()
            self._written = False

    def __enter__(self) -> StatusLine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.clear()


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


INTERRUPTED_STATUS = {"SIGINT": 130, "SIGTERM": 143}  # 128 + the signal's number, as a shell says


def verdict_exit(
    prog: str, verdict: Verdict, stopped_by: str | None, *, stdout: bool = True, why: str | None = None
) -> int:
    """Say a run's verdict and return its exit status (docs/cli.md, exit statuses):
    interrupted 130 or 143, no estimate at all 2 (``why``, hil.app.no_estimate), FAILED 1,
    SUSPECT or HEALTHY 0. HEALTHY is said on stdout with the figures (on stderr when not
    ``stdout``: it holds JSON); SUSPECT and FAILED on stderr with their reasons."""
    if stopped_by:
        print(
            f"{prog}: stopped by {stopped_by}; files closed (interrupted: the metrics and the verdict "
            "are of the part read)",
            file=sys.stderr,
        )
    if verdict.empty and not stopped_by:
        print(
            f"{prog}: error: no estimate at all: {why or 'the summary says what was received'}",
            file=sys.stderr,
        )
        return 2
    if verdict.word == "HEALTHY":
        print(f"verdict: {verdict.line()}", file=sys.stdout if stdout else sys.stderr)
    else:
        print(f"{prog}: verdict {verdict.line()}", file=sys.stderr)
    if stopped_by:
        return INTERRUPTED_STATUS.get(stopped_by, 130)
    return 1 if verdict.word == "FAILED" else 0
