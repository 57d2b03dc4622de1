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

from hil.config.scenario import Scenario
from hil.icd.codec import Codec
from hil.io.bus import Recorder
from hil.io.truth_file import TruthWriter
from hil.io.waiting import wait_until
from hil.physics.dynamics import TRUTH_SLICES
from hil.physics.truth import TruthPropagator
from sim_bus.boards import GyroBoard, MagBoard, ObcClock, board_temperatures_degc
from sim_bus.faults import FaultInjector, temperature_offsets_degc
from sim_bus.residuals import RandomWalk

NS_PER_S = 1_000_000_000
CHUNK_INSTANTS = 256  # instants made together (~13 s of mission time at the seed scenario's rates)
# Paced, a chunk is made while the bus waits: small enough that making one never holds
# the next instant past its deadline, even on a machine 50× slower than this one.
PACED_CHUNK_INSTANTS = 8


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
        # Children 0 and 1 are the boards' noise whatever the count spawned: the walks' streams
        # (2, 3) leave the captures without walks as they were.
        gyro_seed, mag_seed, gyro_walk_seed, mag_walk_seed = np.random.SeedSequence(sc.simulation.seed).spawn(
            4
        )
        self.truth = TruthPropagator(sc)
        res = sc.residuals
        self.gyro = GyroBoard(sc.gyro, codec, np.random.default_rng(gyro_seed), res)
        self.mag = MagBoard(sc.mag, codec, np.random.default_rng(mag_seed), res)
        self.gyro_bias = RandomWalk(
            res.gyro_bias_rad_s, res.gyro_bias_rw_rad_s_sqrt_s, np.random.default_rng(gyro_walk_seed)
        )
        self.mag_offset = RandomWalk(
            res.mag_offset_ut, res.mag_offset_rw_ut_sqrt_s, np.random.default_rng(mag_walk_seed)
        )
        self.obc = ObcClock(codec)
        self.codec = codec
        self.truth_writer = truth_writer
        self.faults = FaultInjector(sc.faults, codec, sc.simulation.seed) if sc.faults else None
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
        self, duration_s: float, timestamp_base_s: float = 0.0, chunk_instants: int = CHUNK_INSTANTS
    ) -> Iterator[tuple[float, list[can.Message]]]:
        """``(mission time, frames sent at that instant)`` up to and including ``duration_s``.

        Each frame's timestamp is ``timestamp_base_s`` + mission time, rounded to the
        microsecond that capture formats keep, so a replay sees exactly the live stamps.
        The frames are made ``chunk_instants`` instants at a time (one compiled truth call and
        one block per board), and handed out instant by instant; a truth row is written
        when its instant is handed out, so a run cut short has no truth beyond its frames.
        """
        end_ns = round(duration_s * NS_PER_S)
        heap = [(self._next_ns(ev), ev.value, ev) for ev in self._streams]
        heapq.heapify(heap)
        while heap and heap[0][0] <= end_ns:
            chunk: list[tuple[float, list[Event]]] = []
            while heap and heap[0][0] <= end_ns and len(chunk) < chunk_instants:
                t_ns = heap[0][0]
                due = []
                while heap and heap[0][0] == t_ns:
                    _, _, ev = heapq.heappop(heap)
                    due.append(ev)
                    self._counts[ev] += 1
                    heapq.heappush(heap, (self._next_ns(ev), ev.value, ev))
                chunk.append((t_ns / NS_PER_S, due))
            yield from self._emit(chunk, timestamp_base_s)

    def _emit(
        self, chunk: list[tuple[float, list[Event]]], timestamp_base_s: float
    ) -> Iterator[tuple[float, list[can.Message]]]:
        times = np.array([t for t, _ in chunk])
        stamps = np.array([round(timestamp_base_s + t, 6) for t, _ in chunk])
        states, b_eci, b_b = self.truth.advance_through(times)
        temps = np.array([board_temperatures_degc(self.scenario, t) for t, _ in chunk]).reshape(-1, 2)
        if self.scenario.faults:  # a temperature excursion is physics: the true drift follows it
            temps += np.array([temperature_offsets_degc(self.scenario.faults, t) for t, _ in chunk]).reshape(
                -1, 2
            )
        # Each source's events in time order, and where each frame goes: (instant, event order).
        where: dict[Event, list[int]] = {ev: [] for ev in Event}
        for i, (_, due) in enumerate(chunk):
            for ev in due:
                where[ev].append(i)
        placed: list[tuple[int, int, can.Message]] = []

        def place(events: tuple[Event, ...], msgs: list[can.Message | None]) -> None:
            order = sorted((i, ev.value) for ev in events for i in where[ev])
            placed.extend((i, v, m) for (i, v), m in zip(order, msgs, strict=True) if m is not None)

        obc = np.array(where[Event.OBC_TIME], dtype=int)
        place((Event.OBC_TIME,), self.obc.frames(stamps[obc], times[obc]))
        residuals = (self.gyro_bias.at(times), self.mag_offset.at(times))
        boards = [
            (
                self.gyro,
                Event.GYRO_RATE,
                Event.GYRO_HK,
                states[:, TRUTH_SLICES.omega_b_rad_s],
                0,
                self.gyro_bias,
            ),
            (self.mag, Event.MAG_FIELD, Event.MAG_HK, b_b, 1, self.mag_offset),
        ]
        # A board whose housekeeping rides in the other's frames (a profile's message of two)
        # goes first, so that those frames carry this chunk's values (each board has its own rng).
        boards.sort(key=lambda b: not self.codec.rides(b[0].hk_type))
        for board, reading, hk, truth, column, walk in boards:
            events = sorted((i, ev.value) for ev in (reading, hk) for i in where[ev])
            idx = np.array([i for i, _ in events], dtype=int)
            is_hk = np.array([v == hk.value for _, v in events], dtype=bool)
            # The constant part is in the board's own calibration; the walk adds what it moved.
            moved = residuals[column][idx] - walk.b0 if walk.moving else None
            place((reading, hk), board.frames(stamps[idx], is_hk, truth[idx], temps[idx, column], moved))
        placed.sort(key=lambda p: (p[0], p[1]))
        truth_rows = set(where[Event.TRUTH])
        drift = self.gyro.drift_rad_s(temps[:, 0]) if truth_rows else None
        k = 0
        for i, (t_s, _) in enumerate(chunk):
            if i in truth_rows:
                assert self.truth_writer is not None and drift is not None
                x, s = states[i], TRUTH_SLICES
                row = (
                    [t_s],
                    x[s.q_orb2b],
                    x[s.omega_b_rad_s],
                    x[s.r_eci_m],
                    x[s.v_eci_m_s],
                    b_eci[i],
                    b_b[i],
                )
                self.truth_writer.write_row(
                    np.concatenate(
                        (
                            *row,
                            temps[i],
                            drift[i] + residuals[0][i] - self.gyro_bias.b0,
                            residuals[0][i],
                            residuals[1][i],
                        )
                    )
                )  # TRUTH_COLUMNS' order
            msgs = []
            while k < len(placed) and placed[k][0] == i:
                msgs.append(placed[k][2])
                k += 1
            yield t_s, (msgs if self.faults is None else self.faults.apply(t_s, msgs))


