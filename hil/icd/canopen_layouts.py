"""A CANopen node's transmit PDOs as plain layouts: where each object a bus profile names sits.

A CANopen board describes itself in an EDS (or a DCF: an EDS with the node's own values): its
object dictionary, and in 0x1800.. (communication: COB-ID, transmission type) and 0x1A00..
(mapping) how each TPDO's frame is laid out. Both are read here with the canopen library, its
EDS parser and its own PDO maps (``PdoMap.read(from_od=True)``), so that a layout is exactly
what canopen's encoder writes; hil.icd.profile gets one :class:`PdoSignal` per object it names,
and from :func:`time_signals` the two fields of the CiA 301 TIME object (the clock).
"""

from __future__ import annotations

import io
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable, datatypes

from hil.errors import HilError, ProfileError
from hil.icd.layouts import SignalLayout, limited_raw_range
from hil.io.textio import read_bounded

TIME_COB_ID = 0x100  # CiA 301's default COB-ID of the TIME object
TIME_DLC = 6  # TIME_OF_DAY: 4 bytes (28 bits of ms after midnight, 4 reserved), 2 bytes of days
MS_PER_DAY = 86_400_000
MAX_EDS_BYTES = 16 << 20  # the EDS of a large drive is ~1 MB
MAX_SIGNAL_BITS = 52  # as hil.icd.profile: a float64 holds every integer up to 2**53 exactly
MAX_PDO_BITS = 64  # a classic CAN frame; the codec reads a frame as one 64-bit word
COB_ID_29_BIT = 1 << 29  # the "frame" bit of a PDO's COB-ID entry (0x18xx:01)

# "0x6001:01", "6001:01", "0x6001:0x01", "0x6003" (a plain variable, subindex 0); hex as in an EDS
_INDEX_REF = re.compile(
    r"(?:0x([0-9a-f]{1,4})|([0-9a-f]{1,4})(?=:))(?::(?:0x)?([0-9a-f]{1,2}))?", re.IGNORECASE
)
_TYPE_NAMES = {v: k for k, v in vars(datatypes).items() if k.isupper() and isinstance(v, int)}


@dataclass(frozen=True, slots=True)
class PdoSignal:
    """One object as its TPDO carries it."""

    cob_id: int  # the TPDO's 11-bit COB-ID, $NODEID resolved
    pdo_name: str  # "TPDO1".. by the map's number (0x1800 + n − 1), not canopen's "TxPDO1_node18"
    dlc: int  # bytes the TPDO's whole mapping fills
    signal: SignalLayout  # little-endian; start_bit the object's bit offset in the PDO
    transmission: str  # "sync" (types 0..240) or "event" (254, 255)


def load_od(eds: Path, node_id: int, where: str) -> canopen.ObjectDictionary:
    """The object dictionary of an EDS or DCF, ``$NODEID`` resolved with ``node_id`` (which
    overrides a DCF's own NodeID, the profile being the one place that names it). ``where``
    names the profile and its key (``"canopen.toml: canopen.eds"``) for the error line.

    The file is read within bounds and decoded here rather than by canopen (which opens it in
    the locale's encoding): CiA 306 asks for ASCII, vendor tools write cp1252 degree signs in
    descriptions, so UTF-8 is tried first and Latin-1, which cannot fail, after it."""
    if isinstance(node_id, bool) or not isinstance(node_id, int) or not 1 <= node_id <= 127:
        raise ProfileError(f"{where}: node id {node_id!r} is not a CANopen node id (1..127)")
    if eds.suffix.lower() not in (".eds", ".dcf"):
        raise ProfileError(f"{where}: {eds}: expected an EDS or DCF file (.eds, .dcf)")
    try:
        data = read_bounded(eds, "EDS", MAX_EDS_BYTES)
    except HilError as exc:
        raise ProfileError(f"{where}: {exc}") from None
    try:
        text = data.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    source = io.StringIO(text)
    source.name = str(eds)  # type: ignore[misc]  # canopen.import_od picks the parser by the name's suffix
    try:
        return canopen.import_od(source, node_id)
    except Exception as exc:  # configparser's errors, KeyError, ValueError, ObjectDictionaryError
        raise ProfileError(f"{where}: {eds}: not a readable EDS ({_one_line(exc)})") from None


