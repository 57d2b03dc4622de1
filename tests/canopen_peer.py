"""A CANopen node's frames for the bus-profile tests, packed by the canopen library itself.

The TPDOs come from canopen's own PDO maps (read from the EDS, each mapped variable's raw value
set, the map's ``data`` taken), the TIME frames from canopen's TIME_OF_DAY format and epoch:
the reference encoder the project's compiled codec is checked against (profiles/
imu.eds and example-canopen.toml). ``icd_to_canopen`` rewrites an ICD capture as that node's traffic.
Tests only: it imports nothing from hil.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Sequence
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import can
import canopen
import cantools
import numpy as np
from canopen import timestamp
from canopen.objectdictionary import ODArray, ODRecord, datatypes
from canopen.pdo.base import PdoVariable
from profile_reencode import GYRO_HK, GYRO_RATE, ICD_DBC, MAG_FIELD, MAG_HK, OBC_TIME, icd_frames, mag_hk_at

PROFILES = Path(__file__).resolve().parents[1] / "profiles"
IMU_EDS = PROFILES / "example-imu.eds"
CANOPEN_PROFILE = PROFILES / "example-canopen.toml"
NODE_ID = 0x12

# canopen's own TIME constants: its epoch (1984-01-01 as a Unix time) and the day
CANOPEN_EPOCH = datetime.fromtimestamp(timestamp.OFFSET, UTC)
ONE_DAY = timedelta(seconds=timestamp.ONE_DAY)

# The ICD's units (rad/s, uT, degC) into a profile's: a factor, or for temperatures an offset.
RATE_FACTOR = {"rad/s": 1.0, "deg/s": math.degrees(1.0), "mrad/s": 1e3, "mdps": 1e3 * math.degrees(1.0)}
FIELD_FACTOR = {"uT": 1.0, "nT": 1e3, "mG": 10.0, "G": 0.01, "mT": 1e-3}
TEMP_OFFSET = {"degC": 0.0, "K": 273.15}

_INDEX_REF = re.compile(r"(?:0x)?([0-9a-f]{1,4}):(?:0x)?([0-9a-f]{1,2})|0x([0-9a-f]{1,4})", re.IGNORECASE)


def tpdo_node(eds: Path = IMU_EDS, node_id: int = NODE_ID) -> canopen.RemoteNode:
    """canopen's node for ``eds``, its TPDO maps read from the object dictionary (``$NODEID``
    resolved); a network without a bus is attached, as PdoMap.read subscribes to one."""
    node = canopen.RemoteNode(node_id, canopen.import_od(str(eds), node_id))
    canopen.Network().add_node(node)
    node.tpdo.read(from_od=True)
    return node


def mapped(node: canopen.RemoteNode, ref: str | int | list[int]) -> PdoVariable:
    """canopen's variable of object ``ref`` ("0x6001:01", [0x6001, 1], "MagField.X") in the
    first enabled TPDO that maps it."""
    od = node.object_dictionary
    if isinstance(ref, str) and (m := _INDEX_REF.fullmatch(ref)):
        index, sub = (int(m[1], 16), int(m[2], 16)) if m[1] else (int(m[3], 16), 0)
    elif isinstance(ref, str):
        var = od[ref]
        index, sub = var.index, var.subindex
    else:
        index, sub = (ref, 0) if isinstance(ref, int) else ref
    if isinstance(od[index], ODRecord | ODArray):
        od[index][sub]  # KeyError if not there
    for pdo_map in node.tpdo.map.values():
        for var in pdo_map.map:
            if pdo_map.enabled and var.length and (var.od.index, var.od.subindex) == (index, sub):
                return var
    raise KeyError(f"{ref!r} is mapped by no enabled TPDO")


def raw_limits(var: PdoVariable) -> tuple[int, int]:
    """The raw range of a mapped integer: its bits, narrowed by the EDS's LowLimit/HighLimit."""
    if var.od.data_type in datatypes.SIGNED_TYPES:
        lo, hi = -(1 << (var.length - 1)), (1 << (var.length - 1)) - 1
    else:
        lo, hi = 0, (1 << var.length) - 1
    return max(lo, var.od.min if var.od.min is not None else lo), min(
        hi, var.od.max if var.od.max is not None else hi
    )