@dataclass
class RunSummary:
    mission_time_s: float = 0.0
    wall_time_s: float = 0.0
    sent: Counter[str] = field(default_factory=Counter)
    withheld: Counter[str] = field(default_factory=Counter)  # frames ``may_send`` kept off the bus
    send_errors: int = 0
    stalls: int = 0  # times pacing fell more than MAX_LAG_S behind and resumed from there
    stalled_s: float = 0.0  # wall time those stalls took
    interrupted: bool = False
    recorded: int = 0
    record_errors: int = 0  # the recorder's bus errored or was down while it read

    @property
    def frames_sent(self) -> int:
        return sum(self.sent.values())


# Behind its deadline by more than this, a paced run resumes from where it is instead of
# sending the missed instants in a burst: real boards never burst, and a burst of OBC_TIME
# frames a few ms apart tells the estimator's clock fit that mission time runs 40× fast.
MAX_LAG_S = 0.25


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
    on_sent: Callable[[can.Message], None] | None = None,
    may_send: Callable[[can.Message], bool] | None = None,
) -> RunSummary:
    """Send the emulator's frames on ``bus``.

    With ``speed`` (1.0 = real time), each instant is sent at its absolute deadline
    ``start + t / speed`` on the monotonic clock, so pacing never accumulates drift; the
    clock starts when the first instant is ready, and a stall of more than
    :data:`MAX_LAG_S` (a slow machine, a paused process) moves the start instead of
    bursting (counted in ``stalls``); without it, frames go out as fast as the bus takes them. ``after_send`` hooks run
    after each instant's frames (in-process nodes drain their buses there), before the
    recorder takes what is on the bus; ``on_sent`` sees each frame sent. ``may_send`` sees
    each frame before it is sent: the frames it refuses are not sent (counted in ``withheld``;
    a CANopen node that is not OPERATIONAL sends no TPDO).
    """
    summary = RunSummary()
    started = time.monotonic()
    wall0: float | None = None  # the wall time of mission time 0 when paced
    stamp_base = float(int(time.time()))  # whole seconds: stamps stay exact in µs
    chunk = CHUNK_INSTANTS if speed is None else PACED_CHUNK_INSTANTS
    for t_s, messages in emulator.frames(duration_s, stamp_base, chunk):
        if should_stop():
            summary.interrupted = True
            break
        if speed is not None:
            now = time.monotonic()
            if wall0 is None:
                wall0 = now - t_s / speed
            remaining = wall0 + t_s / speed - now
            if remaining < -MAX_LAG_S:
                wall0 -= remaining
                summary.stalls += 1
                summary.stalled_s -= remaining
            elif remaining > 0 and wait_until(
                now + remaining, should_stop, recorder.wait if recorder else time.sleep
            ):
                summary.interrupted = True
                break
        for msg in messages:
            if may_send is not None and not may_send(msg):
                summary.withheld[emulator.codec.frame_name(msg.arbitration_id)] += 1
                continue
            try:
                bus.send(msg)
                summary.sent[emulator.codec.frame_name(msg.arbitration_id)] += 1
            except can.CanError:
                summary.send_errors += 1
                continue
            if on_sent is not None:
                on_sent(msg)
        for hook in after_send:
            hook()
        if recorder is not None:
            recorder.drain()
        summary.mission_time_s = t_s
        if on_progress is not None:
            on_progress(t_s)
    summary.wall_time_s = time.monotonic() - started
    if recorder is not None:
        summary.recorded = recorder.count
        summary.record_errors = recorder.receive_errors
    return summary
