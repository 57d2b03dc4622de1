"""A live decoded view of the ICD frames on a bus (``hil monitor``), as ``cantools monitor``
gives for a DBC: per identifier its rate, frames, SEQ gaps, rejections and last value.

The loop (:func:`run_monitor`) rides a :class:`BusMonitor` on a bus until a signal or for a
given time, handing snapshots to the caller; the rest is pure: a snapshot becomes rows of
strings (:func:`table_rows`, :func:`render_table`) or a JSON-ready dict (:func:`snapshot_dict`),
with names and units from the DBC and the ICD's modes and flags by name.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from hil.app.shutdown import StopRequested
from hil.icd.codec import Codec, RejectReason
from hil.icd.layouts import PartLayout
from hil.icd.profile import BusProfile, load_profile
from hil.icd.records import Flags, HkStatus, Record
from hil.io.bus import VIRTUAL_NOTE, ReopeningBus, bus_name
from hil.io.monitor import BusMonitor, FrameStats, MonitorSnapshot, record_label

# Named bits of a signal, as the ICD names them (the DBC only says so in a comment).
BIT_NAMES: dict[tuple[str, str], type[IntEnum]] = {
    ("GYRO_HK", "STATUS"): HkStatus,
    ("MAG_HK", "STATUS"): HkStatus,
    ("ATT_STATUS", "FLAGS"): Flags,
}
# Signals whose all-ones raw value the ICD reserves for "unknown" (a FAULT estimate's sigmas).
UNKNOWN_AT_ALL_ONES = {("ATT_STATUS", "SIGMA_ATT"), ("ATT_STATUS", "SIGMA_RATE")}
DISPLAY_UNITS = {"uT": "µT", "degC": "°C"}  # the DBC's ASCII units as people write them
AXES = ("_X", "_Y", "_Z")

HEADER = ("FRAME", "ID", "RATE Hz", "FRAMES", "LOST", "BAD CRC", "OTHER REJECTED", "LAST VALUE")
NUMERIC_COLUMNS = frozenset(range(1, 6))  # right-aligned


@dataclass(frozen=True)
class SignalFormat:
    """How one payload signal is shown: its DBC name and unit, the decimals its step needs,
    its DBC value table, its named bits, and the raw value meaning unknown (if any)."""

    name: str
    unit: str
    decimals: int
    choices: dict[int, str]
    bits: type[IntEnum] | None = None
    unknown: float | None = None
    unit_scale: float = 1.0  # the profile's unit into the record's (hil.icd.layouts.SignalLayout)
    unit_offset: float = 0.0
    axes_column: tuple[float, ...] | None = None  # this signal's column of the profile's axes


def signal_formats(codec: Codec) -> dict[str, tuple[SignalFormat, ...]]:
    """Each record's signals as the profile names them, in their order in the record's values,
    by its label in a snapshot (hil.io.monitor.record_label)."""
    formats = {}
    for layout in codec.layouts.values():
        msg = codec.db.get_message_by_name(layout.name) if codec.db is not None else None
        for part in layout.parts:
            if part.combine == "sum" or msg is None:  # a CANopen node's: in the record's units
                formats[record_label(layout.name, part.record_type)] = record_formats(part)
                continue
            sigs = []
            for i, lay in enumerate(part.signals):
                sig = msg.get_signal_by_name(lay.name)
                key = (layout.name, lay.name)
                unknown = (
                    ((1 << lay.length) - 1) * lay.scale + lay.offset if key in UNKNOWN_AT_ALL_ONES else None
                )
                sigs.append(
                    SignalFormat(
                        name=lay.name,
                        unit=sig.unit or "",
                        decimals=max(0, math.ceil(-math.log10(abs(lay.scale)) - 1e-9)),
                        choices={int(k): str(v) for k, v in (sig.choices or {}).items()},
                        bits=BIT_NAMES.get(key),
                        unknown=unknown,
                        unit_scale=lay.unit_scale,
                        unit_offset=lay.unit_offset,
                        axes_column=tuple(row[i] for row in part.axes) if part.rotated else None,
                    )
                )
            formats[record_label(layout.name, part.record_type)] = tuple(sigs)
    return formats


# A record's values where the profile has no database to name them: the record's own.
RECORD_VALUES = {
    "OBC_TIME": (("MISSION_TIME", "s", 3),),
    "GYRO_RATE": (("RATE_X", "rad/s", 5), ("RATE_Y", "rad/s", 5), ("RATE_Z", "rad/s", 5)),
    "MAG_FIELD": (("FIELD_X", "uT", 3), ("FIELD_Y", "uT", 3), ("FIELD_Z", "uT", 3)),
    "GYRO_HK": (("TEMP", "degC", 2), ("STATUS", "", 0)),
    "MAG_HK": (("TEMP", "degC", 2), ("STATUS", "", 0)),
}


def record_formats(part: PartLayout) -> tuple[SignalFormat, ...]:
    """A part's values as its record has them (a CANopen node's objects, a summed clock)."""
    names = RECORD_VALUES[part.record_type.FRAME][: part.n_values]
    return tuple(
        SignalFormat(name, unit, decimals, {}, bits=HkStatus if name == "STATUS" else None)
        for name, unit, decimals in names
    )


def shown_values(formats: Sequence[SignalFormat], values: Sequence[float]) -> list[float]:
    """A record's values as its signals carry them: back in the board's signal axes and the
    database's units (the ICD's are the record's own)."""
    out = []
    for fmt, v in zip(formats, values, strict=False):
        if fmt.axes_column is not None:
            v = sum(a * x for a, x in zip(fmt.axes_column, values[:3], strict=True))  # s = axesᵀ · v_board
        out.append(
            v if (fmt.unit_scale, fmt.unit_offset) == (1.0, 0.0) else (v - fmt.unit_offset) / fmt.unit_scale
        )
    return out


