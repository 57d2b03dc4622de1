"""A bus profile: which messages of which database (or CANopen node) carry the readings.

A profile is a small TOML file (docs/bus-profiles.md): the database beside it (any format
cantools loads) or a CANopen node's EDS/DCF, and for the gyro, the magnetometer, their
temperatures, the clock and the estimates the message, the signals in order, their unit and
the board axes. :func:`load_profile` checks every name against the database before any frame
is read and compiles the profile into a :class:`~hil.icd.codec.Codec`; the ICD itself is
``profiles/icd.toml``, the default.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cantools

from hil.config.schema import read_toml
from hil.errors import ProfileError, ScenarioError
from hil.icd.codec import Codec
from hil.icd.layouts import (
    CRC_KINDS,
    IDENTITY,
    CrcLayout,
    MessageLayout,
    PartLayout,
    SignalLayout,
    bits_of,
    limited_raw_range,
    raw_range,
)
from hil.icd.profile_values import ProfileValues
from hil.icd.records import Kind
from hil.icd.tables import MAX_PARTS, overlapping
from hil.resources import DEFAULT_PROFILE

MAX_SIGNAL_BITS = 52  # a float64 holds every integer up to 2**53 exactly
CANOPEN_EPOCH = datetime(1984, 1, 1, tzinfo=UTC)  # CiA 301 TIME_OF_DAY counts days from here

TOP_KEYS = {"database", "canopen", "gyro", "mag", "clock", "integrity", "estimate"}
# A database profile names messages and signals, a CANopen one objects of the EDS.
READING_KEYS = {"unit", "axes", "scale", "temperature"}
DATABASE_READING, CANOPEN_READING = {"message", "signals"}, {"objects"}
SCALAR_KEYS = {"unit", "scale", "status"}
DATABASE_SCALAR, CANOPEN_SCALAR = {"message", "signal"}, {"object"}
INTEGRITY_KEYS = {"counter", "crc", "crc_kind", "crc_covers"}
ESTIMATE_KEYS = {"quat": {"message", "signals"}, "rate": {"message", "signals", "unit"},
                 "status": {"message", "sigma_att", "sigma_rate", "mode", "flags", "sigma_att_unit", "sigma_rate_unit"}}  # fmt: skip
CANOPEN_KEYS = {"eds", "node_id", "time"}


@dataclass(frozen=True)
class BusProfile:
    """A loaded profile: its codec and the notes its load made (said once to the user)."""

    path: Path
    codec: Codec
    notes: tuple[str, ...] = ()
    canopen_node_id: int | None = None
    canopen_eds: Path | None = None  # the node's EDS or DCF, for the emulator's NMT side

    @property
    def name(self) -> str:
        return self.path.stem

    @property
    def publishes(self) -> bool:
        """Whether the profile has messages for the estimates."""
        from hil.icd.records import AttQuat

        return self.codec.carries(AttQuat)


def load_profile(path: str | Path | None = None, epoch_utc: str = "") -> BusProfile:
    """Load and compile a profile (default: the ICD's). ``epoch_utc``: the filter's or the
    scenario's epoch, which a CANopen TIME clock (UTC) needs to become mission time."""
    path = Path(DEFAULT_PROFILE if path is None else path)
    doc = _read(path)
    return _Builder(path, doc, epoch_utc).build()


@functools.cache
def _icd() -> BusProfile:
    return load_profile()


def icd_codec() -> Codec:
    """A codec of the ICD's own profile (loaded once; each call a fresh codec, since a codec
    keeps the values riding along in shared messages)."""
    return Codec(_icd().codec.messages, "icd", _icd().codec.db)


def _read(path: Path) -> dict[str, Any]:
    try:
        return read_toml(path, "bus profile")
    except ScenarioError as exc:  # the same bounded read as a filter file's, said of a profile
        raise ProfileError(str(exc)) from None


class _Builder(ProfileValues):
    """The checks and the compile of one profile; every error names the file, key and value."""

    def __init__(self, path: Path, doc: dict[str, Any], epoch_utc: str) -> None:
        self.path, self.doc, self.epoch_utc = path, doc, epoch_utc
        self.notes: list[str] = []
        self.parts: dict[str, list[PartLayout]] = {}  # message name → its parts
        self.frames: dict[str, dict[str, Any]] = {}  # message name → frame_id, extended, dlc, cycle
        self.db: Any = None
        self.od: Any = None
        self.node_id: int | None = None
        self.eds: Path | None = None

    # -- the whole

    def build(self) -> BusProfile:
        self._keys(self.doc, TOP_KEYS, "")
        if ("database" in self.doc) == ("canopen" in self.doc):
            raise ProfileError(f'{self.path}: expected either database = "FILE" or a [canopen] table')
        if "database" in self.doc:
            self._load_database(self._str(self.doc, "database", "database"))
        else:
            self._load_canopen(self._table(self.doc, "canopen", "canopen"))
        self._reading("gyro", Kind.GYRO_RATE, "rate", Kind.GYRO_HK)
        self._reading("mag", Kind.MAG_FIELD, "field", Kind.MAG_HK)
        if "clock" in self.doc:
            self._clock(self._table(self.doc, "clock", "clock"))
        self._estimates(self._table(self.doc, "estimate", "estimate") if "estimate" in self.doc else {})
        messages = self._messages(
            self._table(self.doc, "integrity", "integrity") if "integrity" in self.doc else {}
        )
        codec = Codec(messages, self.path.stem, self.db)
        return BusProfile(self.path, codec, tuple(self.notes), self.node_id, self.eds)

    # -- sources

    def _load_database(self, name: str) -> None:
        where = self.path.parent / name
        try:
            self.db = cantools.database.load_file(str(where), strict=True)
        except FileNotFoundError:
            raise self.fail("database", f"{name!r}: no such file beside the profile") from None
        except Exception as exc:  # cantools raises many parse error types, some its own
            raise self.fail("database", f"{name!r}: cannot load it ({_one_line(exc)})") from None
        if not isinstance(self.db, cantools.database.can.Database):
            raise self.fail("database", f"{name!r}: not a CAN database")

    def _load_canopen(self, table: dict[str, Any]) -> None:
        from hil.icd import canopen_layouts as co

        self._keys(table, CANOPEN_KEYS, "canopen")
        eds = self.path.parent / self._str(table, "eds", "canopen.eds")
        node_id = table.get("node_id")
        if not isinstance(node_id, int) or isinstance(node_id, bool) or not 1 <= node_id <= 127:
            raise self.fail("canopen.node_id", f"{node_id!r}: expected a node id 1..127")
        self.node_id = node_id
        self.eds = eds
        self.od = co.load_od(eds, node_id, f"{self.path}: canopen.eds")
        if table.get("time", False) is True:
            self._canopen_time()
        elif table.get("time", False) is not False:
            raise self.fail("canopen.time", f"{table['time']!r}: expected true or false")

    # -- readings

    def _reading(self, name: str, kind: int, quantity: str, hk_kind: int) -> PartLayout:
        table = self._table(self.doc, name, name)
        self._keys(table, READING_KEYS | (CANOPEN_READING if self.od is not None else DATABASE_READING), name)
        factor = self._unit(table, name, quantity)
        extra = self._number(table, "scale", f"{name}.scale", 1.0)
        axes = self._axes(table.get("axes", IDENTITY), f"{name}.axes")
        if self.od is not None:
            refs = table.get("objects")
            if not isinstance(refs, list) or len(refs) != 3:
                raise self.fail(f"{name}.objects", f"{refs!r}: expected three objects (x, y, z)")
            msg, sigs = self._objects(refs, f"{name}.objects")
        else:
            msg = self._str(table, "message", f"{name}.message")
            self._message(msg, f"{name}.message")
            names = table.get("signals")
            if not isinstance(names, list) or len(names) != 3 or not all(isinstance(s, str) for s in names):
                raise self.fail(f"{name}.signals", f"{names!r}: expected three signal names (x, y, z)")
            sigs = [self._signal(msg, s, f"{name}.signals") for s in names]
        sigs = [_with_unit(s, factor[0] * extra, factor[1]) for s in sigs]
        part = PartLayout(kind, tuple(sigs), axes)
        self._add(msg, part, f"{name}.message")
        if "temperature" in table:
            self._scalar(
                self._table(table, "temperature", f"{name}.temperature"),
                f"{name}.temperature",
                hk_kind,
                "temperature",
            )
        return part

    def _scalar(self, table: dict[str, Any], key: str, kind: int, quantity: str) -> None:
        allowed = SCALAR_KEYS | (CANOPEN_SCALAR if self.od is not None else DATABASE_SCALAR)
        if quantity == "time":  # a clock has no status bits, and may be offset
            allowed = (allowed - {"status"}) | {"offset_s"}
        self._keys(table, allowed, key)
        factor = self._unit(table, key, quantity)
        extra = self._number(table, "scale", f"{key}.scale", 1.0)
        offset = self._number(table, "offset_s", f"{key}.offset_s", 0.0) if quantity == "time" else 0.0
        if self.od is not None:
            msg, (sig,) = self._objects([table.get("object")], f"{key}.object")
            status = []
            if "status" in table:
                smsg, (st,) = self._objects([table["status"]], f"{key}.status")
                if smsg != msg:
                    raise self.fail(
                        f"{key}.status", f"{table['status']!r}: not in the same TPDO as the temperature"
                    )
                status = [st]
        else:
            msg = self._str(table, "message", f"{key}.message")
            self._message(msg, f"{key}.message")
            sig = self._signal(msg, self._str(table, "signal", f"{key}.signal"), f"{key}.signal")
            status = (
                [self._signal(msg, self._str(table, "status", f"{key}.status"), f"{key}.status")]
                if "status" in table
                else []
            )
        sigs = (_with_unit(sig, factor[0] * extra, factor[1] + offset), *status)
        self._add(msg, PartLayout(kind, sigs), f"{key}.message")

    def _clock(self, table: dict[str, Any]) -> None:
        if self.od is not None:
            raise self.fail(
                "clock", "a CANopen profile takes its clock from the TIME object ([canopen] time = true)"
            )
        self._scalar(table, "clock", Kind.OBC_TIME, "time")

    def _canopen_time(self) -> None:
        from hil.icd import canopen_layouts as co

        if not self.epoch_utc:
            raise self.fail(
                "canopen.time", "the TIME object is UTC: the filter (or scenario) needs an epoch_utc"
            )
        from hil.physics.epoch import parse_epoch_utc

        try:
            epoch = parse_epoch_utc(self.epoch_utc)
        except ValueError as exc:
            raise self.fail("canopen.time", str(exc)) from None
        cob_id, dlc, ms, days = co.time_signals()
        since_1984_s = (epoch - CANOPEN_EPOCH).total_seconds()
        # mission time = days · 86400 + ms / 1000 − (epoch − 1984-01-01): days first (coarser)
        day = _with_unit(days, 86400.0, -since_1984_s)
        milli = _with_unit(ms, 1e-3, 0.0)
        self.frames["TIME"] = {"frame_id": cob_id, "extended": False, "dlc": dlc, "cycle": None}
        self.parts.setdefault("TIME", []).append(PartLayout(Kind.OBC_TIME, (day, milli), combine="sum"))

    def _estimates(self, table: dict[str, Any]) -> None:
        self._keys(table, set(ESTIMATE_KEYS), "estimate")
        for what, kind in (("quat", Kind.ATT_QUAT), ("rate", Kind.ATT_RATE), ("status", Kind.ATT_STATUS)):
            if what not in table:
                continue
            key = f"estimate.{what}"
            sub = self._table(table, what, key)
            self._keys(sub, ESTIMATE_KEYS[what], key)
            if self.db is None:
                raise self.fail(key, "estimates go into database messages; a CANopen profile has none")
            msg = self._str(sub, "message", f"{key}.message")
            self._message(msg, f"{key}.message")
            if what == "status":
                units = [
                    self._unit(sub, key, "angle", "sigma_att_unit", "deg"),
                    self._unit(sub, key, "rate", "sigma_rate_unit", "rad/s"),
                ]
                names = [
                    self._str(sub, s, f"{key}.{s}") for s in ("sigma_att", "sigma_rate", "mode", "flags")
                ]
                sigs = [
                    self._signal(msg, n, f"{key}.{s}")
                    for n, s in zip(names, ("sigma_att", "sigma_rate", "mode", "flags"), strict=True)
                ]
                # the unit turns the signal into deg and rad/s
                sigs = [_with_unit(sig, *u) for sig, u in zip(sigs[:2], units, strict=True)] + sigs[2:]
            else:
                names = sub.get("signals")
                if (
                    not isinstance(names, list)
                    or len(names) != 3
                    or not all(isinstance(s, str) for s in names)
                ):
                    raise self.fail(f"{key}.signals", f"{names!r}: expected three signal names (x, y, z)")
                factor = self._unit(sub, key, "rate") if what == "rate" else (1.0, 0.0)
                sigs = [_with_unit(self._signal(msg, n, f"{key}.signals"), *factor) for n in names]
            self._add(msg, PartLayout(kind, tuple(sigs)), f"{key}.message")

    # -- messages

    def _messages(self, integrity: dict[str, Any]) -> list[MessageLayout]:
        if integrity and self.db is None:
            raise self.fail("integrity", "a CANopen node's TPDOs carry no counter or CRC signals to name")
        for name in integrity:
            if name not in self.parts:
                raise self.fail(
                    f"integrity.{name}", "names a message that carries none of the profile's readings"
                )
        out = []
        for name, parts in self.parts.items():
            frame = self.frames[name]
            counter = crc = None
            if name in integrity:
                key = f"integrity.{name}"
                sub = self._table(integrity, name, key)
                self._keys(sub, INTEGRITY_KEYS, key)
                if "counter" in sub:
                    counter = self._signal(
                        name, self._str(sub, "counter", f"{key}.counter"), f"{key}.counter", raw=True
                    )
                    if counter.signed or counter.length < 2:
                        raise self.fail(
                            f"{key}.counter",
                            f"{counter.name!r}: expected an unsigned counter of 2 bits or more",
                        )
                if "crc" in sub:
                    crc = self._crc(name, sub, key)
                elif "crc_kind" in sub or "crc_covers" in sub:
                    raise self.fail(key, 'crc_kind and crc_covers need crc = "SIGNAL"')
            lay = MessageLayout(
                frame["frame_id"],
                name,
                frame["dlc"],
                tuple(parts),
                frame["extended"],
                counter,
                crc,
                frame["cycle"],
            )
            self._check_bits(lay)
            out.append(lay)
        return out

    def _crc(self, msg: str, sub: dict[str, Any], key: str) -> CrcLayout:
        sig = self._signal(msg, self._str(sub, "crc", f"{key}.crc"), f"{key}.crc", raw=True)
        kind = sub.get("crc_kind", "crc8-sae-j1850")
        if kind not in CRC_KINDS:
            raise self.fail(f"{key}.crc_kind", f"{kind!r}: expected one of {', '.join(CRC_KINDS)}")
        width = 16 if kind.startswith("crc16") else 8
        lay = CrcLayout(sig, kind, covers_id=sub.get("crc_covers", "data") == "identifier+data")
        if sub.get("crc_covers", "data") not in ("data", "identifier+data"):
            raise self.fail(
                f"{key}.crc_covers", f'{sub["crc_covers"]!r}: expected "data" or "identifier+data"'
            )
        if (
            sig.length != width
            or sig.signed
            or min(bits_of(sig)) % 8
            or (sig.big_endian and width == 8 and sig.start_bit % 8 != 7)
        ):
            raise self.fail(
                f"{key}.crc",
                f"{sig.name!r}: expected an unsigned {width}-bit signal of whole bytes for {kind}",
            )
        return lay

    def _check_bits(self, lay: MessageLayout) -> None:
        sigs = [*lay.signals, *([lay.counter] if lay.counter else []), *([lay.crc.signal] if lay.crc else [])]
        for sig in sigs:
            if max(bits_of(sig)) >= 8 * lay.dlc or min(bits_of(sig)) < 0:
                raise self.fail(lay.name, f"signal {sig.name} lies outside the message's {lay.dlc} bytes")
        both = overlapping(sigs)
        if both is not None:
            raise self.fail(lay.name, f"signals {both[0]} and {both[1]} share bits")

    def _add(self, msg: str, part: PartLayout, key: str) -> None:
        parts = self.parts.setdefault(msg, [])
        if any(p.kind == part.kind for p in parts):
            raise self.fail(key, f"{msg!r} already carries that reading")
        if len(parts) == MAX_PARTS:
            raise self.fail(key, f"{msg!r}: at most {MAX_PARTS} readings per message")
        parts.append(part)

    # -- database lookups

    def _message(self, name: str, key: str) -> Any:
        try:
            msg = self.db.get_message_by_name(name)
        except KeyError:
            raise self.fail(key, f"{name!r} is not a message of {self.doc['database']}") from None
        if name not in self.frames:
            self.frames[name] = {
                "frame_id": msg.frame_id, "extended": bool(msg.is_extended_frame), "dlc": int(msg.length),
                "cycle": msg.cycle_time,
            }  # fmt: skip
            if msg.length > 8:
                raise self.fail(key, f"{name!r} is {msg.length} bytes long: CAN FD frames are not supported")
        return msg

    def _signal(self, msg_name: str, sig_name: str, key: str, *, raw: bool = False) -> SignalLayout:
        msg = self._message(msg_name, key)
        try:
            sig = msg.get_signal_by_name(sig_name)
        except KeyError:
            raise self.fail(key, f"{sig_name!r} is not a signal of {msg_name}") from None
        if sig.length > MAX_SIGNAL_BITS:
            raise self.fail(key, f"{sig_name!r} has {sig.length} bits; at most {MAX_SIGNAL_BITS} are exact")
        if getattr(sig, "is_float", False):
            raise self.fail(key, f"{sig_name!r} is a float signal; integer signals only")
        if getattr(sig, "multiplexer_ids", None):
            raise self.fail(key, f"{sig_name!r} is multiplexed; not supported")
        scale, offset = float(sig.conversion.scale), float(sig.conversion.offset)
        lo, hi = limited_raw_range(sig.length, sig.is_signed, scale, offset, sig.minimum, sig.maximum)
        if lo > hi or (raw and (scale, offset) != (1.0, 0.0)):
            if lo > hi:
                raise self.fail(key, f"{sig_name!r} has an empty raw range")
            raise self.fail(
                key,
                f"{sig_name!r}: a counter or CRC is a raw signal, this one has scale {scale}, offset {offset}",
            )
        # The database's range must fit the bits (within a step), else the signal is too short.
        ends = sorted(r * scale + offset for r in raw_range(sig.length, sig.is_signed))
        for bound in (sig.minimum, sig.maximum):
            if bound is not None and not ends[0] - abs(scale) <= bound <= ends[1] + abs(scale):
                raise self.fail(
                    key, f"{sig_name!r}: {sig.length} bits at {scale} cannot reach its range's end {bound}"
                )
        return SignalLayout(
            sig.name,
            sig.start,
            sig.length,
            sig.is_signed,
            scale,
            offset,
            lo,
            hi,
            sig.byte_order == "big_endian",
        )

    def _objects(self, refs: list[Any], key: str) -> tuple[str, list[SignalLayout]]:
        from hil.icd import canopen_layouts as co

        found = [co.object_signal(self.od, self.eds, self.node_id, ref, key) for ref in refs]
        cobs = {f.cob_id for f in found}
        if len(cobs) != 1:
            raise self.fail(
                key,
                f"{refs!r}: expected objects of one TPDO, they are in {', '.join(sorted({f.pdo_name for f in found}))}",
            )
        first = found[0]
        if first.pdo_name not in self.frames:
            self.frames[first.pdo_name] = {
                "frame_id": first.cob_id,
                "extended": False,
                "dlc": first.dlc,
                "cycle": None,
            }
        return first.pdo_name, [f.signal for f in found]


def _with_unit(sig: SignalLayout, scale: float, offset: float) -> SignalLayout:
    return replace(sig, unit_scale=scale, unit_offset=offset)


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())[:300]
