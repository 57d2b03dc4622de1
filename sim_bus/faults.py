"""The fault injector: the scenario's ``[[faults]]`` (hil.config.faults) done to the boards'
frames on their way to the bus, and ``bus_off`` windows done to a SocketCAN link."""

from __future__ import annotations

import subprocess
from collections import Counter
from types import TracebackType

import can
import numpy as np

from hil.config.faults import Fault
from hil.errors import BusError, ScenarioError
from hil.icd.codec import Codec
from hil.icd.crc import e2e_crc
from hil.icd.records import FRAME_DLC, SEQ_BYTE, GyroRate, MagField


def temperature_offsets_degc(faults: tuple[Fault, ...], t_s: float) -> tuple[float, float]:
    """The (gyro, magnetometer) board temperature excursions at ``t_s``."""
    gyro = mag = 0.0
    for f in faults:
        if f.kind == "temperature" and f.active(t_s):
            gyro += f.magnitude if f.sensor in ("gyro", "both") else 0.0
            mag += f.magnitude if f.sensor in ("mag", "both") else 0.0
    return gyro, mag


class FaultInjector:
    """Applies a scenario's faults to each instant's frames; ``counts`` says what it did."""

    def __init__(self, faults: tuple[Fault, ...], codec: Codec, seed: int) -> None:
        self.faults = tuple(f for f in faults if f.kind not in ("temperature", "bus_off"))
        self.codec = codec
        self.rng = np.random.default_rng([seed, 0xFA17])  # its own stream: the readings stay as without
        self.counts: Counter[str] = Counter()
        self._stuck: dict[tuple[int, int], tuple[float, ...]] = {}  # (fault, id) → the values it froze at
        self._held: list[tuple[float, int, float, can.Message]] = []  # late: (release, order, made at, frame)
        self._order = 0
        self.garbage_sent: set[tuple[int, float]] = set()  # (identifier, stamp) of each garbage frame

    def apply(self, t_s: float, msgs: list[can.Message]) -> list[can.Message]:
        out: list[can.Message] = []
        for msg in msgs:
            out += self._one(t_s, msg)
        due = [h for h in self._held if h[0] <= t_s]
        if due:
            self._held = [h for h in self._held if h[0] > t_s]
            for _, _, made_s, msg in sorted(due, key=lambda h: h[:2]):
                msg.timestamp += t_s - made_s  # sent now, with this instant's stamp
                out.append(msg)
        return out

    def _one(self, t_s: float, msg: can.Message) -> list[can.Message]:
        for k, f in enumerate(self.faults):
            if not f.active(t_s):
                self._stuck.pop((k, msg.arbitration_id), None)
                continue
            readings_only = f.kind in ("stuck", "spike", "garbage")
            if not f.hits(self.codec.frame_name(msg.arbitration_id), readings_only):
                continue
            if f.kind == "silent":
                self.counts["silent"] += 1
                return []
            if f.kind == "stuck":
                msg = self._with_values(
                    msg, self._stuck.setdefault((k, msg.arbitration_id), self._values(msg))
                )
                self.counts["stuck"] += 1
                continue
            if self.rng.random() >= f.probability:
                continue
            self.counts[f.kind] += 1
            if f.kind == "loss":
                return []
            if f.kind == "spike":
                msg = self._with_values(msg, tuple(v + f.magnitude for v in self._values(msg)))
            elif f.kind == "bitflip":
                bit = int(self.rng.integers(0, 8 * msg.dlc))
                data = bytearray(msg.data)
                data[bit // 8] ^= 1 << (bit % 8)
                msg = _copy(msg, data=data)
            elif f.kind == "garbage":
                payload = bytearray(self.rng.integers(0, 256, SEQ_BYTE, dtype=np.uint8).tobytes())
                payload += msg.data[SEQ_BYTE : SEQ_BYTE + 1]
                msg = _copy(msg, data=payload + bytes([e2e_crc(msg.arbitration_id, payload)]))
                self.garbage_sent.add((msg.arbitration_id, msg.timestamp))
            elif f.kind == "wrong_dlc":
                dlc = int(self.rng.integers(0, FRAME_DLC))
                msg = _copy(msg, data=bytes(msg.data[:dlc]))
            elif f.kind == "duplicate":
                return [msg, _copy(msg)]
            elif f.kind == "late":
                self._order += 1
                self._held.append((t_s + abs(f.magnitude), self._order, t_s, _copy(msg)))
                return []
        return [msg]

    def _record(self, msg: can.Message) -> GyroRate | MagField:
        rec = self.codec.decode(msg.arbitration_id, msg.data, msg.timestamp)
        assert isinstance(rec, GyroRate | MagField), rec  # the boards' own frames decode
        return rec

    def _values(self, msg: can.Message) -> tuple[float, ...]:
        return tuple(self._record(msg).values())

    def _with_values(self, msg: can.Message, values: tuple[float, ...]) -> can.Message:
        """The frame re-encoded with other values: its SEQ, a valid CRC, saturated at the range."""
        rec = self._record(msg)
        new, _ = self.codec.to_message(type(rec).from_values(msg.timestamp, rec.seq, list(values)))
        return _copy(msg, data=new.data)


def _copy(msg: can.Message, data: bytes | bytearray | None = None) -> can.Message:
    return can.Message(
        timestamp=msg.timestamp,
        arbitration_id=msg.arbitration_id,
        is_extended_id=False,
        data=bytes(msg.data if data is None else data),
    )


class BusOff:
    """``bus_off`` faults on SocketCAN: the interface taken down at each window's start and
    brought up at its end (``ip link``, as root), which is what the nodes on the bus see of
    a controller that went bus-off and restarts. ``at(t_s)`` is called with mission time.
    A context manager: the link is restored (:meth:`restore`) on exit."""

    def __init__(self, faults: tuple[Fault, ...], config: dict) -> None:
        self.windows = [(f.start_s, f.end_s) for f in faults if f.kind == "bus_off"]
        self.channel = str(config.get("channel"))
        if self.windows and config.get("interface") != "socketcan":
            raise ScenarioError(
                "a bus_off fault needs a SocketCAN interface (-i socketcan): it takes the link down"
            )
        self.down = False

    def at(self, t_s: float) -> None:
        want_down = any(a <= t_s < b for a, b in self.windows)
        if want_down != self.down:
            self._set_link("down" if want_down else "up")
            self.down = want_down

    def restore(self) -> None:
        """The link up again if a window left it down: the run ended (its duration, Ctrl-C,
        an error) inside a window, or the window had no end."""
        if self.down:
            self.down = False
            self._set_link("up")

    def __enter__(self) -> BusOff:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.restore()

    def _set_link(self, state: str) -> None:
        cmd = ["ip", "link", "set", self.channel, state]
        try:
            done = subprocess.run(cmd, capture_output=True, text=True)
        except OSError as exc:
            raise BusError(f"bus_off fault: {cmd[0]}: {exc.strerror}") from None
        if done.returncode != 0:
            said = done.stderr.strip().splitlines()[-1:] or [f"exit status {done.returncode}"]
            raise BusError(f"bus_off fault: `{' '.join(cmd)}` failed: {said[0]} (it needs root)")
