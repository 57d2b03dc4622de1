"""The emulator: truth dynamics driving both boards and the OBC clock on a CAN bus.

:class:`Emulator` is the frame source: it merges the boards' schedules (integer
nanoseconds, so rates never drift against each other), advances the truth to
each event and asks the boards for their frames. :func:`run_on_bus` is the thin
shell that sends them, paced against absolute wall-clock deadlines when a speed
is given, or as fast as possible (the virtual bus keeps the sim timestamps).
"""

from __future__ import annotations

import heapq
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from enum import Enum

import can
import numpy as np

from hil.bus import Recorder
from hil.codec import Codec
from hil.scenario import Scenario
from hil.truth import TruthPropagator, TruthWriter
from sim_bus.boards import GyroBoard, MagBoard, ObcClock, board_temperatures_degc

NS_PER_S = 1_000_000_000


class Event(Enum):
    """What happens at a scheduled instant; the value orders same-instant events."""

    TRUTH = 0
    OBC_TIME = 1
    GYRO_RATE = 2
    MAG_FIELD = 3
    GYRO_HK = 4
    MAG_HK = 5


def _period_ns(rate_hz: float) -> int:
    return round(NS_PER_S / rate_hz)


class Emulator:
    """Yields, in time order, the frames both boards and the OBC put on the bus."""

    def __init__(self, sc: Scenario, codec: Codec, *, truth_writer: TruthWriter | None = None) -> None:
        self.scenario = sc
        gyro_seed, mag_seed = np.random.SeedSequence(sc.simulation.seed).spawn(2)
        self.truth = TruthPropagator(sc)
        self.gyro = GyroBoard(sc.gyro, codec, np.random.default_rng(gyro_seed), sc.residuals)
        self.mag = MagBoard(sc.mag, codec, np.random.default_rng(mag_seed), sc.residuals)
        self.obc = ObcClock(codec)
        self.truth_writer = truth_writer
        # (period, phase) per event stream, in nanoseconds of mission time.
        self._streams = {
            Event.TRUTH: (_period_ns(sc.simulation.truth_rate_hz), 0),
            Event.OBC_TIME: (_period_ns(sc.simulation.obc_time_rate_hz), 0),
            Event.GYRO_RATE: (_period_ns(sc.gyro.rate_hz), round(sc.gyro.phase_s * NS_PER_S)),
            Event.MAG_FIELD: (_period_ns(sc.mag.rate_hz), round(sc.mag.phase_s * NS_PER_S)),
            Event.GYRO_HK: (_period_ns(sc.gyro.hk_rate_hz), round(sc.gyro.phase_s * NS_PER_S)),
            Event.MAG_HK: (_period_ns(sc.mag.hk_rate_hz), round(sc.mag.phase_s * NS_PER_S)),
        }
        if truth_writer is None:
            del self._streams[Event.TRUTH]
        self._counts = {ev: 0 for ev in self._streams}

    def _next_ns(self, ev: Event) -> int:
        period, phase = self._streams[ev]
        return phase + self._counts[ev] * period

    def frames(
        self, duration_s: float, timestamp_base_s: float = 0.0
    ) -> Iterator[tuple[float, list[can.Message]]]:
        """``(mission time, frames sent at that instant)`` up to and including ``duration_s``.

        Each frame's timestamp is ``timestamp_base_s`` + mission time, rounded to the
        microsecond that capture formats keep, so a replay sees exactly the live stamps.
        """
        end_ns = round(duration_s * NS_PER_S)
        heap = [(self._next_ns(ev), ev.value, ev) for ev in self._streams]
        heapq.heapify(heap)
        while heap and heap[0][0] <= end_ns:
            t_ns = heap[0][0]
            due = []
            while heap and heap[0][0] == t_ns:
                _, _, ev = heapq.heappop(heap)
                due.append(ev)
                self._counts[ev] += 1
                heapq.heappush(heap, (self._next_ns(ev), ev.value, ev))
            t_s = t_ns / NS_PER_S
            yield t_s, self._emit(t_s, round(timestamp_base_s + t_s, 6), due)

    def _emit(self, t_s: float, stamp_s: float, due: list[Event]) -> list[can.Message]:
        self.truth.advance_to(t_s)
        sample = self.truth.sample()
        temp_gyro, temp_mag = board_temperatures_degc(self.scenario, t_s)
        out = []
        for ev in due:
            if ev is Event.TRUTH:
                assert self.truth_writer is not None
                self.truth_writer.write(sample, temp_gyro, temp_mag, self.gyro.drift_rad_s(temp_gyro))
            elif ev is Event.OBC_TIME:
                out.append(self.obc.time_frame(stamp_s, t_s))
            elif ev is Event.GYRO_RATE:
                out.append(self.gyro.rate_frame(stamp_s, sample.omega_b_rad_s, temp_gyro))
            elif ev is Event.MAG_FIELD:
                out.append(self.mag.field_frame(stamp_s, sample.b_b_t))
            elif ev is Event.GYRO_HK:
                out.append(self.gyro.hk_frame(stamp_s, temp_gyro))
            elif ev is Event.MAG_HK:
                out.append(self.mag.hk_frame(stamp_s, temp_mag))
        return out


@dataclass
class RunSummary:
    mission_time_s: float = 0.0
    wall_time_s: float = 0.0
    sent: Counter[str] = field(default_factory=Counter)
    send_errors: int = 0
    interrupted: bool = False
    recorded: int = 0

    @property
    def frames_sent(self) -> int:
        return sum(self.sent.values())


_NAMES = {0x010: "OBC_TIME", 0x0A0: "GYRO_RATE", 0x0A1: "GYRO_HK", 0x0B0: "MAG_FIELD", 0x0B1: "MAG_HK"}


def run_on_bus(
    emulator: Emulator,
    bus: can.BusABC,
    duration_s: float,
    *,
    speed: float | None = None,
    recorder: Recorder | None = None,
    should_stop: Callable[[], bool] = lambda: False,
    on_progress: Callable[[float], None] | None = None,
    after_send: tuple[Callable[[], None], ...] = (),
) -> RunSummary:
    """Send the emulator's frames on ``bus``.

    With ``speed`` (1.0 = real time), each instant is sent at its absolute deadline
    ``start + t / speed`` on the monotonic clock, so pacing never accumulates drift;
    without it, frames go out as fast as the bus takes them. ``after_send`` hooks run
    after each instant's frames (in-process nodes drain their buses there), before the
    recorder takes what is on the bus.
    """
    summary = RunSummary()
    wall0 = time.monotonic()
    stamp_base = float(int(time.time()))  # whole seconds: stamps stay exact in µs
    for t_s, messages in emulator.frames(duration_s, stamp_base):
        if should_stop():
            summary.interrupted = True
            break
        if speed is not None:
            remaining = wall0 + t_s / speed - time.monotonic()
            if remaining > 0:
                if recorder is not None:
                    recorder.wait(remaining)
                else:
                    time.sleep(remaining)
        for msg in messages:
            try:
                bus.send(msg)
                summary.sent[_NAMES.get(msg.arbitration_id, hex(msg.arbitration_id))] += 1
            except can.CanError:
                summary.send_errors += 1
                continue
            if recorder is not None and recorder.shares_node:
                recorder.sent(msg)
        for hook in after_send:
            hook()
        if recorder is not None:
            recorder.drain()
        summary.mission_time_s = t_s
        if on_progress is not None:
            on_progress(t_s)
    summary.wall_time_s = time.monotonic() - wall0
    if recorder is not None:
        summary.recorded = recorder.count
    return summary
