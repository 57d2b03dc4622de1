"""Properties of the clock map (estimator.clock.clock_add and clock_time) over any sequence of
OBC_TIME frames, NaN, ±inf, 1e300 and negative stamps or mission times among them: it never
raises, a frame it holds moves nothing, and the map it keeps is finite."""

from __future__ import annotations

import math

import numpy as np
from helpers import examples
from hypothesis import example, given
from hypothesis import strategies as st

from estimator.clock import (
    CLOCK_BACK,
    CLOCK_HELD,
    CLOCK_JUMPED,
    CLOCK_OK,
    clock_add,
    clock_clear,
    clock_time,
    new_clock,
)
from estimator.layout import CLOCK

CODES = (CLOCK_OK, CLOCK_JUMPED, CLOCK_HELD, CLOCK_BACK)
HOSTILE = [math.nan, math.inf, -math.inf, 1e300, -1e300, -1e9, 1e9, 0.0, -0.0, 5e-324]
FIT = (CLOCK.ref_stamp_s, CLOCK.offset_s, CLOCK.rate)


@st.composite
def obc_frames(draw: st.DrawFn) -> list[tuple[float, float]]:
    """(bus stamp, mission time) of OBC_TIME frames: a 1 Hz clock with jitter, its stamps and
    mission times replaced here and there by hostile or arbitrary values."""
    n = draw(st.integers(1, 40))
    offset_s = draw(st.floats(-1e6, 1e6))
    rate = draw(st.sampled_from([1.0, 1.0 + 1e-5, 0.5, 10.0]))
    frames = []
    for i in range(n):
        stamp_s = i + draw(st.floats(-0.003, 0.003))
        mission_s = offset_s + rate * i
        which = draw(st.integers(0, 9))
        if which == 0:
            stamp_s = draw(st.one_of(st.sampled_from(HOSTILE), st.floats()))
        elif which == 1:
            mission_s = draw(st.one_of(st.sampled_from(HOSTILE), st.floats()))
        frames.append((stamp_s, mission_s))
    return frames


def fit_is_finite(clock: np.ndarray) -> bool:
    return all(math.isfinite(clock[k]) for k in FIT)


@examples(300)
@given(st.sampled_from([1, 2, 16]), obc_frames())
@example(1, [(math.nan, 0.0)])  # a NaN stamp taken into the fit
# a stamp of −1e300 held, then mission time 1e300 on a line with it at rate 1: taken as a jump,
# the fit of the two overflows to NaN
@example(2, [(float(k), float(k)) for k in range(15)] + [(-1e300, 15.0), (16.0, 1e300)])
def test_any_obc_time_frames_keep_the_clock_map_finite(window, frames):
    clock = new_clock(window)
    for stamp_s, mission_s in frames:
        before = clock.copy()
        code = clock_add(clock, stamp_s, mission_s)
        assert code in CODES
        if code == CLOCK_BACK:  # the estimator starts afresh, then takes the frame again
            clock_clear(clock)
            code = clock_add(clock, stamp_s, mission_s)
            assert code in CODES and code != CLOCK_BACK
        if code == CLOCK_HELD:  # one frame moves nothing
            assert np.array_equal(clock[list(FIT)], before[list(FIT)], equal_nan=True)
            assert clock[CLOCK.n] == before[CLOCK.n]
        if clock[CLOCK.n] > 0:
            assert fit_is_finite(clock), f"the map after {stamp_s!r}, {mission_s!r}: {clock[list(FIT)]}"
            assert 0 < clock[CLOCK.rate] < math.inf
            assert math.isfinite(clock_time(clock, clock[CLOCK.ref_stamp_s] + 0.5))
        assert 0 <= clock[CLOCK.n] <= window
