"""The defences of the compiled loop: a state every later step can rely on (for the one
filter and for the start-up bank), readings no working board can produce, a stuck sensor, a
diverged filter, stamps that jump; and what the loop does with a refused reading (coast on
the model) and without a temperature yet (the gyro's reference).
"""

from __future__ import annotations

import math

import numpy as np

from estimator.layout import (
    COUNTS,
    N_CORE,
    SETTINGS,
    STATE,
    Bank,
    ModelArrays,
    X,
)
from hil.jit import inline, jit

SOFT_RESETS = 3  # soft resets in a row that did not bring the estimate back: start again from cold

SYMMETRY_TOL = 1e-9  # |P_ij − P_ji| relative to sqrt(P_ii P_jj): rounding, not a fault


@jit
def valid_state(
    x: np.ndarray, q_ref: np.ndarray, p: np.ndarray, settings: np.ndarray, scratch: np.ndarray
) -> bool:
    """What every later step, and the bus contract, rely on: x, q_ref and P finite; |q_ref| = 1
    and the attitude error a rotation (|δqv| ≤ 1); the rate within the gyro's range (ATT_RATE's
    too); P symmetric, positive definite (its Cholesky factor exists, into ``scratch``) and
    no variance beyond SETTINGS.p_max_diag."""
    n = x.shape[0]
    norm2 = 0.0
    for i in range(4):
        norm2 += q_ref[i] * q_ref[i]
    if not abs(norm2 - 1.0) < 1e-6:  # NaN fails too
        return False
    att2 = x[X.att] ** 2 + x[X.att + 1] ** 2 + x[X.att + 2] ** 2
    rate2 = x[X.rate] ** 2 + x[X.rate + 1] ** 2 + x[X.rate + 2] ** 2
    if not (att2 <= 1.0 and rate2 < settings[SETTINGS.saturated_gyro_rad_s] ** 2):
        return False
    for i in range(n):
        if not (np.isfinite(x[i]) and 0.0 < p[i, i] <= settings[SETTINGS.p_max_diag + i]):
            return False
    for i in range(n):
        for j in range(i):
            if not abs(p[i, j] - p[j, i]) <= SYMMETRY_TOL * math.sqrt(p[i, i] * p[j, j]):
                return False
    for j in range(n):  # Cholesky: fails at the first non-positive pivot
        d = p[j, j]
        for k in range(j):
            d -= scratch[j, k] * scratch[j, k]
        if not d > 0.0:
            return False
        scratch[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            v = p[i, j]
            for k in range(j):
                v -= scratch[i, k] * scratch[j, k]
            scratch[i, j] = v / scratch[j, j]
    return True


@jit
def bank_valid(
    state: np.ndarray, settings: np.ndarray, counts: np.ndarray, bank: Bank, scratch: np.ndarray
) -> bool:
    """After a step of the start-up bank: a hypothesis that fails :func:`valid_state` scores
    +inf (never reported, pruned at the next selection); none left, the bank is dropped
    (returns False) as :func:`diverged` drops the one filter."""
    n_bank = int(state[STATE.n_bank])
    left = 0
    for h in range(n_bank):
        if np.isfinite(bank.scores[h]) and valid_state(bank.xs[h], bank.qs[h], bank.ps[h], settings, scratch):
            left += 1
        else:
            bank.scores[h] = np.inf
    if left:
        return True
    counts[COUNTS.invalid_state_resets] += 1
    state[STATE.invalid] = state[STATE.reset] = 1.0
    state[STATE.n_bank] = 0.0
    return False


@inline
def implausible(
    state: np.ndarray,
    settings: np.ndarray,
    counts: np.ndarray,
    is_mag: bool,
    z: np.ndarray,
    stamp_s: float,
    model: ModelArrays,
) -> bool:
    """A reading no working board can produce, counted by reason (FLAGS MEAS_IMPLAUSIBLE):
    non-finite; a calibrated field |M (m − x0)| outside [min_field_ut, max_field_ut] (LEO's
    field is 18–60 µT); a reading further than max_gyro_step_rad_s or max_field_step_ut from
    both the last reading used and the last one seen, each if within STEP_WINDOW_S. The
    first lets a good reading through after a bad one; the second lets a real change through
    one reading late, so one bad reading used cannot lock the good out."""
    if not (np.isfinite(z[0]) and np.isfinite(z[1]) and np.isfinite(z[2])):
        counts[COUNTS.non_finite_readings] += 1
        return True
    if is_mag:
        b2 = 0.0
        for r in range(3):
            b = 0.0
            for c in range(3):
                b += model.mag_m[r, c] * (z[c] - model.mag_x0_ut[c])
            b2 += b * b
        if not (settings[SETTINGS.min_field_ut] ** 2 <= b2 <= settings[SETTINGS.max_field_ut] ** 2):
            counts[COUNTS.implausible_field] += 1
            return True
    step = settings[SETTINGS.max_field_step_ut if is_mag else SETTINGS.max_gyro_step_rad_s]
    used, seen = (STATE.z_mag_used, STATE.z_mag) if is_mag else (STATE.z_gyro_used, STATE.z_gyro)
    if (
        step <= 0.0
        or _near(state, used, z, stamp_s, step, False)
        or _near(state, seen, z, stamp_s, step, True)
    ):
        return False
    counts[COUNTS.implausible_field_step if is_mag else COUNTS.implausible_gyro_step] += 1
    return True


@inline
def temperature(state: np.ndarray, settings: np.ndarray) -> float:
    """The gyro's temperature for its drift model: the latest GYRO_HK's, else the reference."""
    t = state[STATE.temp_gyro_degc]
    return settings[SETTINGS.gyro_ref_temp_degc] if np.isnan(t) else t


@inline
def coasts(state: np.ndarray, settings: np.ndarray, t: float, stamp_s: float, z: np.ndarray) -> bool:
    """Whether the one filter predicts to a refused reading's time: the reading finite (its
    innovation goes in the row), its time after the filter's and within max_gap_s of it."""
    finite = np.isfinite(z[0]) and np.isfinite(z[1]) and np.isfinite(z[2])
    dt = t - state[STATE.t_s]
    return finite and 0.0 < dt <= settings[SETTINGS.max_gap_s] and stamp_s >= state[STATE.stamp_s]


# A reading is judged against readings at most this old: a board at 1–200 Hz sends several
# in it, and beyond it a real step could be anything (a sensor silent for a while).
STEP_WINDOW_S = 1.0


@inline
def _near(state: np.ndarray, at: int, z: np.ndarray, stamp_s: float, step: float, if_none: bool) -> bool:
    """Whether ``z`` is within ``step`` of the reading kept at ``state[at:at+4]`` (the reading,
    its stamp); ``if_none`` when there is none within STEP_WINDOW_S to judge by."""
    if not abs(stamp_s - state[at + 3]) <= STEP_WINDOW_S:  # NaN: none yet
        return if_none
    d2 = (z[0] - state[at]) ** 2 + (z[1] - state[at + 1]) ** 2 + (z[2] - state[at + 2]) ** 2
    return d2 <= step * step


@inline
def stuck(state: np.ndarray, settings: np.ndarray, is_mag: bool, z: np.ndarray, stamp_s: float) -> bool:
    """A sensor whose reading repeats exactly, on all three axes, SETTINGS.stuck_after times in a
    row is stuck (a hung board resending its last sample). Its frames are valid, so only
    this catches it. At the seed boards' noise (30 LSB gyro, 176 LSB magnetometer) a live
    sensor repeats a 3-axis reading about once in a million. 0: never stuck. A frame run
    again (after the filter starts, or restarts) has its own stamp: not a repeat."""
    last = STATE.z_mag if is_mag else STATE.z_gyro
    repeats = STATE.repeats_mag if is_mag else STATE.repeats_gyro
    if stamp_s != state[last + 3]:
        same = z[0] == state[last] and z[1] == state[last + 1] and z[2] == state[last + 2]
        state[repeats] = state[repeats] + 1.0 if same else 0.0
        for j in range(3):
            state[last + j] = z[j]
        state[last + 3] = stamp_s
    return settings[SETTINGS.stuck_after] > 0.0 and state[repeats] >= settings[SETTINGS.stuck_after]


@jit
def diverged(state, settings, counts, x, q_ref, p, gated: bool, is_mag: bool, scratch) -> bool:
    """After a step of the one filter: count a gated measurement (FLAGS Flags.MEAS_REJECTED), and
    deal with divergence (FLAGS Flags.RESET). SETTINGS.reset_after_gated measurements of one sensor in a row
    beyond the gate mean the estimate is wrong, not the sensor: P is reset to the start-up
    uncertainty, keeping the estimate, so the measurements pull it back within seconds.
    If SOFT_RESETS of those in a row do not bring it back (the estimate is too far off for
    the start-up uncertainty), or the state fails :func:`valid_state`, the filter is dropped
    (returns True) for Python to start again from the measurements, as from cold; until then
    there is no valid estimate (``STATE.invalid``: MODE FAULT)."""
    run = STATE.gated_mag if is_mag else STATE.gated_gyro
    soft = STATE.soft_mag if is_mag else STATE.soft_gyro
    if gated:
        counts[COUNTS.gated_mag if is_mag else COUNTS.gated_gyro] += 1
        state[STATE.rejected] = 1.0
        state[run] += 1.0
    else:
        state[run] = state[soft] = 0.0
    finite = valid_state(x, q_ref, p, settings, scratch)
    if finite and state[run] < settings[SETTINGS.reset_after_gated]:
        return False
    state[STATE.gated_gyro] = state[STATE.gated_mag] = 0.0
    state[STATE.reset] = 1.0
    if finite and state[soft] < SOFT_RESETS:
        state[soft] += 1
        counts[COUNTS.divergence_resets] += 1
        # Every state's start-up variance. The attitude and rate are kept (recent, and the
        # gyro holds them); the augmented states go back to their start (zero, the
        # calibration's values), which that variance describes: they are what absorbed the
        # measurements that pulled the estimate off (a stuck field taken for hard iron).
        p[:, :] = 0.0
        for i in range(x.shape[0]):
            p[i, i] = settings[SETTINGS.p0_diag + i]
        for i in range(N_CORE, x.shape[0]):
            x[i] = 0.0
        return False
    counts[COUNTS.divergence_restarts if finite else COUNTS.invalid_state_resets] += 1
    state[STATE.invalid] = 0.0 if finite else 1.0
    state[STATE.n_bank] = state[STATE.soft_gyro] = state[STATE.soft_mag] = 0.0
    return True


STAMP_HELD, STAMP_FOLLOWS, STAMP_BACK = 0, 1, 2


@inline
def stamp_follows(state: np.ndarray, settings: np.ndarray, rate: float, stamp_s: float) -> int:
    """Whether a sensor frame's stamp is within max_gap_s of the latest that followed on (of
    the sensor frames and of the OBC_TIME frames the clock took): one frame stamped 1e300 or
    −1e9 is dropped (STAMP_HELD), not a restart. If the next frame follows on from a held
    one (within max_gap_s after it), the stamps really jumped and it is taken: forward, a
    pause in the capture (STAMP_FOLLOWS, then the gap check); back, the bus clock restarted
    (STAMP_BACK). The very first frame is held too, for the next to confirm."""
    window = settings[SETTINGS.max_gap_s] / rate
    ref, held = state[STATE.ref_stamp_s], state[STATE.held_stamp_s]
    code = STAMP_FOLLOWS
    if abs(stamp_s - ref) <= window:
        state[STATE.ref_stamp_s] = max(stamp_s, ref)
    elif 0.0 <= stamp_s - held <= window:
        code = STAMP_BACK if held < ref else STAMP_FOLLOWS
        state[STATE.ref_stamp_s] = stamp_s
    else:
        state[STATE.held_stamp_s] = stamp_s
        return STAMP_HELD
    state[STATE.held_stamp_s] = np.nan
    return code
