"""Mission time from the OBC clock, compiled: OBC_TIME frames fitted to the bus stamps
(offset and rate, least squares over a window), outliers held, jumps and restarts told
apart; or, on a bench without an OBC, the bus stamps themselves (ICD, Time). The fit lives
in one flat array (estimator.layout.CLOCK) that estimator.engine's loop reads.
"""

from __future__ import annotations

import numpy as np

from estimator.layout import (
    CLOCK,
    CLOCK_HEADER,
    CLOCK_SOURCES,
    SETTINGS,
)
from hil.config.filter import CLOCK_MODES
from hil.jit import inline, jit

CLOCK_JUMP_S = 0.1  # an OBC_TIME this far off the fit is an outlier, or a jump if the next is too
CLOCK_RATE_RANGE = (1e-3, 1e4)  # mission seconds per bus second that can be real
CLOCK_HOLDS = 3  # after this many held in a row, the fit is what is wrong
CLOCK_LIMIT_S = 1e12  # a stamp or mission time beyond this (MISSION_TIME's uint48 µs end at 2.8e8 s) is none
CLOCK_OK, CLOCK_JUMPED, CLOCK_HELD, CLOCK_BACK = 0, 1, 2, 3
# [service] clock and CLOCK.source, as indices in CLOCK_MODES and CLOCK_SOURCES
MODE_AUTO, MODE_OBC, MODE_BUS = (CLOCK_MODES.index(m) for m in ("auto", "obc", "bus"))
SOURCE_NONE, SOURCE_OBC, SOURCE_BUS = (CLOCK_SOURCES.index(m) for m in ("none", "obc", "bus"))


def new_clock(window: int) -> np.ndarray:
    c = np.zeros(CLOCK_HEADER + 2 * window)
    clock_clear(c)
    return c


@jit
def clock_clear(clock: np.ndarray) -> None:
    clock[CLOCK.n] = clock[CLOCK.head] = clock[CLOCK.ref_stamp_s] = clock[CLOCK.offset_s] = clock[
        CLOCK.holds
    ] = 0.0
    clock[CLOCK.rate] = 1.0
    clock[CLOCK.last_mission_s] = clock[CLOCK.held_stamp_s] = clock[CLOCK.held_mission_s] = np.nan
    clock[CLOCK.source] = SOURCE_NONE
    clock[CLOCK.first_sensor_stamp_s] = np.nan


@jit
def bus_clock_ready(clock: np.ndarray, settings: np.ndarray, stamp_s: float) -> bool:
    """Before any OBC_TIME, at a sensor frame: whether mission time now comes from the bus
    stamps (ICD, Time: the first sensor frame's stamp is the mission start, at rate 1).
    ``auto`` waits ``obc_wait_s`` of bus time after the first sensor frame for an OBC_TIME
    (the ICD sends it at 1 Hz) before taking the bus clock; ``obc`` waits for ever."""
    if np.isnan(clock[CLOCK.first_sensor_stamp_s]):
        clock[CLOCK.first_sensor_stamp_s] = stamp_s
    mode = settings[SETTINGS.clock_mode]
    first = clock[CLOCK.first_sensor_stamp_s]
    if mode == MODE_OBC or (mode == MODE_AUTO and stamp_s - first < settings[SETTINGS.obc_wait_s]):
        return False
    clock[CLOCK.ref_stamp_s] = first
    clock[CLOCK.offset_s] = settings[SETTINGS.mission_start_s]
    clock[CLOCK.rate] = 1.0
    clock[CLOCK.source] = SOURCE_BUS
    return True


@inline
def _clock_push(clock: np.ndarray, stamp_s: float, mission_s: float) -> None:
    w = (clock.shape[0] - CLOCK_HEADER) // 2
    head = int(clock[CLOCK.head])
    clock[CLOCK_HEADER + head] = stamp_s
    clock[CLOCK_HEADER + w + head] = mission_s
    clock[CLOCK.head] = (head + 1) % w
    clock[CLOCK.n] = min(int(clock[CLOCK.n]) + 1, w)


@inline
def _plausible_rate(rate: float) -> bool:
    return CLOCK_RATE_RANGE[0] < rate < CLOCK_RATE_RANGE[1]


