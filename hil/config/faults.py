"""Faults the emulator can inject, for the estimator's defences to be tested against.

A scenario lists them as ``[[faults]]`` tables (or ``hil emulate --fault KIND:key=value,...``)::

    [[faults]]
    kind = "spike"        # what (FAULT_KINDS)
    sensor = "gyro"       # whose frames: gyro, mag or both
    start_s = 600.0       # mission-time window [start_s, end_s)
    end_s = 900.0
    probability = 0.01    # per frame, for the random kinds
    magnitude = 0.5       # spike: added to each axis (rad/s or µT); temperature: °C; late: delay, s

The boards' own readings are made first, exactly as without faults (the faults draw from
their own random stream), and then changed on their way to the bus, except a temperature
excursion, which is physics: it changes the true board temperature and so the true drift.
A changed value (stuck, spike) is re-encoded with its own SEQ and a valid CRC, as a board
with that fault would send it; a bit flip or a wrong length is done to the frame as sent.
Garbage is random payload bytes with the frame's SEQ and a valid CRC (a board whose
firmware or memory has gone wrong): a reading that passes every check of the bus contract.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.config.schema import build_dataclass, spec

FAULT_KINDS = (
    "loss",
    "silent",
    "stuck",
    "spike",
    "bitflip",
    "garbage",
    "wrong_dlc",
    "duplicate",
    "late",
    "temperature",
    "bus_off",
)
SENSOR_FRAMES = {"gyro": ("GYRO_RATE", "GYRO_HK"), "mag": ("MAG_FIELD", "MAG_HK")}  # readings, housekeeping


@dataclass(frozen=True, kw_only=True)
class Fault:
    kind: str = spec(choices=FAULT_KINDS)
    sensor: str = spec(choices=("gyro", "mag", "both"), default="both")
    start_s: float = spec(lo=0.0, hi=1e12, default=0.0)  # 1e12 s: beyond any run (MAX_MISSION_S)
    end_s: float = spec(lo=0.0, hi=1e12, default=1e12)
    probability: float = spec(lo=0.0, hi=1.0, default=1.0)
    magnitude: float = spec(lo=-1e6, hi=1e6, default=0.0)

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s

    def hits(self, frame_name: str, readings_only: bool) -> bool:
        """Whether the fault touches a frame of this DBC message (a reading or, unless
        ``readings_only``, a housekeeping frame of its sensor)."""
        sensors = ("gyro", "mag") if self.sensor == "both" else (self.sensor,)
        names = (
            [SENSOR_FRAMES[s][0] for s in sensors]
            if readings_only
            else [n for s in sensors for n in SENSOR_FRAMES[s]]
        )
        return frame_name in names


def window_problem(fault: Fault, where: str) -> str | None:
    """What is wrong with the window [start_s, end_s) of ``fault`` (a table at ``where``), or
    None: one that ends where or before it starts injects nothing, so it is surely a slip."""
    if fault.end_s > fault.start_s:
        return None
    return f"{where}.end_s: expected more than start_s ({fault.start_s:g}), got {fault.end_s:g}"


def parse_fault(text: str) -> Fault:
    """``KIND[:key=value,...]`` (the CLI's --fault) into a :class:`Fault`; ValueError naming the part."""

    kind, _, rest = text.partition(":")
    table: dict[str, object] = {"kind": kind}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq:
            raise ValueError(f"--fault {text}: expected key=value, got {item!r}")
        try:
            table[key] = value if key == "sensor" else float(value)
        except ValueError:
            raise ValueError(f"--fault {text}: {key}: expected a number, got {value!r}") from None
    fault = build_dataclass(Fault, table, "fault", f"--fault {text}")
    problem = window_problem(fault, "fault")
    if problem:
        raise ValueError(f"--fault {text}: {problem}")
    return fault