def bit_names(value: int, bits: type[IntEnum]) -> str:
    """The names of the bits set, ``A|B``; bits the ICD does not name in hex; ``none``."""
    names = [b.name for b in bits if value & b.value]
    rest = value & ~sum(b.value for b in bits)
    return "|".join(names + ([f"0x{rest:02X}"] if rest else [])) or "none"


def signal_label(fmt: SignalFormat, value: float) -> str | None:
    """A value's name where the DBC or the ICD gives one (mode, flags, unknown), else None."""
    if fmt.unknown is not None and math.isclose(value, fmt.unknown):
        return "unknown"
    if fmt.choices:
        return fmt.choices.get(int(value), str(int(value)))
    if fmt.bits is not None:
        return bit_names(int(value), fmt.bits)
    return None


def _with_unit(text: str, unit: str) -> str:
    unit = DISPLAY_UNITS.get(unit, unit)
    return f"{text} {unit}" if unit else text


def format_values(formats: Sequence[SignalFormat], values: Sequence[float]) -> str:
    """A record's values with their DBC names and units: ``RATE (+0.01000, …) rad/s`` for a
    NAME_X, _Y, _Z triple, ``TEMP 23.45 °C``, ``MODE TRACKING``, ``FLAGS GYRO_STALE|RESET``."""
    parts = []
    i = 0
    while i < len(formats):
        fmt = formats[i]
        trio = formats[i : i + 3]
        stem = fmt.name[:-2]
        if (
            len(trio) == 3
            and [f.name for f in trio] == [stem + a for a in AXES]
            and len({(f.unit, f.decimals) for f in trio}) == 1
        ):
            inner = ", ".join(f"{v:+.{fmt.decimals}f}" for v in values[i : i + 3])
            parts.append(_with_unit(f"{stem} ({inner})", fmt.unit))
            i += 3
            continue
        label = signal_label(fmt, values[i])
        parts.append(
            f"{fmt.name} {label}"
            if label is not None
            else _with_unit(f"{fmt.name} {values[i]:.{fmt.decimals}f}", fmt.unit)
        )
        i += 1
    return "  ".join(parts)


def _rate(hz: float) -> str:
    return "–" if math.isnan(hz) else f"{hz:.1f}"


def _other_rejected(rejected: dict[str, int]) -> str:
    other = {k: v for k, v in rejected.items() if k != RejectReason.BAD_CRC.value}
    return ", ".join(f"{k} {v}" for k, v in sorted(other.items())) or "0"


def frame_row(stats: FrameStats, formats: Sequence[SignalFormat]) -> tuple[str, ...]:
    last = (
        format_values(formats, shown_values(formats, stats.last.values())) if stats.last is not None else "–"
    )
    return (
        stats.frame,
        f"0x{stats.frame_id:03X}",
        _rate(stats.rate_hz),
        str(stats.received),
        str(stats.lost),
        str(stats.rejected.get(RejectReason.BAD_CRC.value, 0)),
        _other_rejected(stats.rejected),
        last,
    )


def table_rows(snap: MonitorSnapshot, formats: dict[str, tuple[SignalFormat, ...]]) -> list[tuple[str, ...]]:
    """The header and one row per frame type (by identifier), every cell a string."""
    frames = sorted(snap.frames, key=lambda f: f.frame_id)
    return [HEADER] + [frame_row(f, formats[f.frame]) for f in frames]


def totals(snap: MonitorSnapshot) -> dict[str, Any]:
    """The whole bus's counts: received, accepted, lost, rejected by reason (foreign frames
    as ``unknown_id``)."""
    rejected: Counter[str] = Counter()
    for f in snap.frames:
        rejected.update(f.rejected)
    if snap.foreign:
        rejected[RejectReason.UNKNOWN_ID.value] += snap.foreign
    per_id = {f.frame_id: f for f in snap.frames}  # a message of two records once
    return {
        "received": snap.received,
        "accepted": sum(f.accepted for f in per_id.values()),
        "lost": sum(f.lost for f in per_id.values()),
        "rejected": dict(sorted(rejected.items())),
    }