def encode(variables: Sequence[PdoVariable], raws: Sequence[int]) -> tuple[int, bytes]:
    """(COB-ID, data) of the one TPDO carrying ``variables``, each set to its raw value by
    canopen (``var.raw = ...`` packs it into the map's ``data``)."""
    pdo_map = variables[0].pdo_parent
    for var, raw in zip(variables, raws, strict=True):
        if var.pdo_parent is not pdo_map:
            raise ValueError(f"{var.name} is in {var.pdo_parent.name}, not {pdo_map.name}")
        var.raw = int(raw)
    return pdo_map.cob_id, bytes(pdo_map.data)


def _message(cob_id: int, data: bytes, stamp_s: float, channel: Any = None) -> can.Message:
    return can.Message(
        timestamp=stamp_s,
        arbitration_id=cob_id,
        is_extended_id=False,
        dlc=len(data),
        data=data,
        channel=channel,
    )


def _profile(path: Path) -> dict[str, Any]:
    return tomllib.loads(path.read_text(encoding="utf-8"))


def _readings(node: canopen.RemoteNode, profile: dict[str, Any]) -> dict[str, list[PdoVariable]]:
    """The profile's objects as canopen's mapped variables: gyro (x, y, z), mag (x, y, z),
    temp (gyro, mag, then the status objects the profile names)."""
    gyro_t, mag_t = profile["gyro"]["temperature"], profile["mag"]["temperature"]
    temps = [gyro_t["object"], mag_t["object"], *[t["status"] for t in (gyro_t, mag_t) if "status" in t]]
    return {
        "gyro": [mapped(node, r) for r in profile["gyro"]["objects"]],
        "mag": [mapped(node, r) for r in profile["mag"]["objects"]],
        "temp": [mapped(node, r) for r in temps],
    }


def tpdo_frames(
    eds: Path,
    node_id: int,
    gyro: np.ndarray,
    mag: np.ndarray,
    temps: np.ndarray,
    stamps: Sequence[float],
    status: np.ndarray | None = None,
    profile: Path = CANOPEN_PROFILE,
) -> list[can.Message]:
    """The node's frames for n samples of raw object values (the profile's objects, in its
    order): ``gyro`` and ``mag`` (n, 3), ``temps`` (n, 2: the gyro's, the magnetometer's),
    ``status`` (n, 2, default 0); per sample TPDO1, TPDO2, TPDO3 (gyro, mag, temperatures in
    this EDS), all stamped ``stamps[i]``."""
    node = tpdo_node(eds, node_id)
    objs = _readings(node, _profile(profile))
    status = np.zeros((len(stamps), 2), dtype=np.int64) if status is None else status
    frames = []
    for i, stamp in enumerate(stamps):
        temp_raws = [*temps[i], *status[i]][: len(objs["temp"])]
        for variables, raws in ((objs["gyro"], gyro[i]), (objs["mag"], mag[i]), (objs["temp"], temp_raws)):
            frames.append(_message(*encode(variables, raws), float(stamp)))
    return frames