def object_signal(
    od: canopen.ObjectDictionary, eds: Path, node_id: int, ref: str | int | list[int], key: str
) -> PdoSignal:
    """Where the object ``ref`` sits in the first enabled TPDO that maps it (TPDO1 first).

    ``ref`` is "0xIIII:SS" (hex, as an EDS writes them), [index, subindex] (TOML integers),
    an index alone for a plain variable, or the EDS name ("GyroRate.X": the record's
    ParameterName and its entry's; a plain variable's own). Errors are one line naming the
    EDS, the profile ``key`` and ``ref``."""
    shown = _shown(ref)

    def fail(problem: str) -> ProfileError:
        return ProfileError(f"{eds}: {key}: {shown} {problem}")

    var = _variable(od, ref, fail)
    tpdo = _tpdos(od, node_id, fail)
    disabled = []
    for n, pdo_map in sorted(tpdo.map.items()):
        for mapped in pdo_map.map:
            if mapped.length and (mapped.od.index, mapped.od.subindex) == (var.index, var.subindex):
                if pdo_map.enabled:
                    return _pdo_signal(od, n, pdo_map, mapped, fail)
                disabled.append(f"TPDO{n}")
    if disabled:
        raise fail(f"is mapped only by {', '.join(disabled)}, disabled (bit 31 of the COB-ID)")
    raise fail("is mapped by no TPDO")


def time_signals() -> tuple[int, int, SignalLayout, SignalLayout]:
    """The CiA 301 TIME object (TIME_OF_DAY): (COB-ID 0x100, DLC 6, the milliseconds after
    midnight, 28 bits at bit 0, and the days since 1984-01-01, 16 bits at bit 32), both
    little-endian and unsigned, UTC. The milliseconds' range stops at the day's last one."""
    ms = SignalLayout("TIME_OF_DAY.ms", 0, 28, False, 1.0, 0.0, 0, MS_PER_DAY - 1)
    days = SignalLayout("TIME_OF_DAY.days", 32, 16, False, 1.0, 0.0, 0, 0xFFFF)
    return TIME_COB_ID, TIME_DLC, ms, days


def _variable(od: canopen.ObjectDictionary, ref: Any, fail: Any) -> ODVariable:
    """The object dictionary's variable that ``ref`` names."""
    if isinstance(ref, str) and (m := _INDEX_REF.fullmatch(ref.strip())):
        index, sub = int(m[1] or m[2], 16), int(m[3] or "0", 16)
    elif isinstance(ref, str):
        try:
            obj = od[ref]
        except KeyError:
            raise fail("is not in the object dictionary") from None
        if isinstance(obj, ODRecord | ODArray):
            entries = ", ".join(f"{obj.name}.{obj[s].name}" for s in obj if s)
            raise fail(f"is a whole record: name one of its entries ({entries})")
        return obj
    elif _is_int(ref) or (isinstance(ref, list | tuple) and len(ref) == 2 and all(map(_is_int, ref))):
        index, sub = (ref, 0) if _is_int(ref) else ref
    else:
        raise fail('is not an object: expected "0xIIII:SS", [index, subindex] or an EDS name')
    if not (0 <= index <= 0xFFFF and 0 <= sub <= 0xFF):
        raise fail("is not an object: the index is 16 bits, the subindex 8")
    obj = od.get(index)
    if isinstance(obj, ODVariable) and sub == 0:
        return obj
    if isinstance(obj, ODRecord) and sub in obj.subindices:
        return obj[sub]
    if isinstance(obj, ODArray) and (sub in obj.subindices or 1 <= sub <= _entries(obj)):
        return obj[sub]  # canopen makes an array's entries past the first from its first
    raise fail("is not in the object dictionary")


def _tpdos(od: canopen.ObjectDictionary, node_id: int, fail: Any) -> Any:
    """The node's TPDO maps as canopen reads them from the object dictionary: the DCF's
    ParameterValue where given, else the EDS's DefaultValue."""
    try:
        node = canopen.RemoteNode(node_id, od)
        canopen.Network().add_node(node)  # a network without a bus: PdoMap.read subscribes to it
    except (KeyError, ValueError) as exc:  # a 0x18xx without its 0x1Axx
        raise fail(f"cannot be looked up: the TPDOs are incomplete ({_one_line(exc)})") from None
    for n, pdo_map in sorted(node.tpdo.map.items()):
        try:
            pdo_map.read(from_od=True)
        except Exception as exc:  # a missing entry (KeyError), no value (TypeError), ...
            raise fail(
                f"cannot be looked up: TPDO{n} (0x{0x1800 + n - 1:04X}, 0x{0x1A00 + n - 1:04X}) cannot be read ({_one_line(exc)})"
            ) from None
    return node.tpdo


