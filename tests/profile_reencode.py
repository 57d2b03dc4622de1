"""ICD captures rewritten for the bus-profile tests: without the OBC clock and the estimates
(`strip_obc`), or in a vendor's dialect (`icd_to_vendor`: profiles/example-vendor.dbc and
vendor.toml) packed by cantools' own encoder, so that the profile path is checked against an
encoder that is not the project's codec. Tests only: it imports nothing from hil."""

from __future__ import annotations

import bisect
import math
import tomllib
from collections.abc import Callable
from pathlib import Path

import can
import cantools
import numpy as np
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage

REPO = Path(__file__).resolve().parents[1]
ICD_DBC = REPO / "dbc" / "adcs.dbc"
VENDOR_DBC = Path(__file__).resolve().parents[1] / "profiles" / "example-vendor.dbc"

OBC_TIME = 0x010
ATT_FRAMES = frozenset({0x0C0, 0x0C1, 0x0C2})  # ATT_QUAT, ATT_RATE, ATT_STATUS
GYRO_RATE, GYRO_HK, MAG_FIELD, MAG_HK = 0x0A0, 0x0A1, 0x0B0, 0x0B1

# The ICD's units (rad/s, uT, degC) into a profile's: a factor, or for temperatures an offset.
RATE_FACTOR = {"rad/s": 1.0, "deg/s": math.degrees(1.0)}
FIELD_FACTOR = {"uT": 1.0, "mG": 10.0, "nT": 1000.0, "G": 0.01}  # 1 uT = 10 mG
TEMP_OFFSET = {"degC": 0.0, "K": 273.15}


def icd_crc(frame_id: int, data: bytes) -> int:
    """The ICD's CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over the 11-bit identifier
    as a little-endian uint16, then bytes 0..6; written out here rather than imported from
    hil.icd, so that the tests' inputs do not lean on the code under test."""
    crc = 0xFF
    for byte in frame_id.to_bytes(2, "little") + bytes(data[:7]):
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def _is_icd(msg: can.Message, ids: frozenset[int]) -> bool:
    """An ICD frame with one of ``ids``: 11-bit, a data frame (29-bit frames are never the ICD's)."""
    return not (msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame) and msg.arbitration_id in ids


def strip_obc(src: Path, dst: Path) -> int:
    """Copy an ICD capture without its OBC_TIME and ATT_* frames (a bench of the two boards alone,
    whose clock is the bus timestamps); every other frame as it was, bytes, timestamp and channel.
    Returns the frames written."""
    written = 0
    with can.LogReader(src) as reader, can.Logger(dst) as writer:
        for msg in reader:
            if _is_icd(msg, ATT_FRAMES | {OBC_TIME}):
                continue
            writer.on_message_received(msg)
            written += 1
    return written


def _valid_icd(icd: Database, msg: can.Message) -> bool:
    """A sensor frame the estimator would accept: the message's DLC and a good CRC in byte 7."""
    length = icd.get_message_by_frame_id(msg.arbitration_id).length
    return msg.dlc == length == len(msg.data) and msg.data[7] == icd_crc(msg.arbitration_id, msg.data)


def icd_frames(src: Path, icd: Database, ids: frozenset[int]) -> list[can.Message]:
    """The whole capture's good ICD frames with one of ``ids`` (11-bit data frames, the
    message's DLC, a good CRC): whole, since a temperature frame looks ahead for the MAG_HK."""
    with can.LogReader(src) as reader:
        return [m for m in reader if _is_icd(m, ids) and _valid_icd(icd, m)]