def render_table(snap: MonitorSnapshot, formats: dict[str, tuple[SignalFormat, ...]], bus: str) -> str:
    """The table as text: a title line, the aligned rows and a line of totals."""
    rows = table_rows(snap, formats)
    widths = [max(len(r[c]) for r in rows) for c in range(len(HEADER) - 1)]
    lines = [f"hil monitor: {bus}, {snap.elapsed_s:.1f} s; rates over the last {snap.window_s:g} s of frames"]
    for row in rows:
        cells = [
            cell.rjust(w) if c in NUMERIC_COLUMNS else cell.ljust(w)
            for c, (cell, w) in enumerate(zip(row, widths, strict=False))
        ]
        lines.append("  ".join([*cells, row[-1]]).rstrip())
    t = totals(snap)
    rejected = ", ".join(f"{k} {v}" for k, v in t["rejected"].items()) or "none"
    lines.append(
        f"total: received {t['received']}, accepted {t['accepted']}, lost {t['lost']}, rejected: {rejected}"
    )
    return "\n".join(lines)


def last_dict(record: Record, formats: Sequence[SignalFormat]) -> dict[str, Any]:
    values = shown_values(formats, record.values())
    labels = {f.name: label for f, v in zip(formats, values, strict=True) if (label := signal_label(f, v))}
    return {
        "timestamp_s": record.timestamp_s,
        "seq": record.seq,
        "signals": {f.name: v for f, v in zip(formats, values, strict=True)},
        **({"labels": labels} if labels else {}),
        "text": format_values(formats, values),
    }


def snapshot_dict(
    snap: MonitorSnapshot, formats: dict[str, tuple[SignalFormat, ...]], bus: str
) -> dict[str, Any]:
    """The snapshot for JSON: the bus's totals and, per frame type, its counts, rates, units
    (the DBC's) and last value (NaN rates, with fewer than two frames, stay NaN)."""
    frames = {}
    for f in snap.frames:
        fmts = formats[f.frame]
        frames[f.frame] = {
            "id": f"0x{f.frame_id:03X}",
            "received": f.received,
            "accepted": f.accepted,
            "lost": f.lost,
            "rejected": dict(sorted(f.rejected.items())),
            "rate_hz": f.rate_hz,
            "mean_rate_hz": f.mean_rate_hz,
            "units": {s.name: s.unit for s in fmts if s.unit},
            "last": last_dict(f.last, fmts) if f.last is not None else None,
        }
    return {
        "bus": bus,
        "elapsed_s": snap.elapsed_s,
        "window_s": snap.window_s,
        **totals(snap),
        "foreign_frames": snap.foreign,
        "frames": frames,
    }


# ----------------------------------------------------------------------------- the loop


@dataclass(frozen=True)
class MonitorRun:
    snapshot: MonitorSnapshot  # every frame the run saw
    formats: dict[str, tuple[SignalFormat, ...]]  # for render_table and snapshot_dict
    bus: str  # interface:channel
    stopped_by: str | None  # the signal's name, or None at the end of the duration
    bus_reopens: int


def run_monitor(
    bus_config: dict[str, Any],
    *,
    duration_s: float | None = None,
    every_s: float | None = None,
    on_snapshot: Callable[[MonitorSnapshot, dict[str, tuple[SignalFormat, ...]], str], None] | None = None,
    say: Callable[[str], None] = lambda text: None,
    profile: BusProfile | None = None,
) -> MonitorRun:
    """Listen on the bus ``bus_config`` describes until SIGINT or SIGTERM, or for
    ``duration_s`` wall seconds, calling ``on_snapshot`` every ``every_s``; the final
    snapshot is returned. A bus that fails is reopened with back-off (said through ``say``).
    Nothing is sent on the bus. ``profile``: the bus profile whose frames are shown (default
    the ICD's)."""
    codec = (profile or load_profile()).codec
    formats = signal_formats(codec)
    monitor = BusMonitor(codec)
    bus = bus_name(bus_config)
    with StopRequested() as stop:
        monitor.warm_up()  # compiled before the bus opens: the first frames are not held up
        with ReopeningBus(bus_config, [monitor], say=say) as live:
            say(f"listening on {bus}; Ctrl-C to stop")
            if bus_config.get("interface") == "virtual":
                say(VIRTUAL_NOTE)
            started = time.monotonic()
            next_at = started + every_s if every_s else math.inf

            def done() -> bool:
                return stop.requested or (duration_s is not None and time.monotonic() - started >= duration_s)

            while not done():
                live.check(done)
                monitor.flush()  # decoded as they come: the rates' clock follows the bus
                now = time.monotonic()
                if on_snapshot is not None and now >= next_at:
                    on_snapshot(monitor.snapshot(now - started), formats, bus)
                    next_at += every_s * max(1, math.ceil((now - next_at) / every_s))  # type: ignore[operator]
                wake = min(next_at, started + duration_s if duration_s is not None else math.inf)
                time.sleep(max(0.0, min(0.05, wake - time.monotonic())))
            listened_s = time.monotonic() - started
    # Taken once the receive thread has stopped: every frame received is in it.
    return MonitorRun(
        monitor.snapshot(listened_s), formats, bus, stop.signal_name if stop.requested else None, live.reopens
    )