@jit
def clock_add(clock: np.ndarray, stamp_s: float, mission_s: float) -> int:
    """Take one OBC_TIME frame and refit mission time = offset + rate (stamp − ref), least
    squares over the last W frames, ref the newest stamp. Offset and rate are both fitted,
    so the estimator needs no clock shared with the boards, and follows a bus that runs
    faster or slower than real time. Returns CLOCK_OK, or:

    CLOCK_HELD: the frame is more than CLOCK_JUMP_S off the fit, earlier than the last, or
    implies a rate outside CLOCK_RATE_RANGE. Alone it is an outlier (a sender that woke
    late, a corrupted frame that passed the CRC) and is dropped: one frame moves nothing.
    CLOCK_JUMPED: the next frame is off too, on a line with it at the fit's rate (or at
    any plausible rate once CLOCK_HOLDS frames in a row were held: the fit itself was
    wrong): the boards' clock jumped forward against the bus's (a stalled sender
    resuming), and the fit starts again from the two.
    CLOCK_BACK: the same, backwards: the boards or the OBC restarted; the caller starts afresh.
    """
    if not (abs(stamp_s) < CLOCK_LIMIT_S and abs(mission_s) < CLOCK_LIMIT_S):  # NaN too
        return CLOCK_HELD  # no clock reads that: dropped, and the fit as it was
    n0 = int(clock[CLOCK.n])
    backwards = mission_s < clock[CLOCK.last_mission_s] - 1e-3
    off = backwards
    if n0 >= 2:
        off = off or abs(clock_time(clock, stamp_s) - mission_s) > CLOCK_JUMP_S
    elif n0 == 1:
        ds = stamp_s - clock[CLOCK.ref_stamp_s]
        off = off or not (ds > 0.0 and _plausible_rate((mission_s - clock[CLOCK.last_mission_s]) / ds))
    code = CLOCK_OK
    if off:
        held_t, held_m = clock[CLOCK.held_stamp_s], clock[CLOCK.held_mission_s]
        confirmed = False
        if not np.isnan(held_t) and stamp_s > held_t:
            rate = (mission_s - held_m) / (stamp_s - held_t)
            trusted = n0 >= 2 and clock[CLOCK.holds] < CLOCK_HOLDS
            confirmed = _plausible_rate(rate) and (
                not trusted or abs(rate - clock[CLOCK.rate]) < 0.2 * clock[CLOCK.rate]
            )
        if not confirmed:
            clock[CLOCK.held_stamp_s], clock[CLOCK.held_mission_s] = stamp_s, mission_s
            clock[CLOCK.holds] += 1
            return CLOCK_HELD
        if backwards:  # it and the held one before the last frame kept: a restart
            clock[CLOCK.held_stamp_s] = clock[CLOCK.held_mission_s] = np.nan
            clock[CLOCK.holds] = 0.0
            return CLOCK_BACK
        code = CLOCK_JUMPED
        clock[CLOCK.n] = clock[CLOCK.head] = 0.0
        _clock_push(clock, held_t, held_m)
    clock[CLOCK.held_stamp_s] = clock[CLOCK.held_mission_s] = np.nan
    clock[CLOCK.holds] = 0.0
    clock[CLOCK.last_mission_s] = mission_s
    _clock_push(clock, stamp_s, mission_s)
    w = (clock.shape[0] - CLOCK_HEADER) // 2
    n = int(clock[CLOCK.n])
    clock[CLOCK.ref_stamp_s] = stamp_s
    mean_x = mean_y = 0.0
    for i in range(n):
        mean_x += clock[CLOCK_HEADER + i] - stamp_s
        mean_y += clock[CLOCK_HEADER + w + i]
    mean_x /= n
    mean_y /= n
    sxx = sxy = 0.0
    for i in range(n):
        dx = clock[CLOCK_HEADER + i] - stamp_s - mean_x
        sxx += dx * dx
        sxy += dx * (clock[CLOCK_HEADER + w + i] - mean_y)
    if n >= 2 and sxx > 0.0:
        clock[CLOCK.rate] = sxy / sxx
        clock[CLOCK.offset_s] = mean_y - clock[CLOCK.rate] * mean_x
    else:  # one point: the rate as it was (1 at the start)
        clock[CLOCK.offset_s] = mission_s
    return code


@inline
def clock_time(clock: np.ndarray, stamp_s: float) -> float:
    """Mission time of a frame stamped ``stamp_s``."""
    return clock[CLOCK.offset_s] + clock[CLOCK.rate] * (stamp_s - clock[CLOCK.ref_stamp_s])