def mag_hk_at(src: Path, icd: Database, frames: list[can.Message]) -> Callable[[float], dict]:
    """The fields of the latest MAG_HK at or before a time (the first one before any): the
    magnetometer's temperature a combined temperature frame carries."""
    mag_hk = [(m.timestamp, icd.decode_message(MAG_HK, m.data)) for m in frames if m.arbitration_id == MAG_HK]
    if not mag_hk and any(m.arbitration_id == GYRO_HK for m in frames):
        raise ValueError(f"{src}: GYRO_HK without any MAG_HK, no magnetometer temperature to send")
    times = [t for t, _ in mag_hk]
    return lambda t: mag_hk[max(bisect.bisect_right(times, t) - 1, 0)][1]


def _encode(message: DbcMessage, values: dict[str, float]) -> bytes:
    """cantools' own encoder (strict: in range, every signal given), each value first clamped to
    its signal's [min|max]: a vendor board saturates rather than wraps (its gyro's ±65.5 deg/s is
    narrower than the ICD's ±2 rad/s)."""
    clamped = {}
    for sig in message.signals:
        value = float(values[sig.name])
        lo = -math.inf if sig.minimum is None else float(sig.minimum)
        hi = math.inf if sig.maximum is None else float(sig.maximum)
        clamped[sig.name] = min(max(value, lo), hi)
    return bytes(message.encode(clamped, scaling=True, strict=True))


def _axes(section: dict) -> np.ndarray:
    """A profile's axes (board = axes @ signals), checked orthogonal so that axesᵀ is its inverse."""
    axes = np.array(section["axes"], dtype=float)
    if not np.allclose(axes @ axes.T, np.eye(3)):
        raise ValueError(f"axes {section['axes']} are not orthogonal")
    return axes


def _sensor(section: dict, icd_signals: tuple[str, ...], factors: dict[str, float]) -> tuple:
    """How one ICD sensor frame becomes the profile's: (vendor message, its signals, the ICD's
    signals, axesᵀ, the unit factor)."""
    return (
        section["message"],
        list(section["signals"]),
        icd_signals,
        _axes(section).T,
        factors[section["unit"]],
    )


def icd_to_vendor(src: Path, dst: Path, vendor_dbc: Path = VENDOR_DBC) -> int:
    """Rewrite an ICD capture in the vendor dialect described by ``vendor_dbc`` and the profile
    beside it (same name, ``.toml``); returns the frames written.

    Each GYRO_RATE and MAG_FIELD frame becomes one gyro or magnetometer frame: the board vector b
    (ICD board axes) as signals s = axesᵀ b, in the profile's units. Each GYRO_HK becomes one
    temperature frame with that gyro temperature and the magnetometer's at or before the same
    timestamp (the MAG_HK of the same instant counts even when it follows in the file; before the
    first MAG_HK, the first one's value; the capture in time order); MAG_HK frames make no frame
    of their own, and a capture with GYRO_HK but no MAG_HK is refused. OBC_TIME, ATT_*, unknown
    identifiers and ICD frames with a bad DLC or CRC are dropped. Timestamps and channels are the
    source's; identifiers and DLCs the vendor DBC's; counters count from 0 per message, modulo
    16; values out of a signal's range are clamped to it."""
    icd = cantools.database.load_file(ICD_DBC, strict=True)
    vendor = cantools.database.load_file(vendor_dbc, strict=True)
    profile = tomllib.loads(vendor_dbc.with_suffix(".toml").read_text(encoding="utf-8"))
    gyro, mag = profile["gyro"], profile["mag"]
    gyro_t, mag_t = gyro["temperature"], mag["temperature"]
    if gyro_t["message"] != mag_t["message"]:
        raise ValueError("this re-encoder knows one temperature message carrying both boards'")
    sensors = {
        GYRO_RATE: _sensor(gyro, ("RATE_X", "RATE_Y", "RATE_Z"), RATE_FACTOR),
        MAG_FIELD: _sensor(mag, ("FIELD_X", "FIELD_Y", "FIELD_Z"), FIELD_FACTOR),
    }
    counters = {name: section["counter"] for name, section in profile.get("integrity", {}).items()}
    sent = dict.fromkeys(counters, 0)

    frames = icd_frames(src, icd, frozenset({*sensors, GYRO_HK, MAG_HK}))
    mag_hk = mag_hk_at(src, icd, frames)

    written = 0
    with can.Logger(dst) as writer:
        for m in frames:
            fields = icd.decode_message(m.arbitration_id, m.data, decode_choices=False)
            if m.arbitration_id in sensors:
                name, signals, icd_signals, axes_t, factor = sensors[m.arbitration_id]
                s = axes_t @ np.array([fields[k] for k in icd_signals], dtype=float) * factor
                values = dict(zip(signals, s.tolist(), strict=True))
            elif m.arbitration_id == GYRO_HK:
                name = gyro_t["message"]
                values = {
                    gyro_t["signal"]: fields["TEMP"] + TEMP_OFFSET[gyro_t["unit"]],
                    mag_t["signal"]: mag_hk(m.timestamp)["TEMP"] + TEMP_OFFSET[mag_t["unit"]],
                }
            else:
                continue  # MAG_HK: read above, sent inside the temperature frames
            message = vendor.get_message_by_name(name)
            if name in counters:
                values[counters[name]] = sent[name] % 16
                sent[name] += 1
            writer.on_message_received(
                can.Message(
                    timestamp=m.timestamp,
                    arbitration_id=message.frame_id,
                    is_extended_id=message.is_extended_frame,
                    dlc=message.length,
                    data=_encode(message, values),
                    channel=m.channel,
                )
            )
            written += 1
    return written