def _pdo_signal(od: canopen.ObjectDictionary, n: int, pdo_map: Any, mapped: Any, fail: Any) -> PdoSignal:
    name = f"TPDO{n}"
    _check_mapping(od, name, pdo_map, fail)
    if pdo_map.length > MAX_PDO_BITS:
        raise fail(f"is in {name}, which maps {pdo_map.length} bits: more than a CAN frame's {MAX_PDO_BITS}")
    if _od_value(pdo_map.com_record.od[1]) & COB_ID_29_BIT or pdo_map.cob_id > 0x7FF:
        raise fail(f"is in {name}, whose COB-ID 0x{pdo_map.cob_id:X} is a 29-bit identifier: not supported")
    trans = pdo_map.trans_type
    if not (0 <= trans <= 240 or trans in (254, 255)):
        raise fail(f"is in {name}, whose transmission type {trans} is not sync (0..240) or event (254, 255)")
    data_type = mapped.od.data_type
    type_name = _TYPE_NAMES.get(data_type, f"data type 0x{data_type or 0:04X}")
    if data_type in datatypes.FLOAT_TYPES:
        raise fail(f"is {type_name}: {type_name} not supported (the codec reads integers)")
    if data_type not in datatypes.INTEGER_TYPES:
        raise fail(f"is {type_name}: not an integer object")
    length, signed = mapped.length, data_type in datatypes.SIGNED_TYPES
    if length > len(mapped.od) or length > MAX_SIGNAL_BITS:
        raise fail(f"is mapped with {length} bits: more than its {type_name} has, or than {MAX_SIGNAL_BITS}")
    # LowLimit/HighLimit are raw values; canopen parses a signed type's hex limits as two's complement
    lo, hi = limited_raw_range(length, signed, 1.0, 0.0, mapped.od.min, mapped.od.max)
    if lo > hi:
        raise fail(f"has an empty range (LowLimit {mapped.od.min}, HighLimit {mapped.od.max})")
    # Factor= is not CiA 306; canopen reads it where a tool wrote it, else 1
    factor = float(mapped.od.factor)
    if factor == 0 or not math.isfinite(factor):
        raise fail(f"has a Factor of {factor}")
    signal = SignalLayout(mapped.name, mapped.offset, length, signed, factor, 0.0, lo, hi)
    transmission = "sync" if trans <= 240 else "event"
    return PdoSignal(pdo_map.cob_id, name, len(pdo_map.data), signal, transmission)


def _check_mapping(od: canopen.ObjectDictionary, name: str, pdo_map: Any, fail: Any) -> None:
    """canopen's PdoMap.read logs and skips a mapping entry whose object is not in the object
    dictionary, which would move every object after it; such a TPDO is refused instead."""
    entries = pdo_map.map_array.od
    for sub in range(1, _od_value(entries[0]) + 1):
        value = _od_value(entries[sub])
        index, subindex, size = value >> 16, (value >> 8) & 0xFF, value & 0x7F
        if index and size and not _in_od(od, index, subindex):
            raise fail(
                f"is in {name}, whose mapping 0x{entries.index:04X}:{sub:02X} names 0x{index:04X}:{subindex:02X}, not in the object dictionary"
            )


def _in_od(od: canopen.ObjectDictionary, index: int, sub: int) -> bool:
    """Whether canopen's PdoMap finds the object of a mapping entry (for a plain variable it
    ignores the subindex, as it does)."""
    try:
        obj = od[index]
        if isinstance(obj, ODRecord | ODArray):
            obj[sub]
    except KeyError:
        return False
    return True


def _od_value(var: ODVariable) -> int:
    """What PdoMap.read(from_od=True) reads: the DCF's ParameterValue, else the DefaultValue."""
    value = var.value if var.value is not None else var.default
    return int(value or 0)


def _entries(arr: ODArray) -> int:
    try:
        return _od_value(arr[0])
    except (KeyError, TypeError, ValueError):
        return 0


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _shown(ref: Any) -> str:
    """``ref`` as the error line shows it: a name as written, numbers as 0xIIII:SS."""
    if isinstance(ref, str):
        return ref
    if _is_int(ref) and 0 <= ref <= 0xFFFF:
        return f"0x{ref:04X}"
    if (
        isinstance(ref, list | tuple)
        and len(ref) == 2
        and all(map(_is_int, ref))
        and 0 <= ref[0] <= 0xFFFF
        and 0 <= ref[1] <= 0xFF
    ):
        return f"0x{ref[0]:04X}:{ref[1]:02X}"
    return repr(ref)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:300]