def time_frame(utc: datetime, stamp_s: float, channel: Any = None) -> can.Message:
    """A CANopen TIME frame (COB-ID 0x100, TIME_OF_DAY) for ``utc`` (a naive one taken as UTC),
    stamped ``stamp_s``: canopen's own struct (``<LH``: ms after midnight, days since its
    1984-01-01 epoch), its OFFSET and ONE_DAY, and whole milliseconds (truncated, as a clock
    reads). Not TimeProducer.transmit: it sends on a network, and packs ``int(seconds * 1000)``
    of a float Unix time, one millisecond short for most millisecond-exact times."""
    utc = utc.replace(tzinfo=UTC) if utc.tzinfo is None else utc.astimezone(UTC)
    days, rest = divmod(utc - CANOPEN_EPOCH, ONE_DAY)
    data = timestamp.TIME_OF_DAY_STRUCT.pack(rest // timedelta(milliseconds=1), days)
    return _message(timestamp.TimeProducer.cob_id, data, stamp_s, channel)


def _axes_t(section: dict[str, Any]) -> np.ndarray:
    """A profile's axes (board = axes @ signals) transposed: their inverse, checked orthogonal."""
    axes = np.array(section.get("axes", np.eye(3)), dtype=float)
    if not np.allclose(axes @ axes.T, np.eye(3)):
        raise ValueError(f"axes {section['axes']} are not orthogonal")
    return axes.T


def _raws(variables: Sequence[PdoVariable], values: Sequence[float], scale: float) -> list[int]:
    """Values in the profile's unit as raw object values (÷ scale, rounded), each clamped to its
    raw range: a board saturates rather than wraps."""
    out = []
    for var, value in zip(variables, values, strict=True):
        lo, hi = raw_limits(var)
        out.append(min(max(round(value / scale), lo), hi))
    return out


def icd_to_canopen(
    src: Path, dst: Path, eds: Path, node_id: int, epoch_utc: str, profile: Path = CANOPEN_PROFILE
) -> int:
    """Rewrite an ICD capture as the CANopen node of ``eds`` and ``profile`` would send it;
    returns the frames written.

    Each GYRO_RATE and MAG_FIELD frame becomes that reading's TPDO: the board vector b (ICD
    board axes) as signals s = axesᵀ b, in the profile's unit and scale. Each GYRO_HK becomes
    the temperature TPDO with that gyro temperature and status and the magnetometer's at or
    before the same timestamp (the MAG_HK of the same instant counts even when it follows;
    before the first MAG_HK, the first one's; a capture with GYRO_HK but no MAG_HK is refused);
    MAG_HK frames make none of their own. Each OBC_TIME becomes a TIME frame of UTC =
    ``epoch_utc`` + its mission time. ATT_*, unknown identifiers and ICD frames with a bad DLC
    or CRC are dropped; no SYNC frames are added (TPDO1 is sent on SYNC). Timestamps and
    channels are the source's; values beyond an object's raw range are clamped to it."""
    epoch = datetime.fromisoformat(epoch_utc)
    if epoch.utcoffset() != timedelta(0):
        raise ValueError(f"epoch_utc {epoch_utc!r}: expected a UTC time (Z)")
    icd = cantools.database.load_file(ICD_DBC, strict=True)
    doc = _profile(profile)
    node = tpdo_node(eds, node_id)
    objs = _readings(node, doc)
    gyro, mag = doc["gyro"], doc["mag"]
    gyro_t, mag_t = gyro["temperature"], mag["temperature"]
    sensors = {
        GYRO_RATE: (
            objs["gyro"],
            ("RATE_X", "RATE_Y", "RATE_Z"),
            _axes_t(gyro) * RATE_FACTOR[gyro["unit"]],
            gyro.get("scale", 1),
        ),
        MAG_FIELD: (
            objs["mag"],
            ("FIELD_X", "FIELD_Y", "FIELD_Z"),
            _axes_t(mag) * FIELD_FACTOR[mag["unit"]],
            mag.get("scale", 1),
        ),
    }

    frames = icd_frames(src, icd, frozenset({OBC_TIME, GYRO_RATE, MAG_FIELD, GYRO_HK, MAG_HK}))
    mag_hk = mag_hk_at(src, icd, frames)

    written = 0
    with can.Logger(dst) as writer:
        for m in frames:
            fid = m.arbitration_id
            if fid == OBC_TIME:
                micros = icd.decode_message(fid, m.data, scaling=False)["MISSION_TIME"]
                out = time_frame(epoch + timedelta(microseconds=int(micros)), m.timestamp, m.channel)
            elif fid in sensors:
                variables, names, to_signals, scale = sensors[fid]
                fields = icd.decode_message(fid, m.data)
                s = to_signals @ np.array([fields[k] for k in names], dtype=float)
                out = _message(
                    *encode(variables, _raws(variables, s.tolist(), scale)), m.timestamp, m.channel
                )
            elif fid == GYRO_HK:
                fields = icd.decode_message(fid, m.data, decode_choices=False)
                mag_fields = mag_hk(m.timestamp)
                temps = [
                    (fields["TEMP"] + TEMP_OFFSET[gyro_t["unit"]]) / gyro_t.get("scale", 1),
                    (mag_fields["TEMP"] + TEMP_OFFSET[mag_t["unit"]]) / mag_t.get("scale", 1),
                ]
                raws = _raws(objs["temp"][:2], temps, 1.0)
                raws += [fields["STATUS"], mag_fields["STATUS"]][: len(objs["temp"]) - 2]
                out = _message(*encode(objs["temp"], raws), m.timestamp, m.channel)
            else:
                continue  # MAG_HK: read above, sent inside the temperature TPDOs
            writer.on_message_received(out)
            written += 1
    return written