def rewrite_readings(
    src: Path, dst: Path, frame_id: int, reading: Callable[[float, np.ndarray], np.ndarray]
) -> int:
    """Copy an ICD capture with the three values of each good frame ``frame_id`` (GYRO_RATE or
    MAG_FIELD, in the ICD's units) replaced by ``reading(timestamp, values)``, clamped to each
    signal's range as a board saturates; its SEQ kept and its CRC made anew, so the frames stay
    valid: a board (or a table reading it) gone wrong. Every other frame as it was. Returns the
    frames rewritten."""
    icd = cantools.database.load_file(ICD_DBC, strict=True)
    message = icd.get_message_by_frame_id(frame_id)
    axes = [s.name for s in message.signals if s.name not in ("SEQ", "CRC")]
    rewritten = 0
    with can.LogReader(src) as reader, can.Logger(dst) as writer:
        for msg in reader:
            if _is_icd(msg, frozenset({frame_id})) and _valid_icd(icd, msg):
                fields = icd.decode_message(frame_id, msg.data, decode_choices=False)
                new = reading(msg.timestamp, np.array([fields[a] for a in axes], dtype=float))
                values = {**fields, **dict(zip(axes, np.asarray(new, dtype=float).tolist(), strict=True))}
                data = bytearray(_encode(message, {**values, "CRC": 0}))
                data[7] = icd_crc(frame_id, data)
                msg = can.Message(
                    timestamp=msg.timestamp,
                    arbitration_id=frame_id,
                    is_extended_id=False,
                    dlc=len(data),
                    data=bytes(data),
                    channel=msg.channel,
                )
                rewritten += 1
            writer.on_message_received(msg)
    return rewritten


def turning_field(t_s: float, _: np.ndarray) -> np.ndarray:
    """A magnetometer reading of 40-95 µT turning at 100 deg/s about a fixed axis of the
    board's (issue 27's frames): plausible one by one, impossible under a still gyro."""
    axis = np.array([1.0, 2.0, 0.5]) / math.sqrt(5.25)
    start = np.array([0.3, -0.4, 0.866])
    start -= axis * (start @ axis)
    start /= np.linalg.norm(start)
    angle = math.radians(100.0) * t_s
    size = 67.5 + 27.5 * math.sin(2 * math.pi * t_s / 37.0)
    return size * (math.cos(angle) * start + math.sin(angle) * np.cross(axis, start))
