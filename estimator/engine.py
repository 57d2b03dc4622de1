"""The estimator's per-frame logic, compiled: mission time from the OBC clock, the gyro
temperature, the checks on each measurement, the filter step, estimate rows and the
publishing schedule, over a block of decoded frames in one call.

The live service calls :func:`run_block` with a block of one frame, replay and the
tuner with blocks of thousands; either way each frame meets the same code. The loop
hands a frame back to Python (estimator.core) only where Python decides: the first
measurement (the start-up bank is built there), each magnetometer update while the
bank holds more than one hypothesis (to choose between them), and mission time going
backwards (a restart). All state lives in a few flat arrays owned by the Python
:class:`~estimator.core.Estimator`.
"""

from __future__ import annotations

import math

import numpy as np

from estimator import kernel
from hil.jit import inline, jit

# ----------------------------------------------------------------------------- layouts

# state: the estimator's scalars
S_T = 0  # filter time, mission s (NaN before the first measurement)
S_T_INIT = 1  # when the filter started
S_LAST_GYRO = 2  # mission time of the last gyro / magnetometer measurement (NaN: none)
S_LAST_MAG = 3
S_NEXT_PUBLISH = 4  # NaN: nothing published yet
S_TEMP_GYRO = 5  # latest gyro temperature, °C (NaN: none yet)
S_RESET = 6  # 1: FLAGS.RESET on the next estimate
S_REJECTED = 7  # 1: FLAGS.MEAS_REJECTED on the next estimate
S_N_BANK = 8  # hypotheses: 0 none yet, 1 tracking, >1 the start-up bank
S_T_FRAME = 9  # mission time of the frame handed back to Python
S_PUBLISHED = 10  # estimates published so far (their SEQ is this count mod 256)
S_ROWS = 11  # rows and publications written into the current block's outputs
S_PUBS = 12
S_GATED_GYRO = 13  # measurements in a row the χ² gate turned away, per sensor
S_GATED_MAG = 14
S_SOFT_GYRO = 15  # soft resets since a measurement of that sensor last passed the gate
S_SOFT_MAG = 16
S_STAMP = 17  # bus stamp of the last measurement used, s (NaN: none)
S_REPEATS_GYRO = 18  # how many readings in a row were the one before, exactly, per sensor
S_REPEATS_MAG = 19
S_Z_GYRO = 20  # the last reading (3) and its stamp, per sensor (NaN: none)
S_Z_MAG = 24
N_STATE = 28

# counts, by name
COUNT_NAMES = ("gyro_updates", "mag_updates", "late", "saturated_rejected", "awaiting_clock",
               "awaiting_temperature", "estimate_frames_ignored", "clock_jumps", "clock_frames_held", "gated_gyro",
               "gated_mag", "divergence_resets", "divergence_restarts", "non_finite_resets", "gap_resets", "stuck_gyro",
               "stuck_mag")  # fmt: skip
(C_GYRO, C_MAG, C_LATE, C_SATURATED, C_AWAIT_CLOCK, C_AWAIT_TEMP, C_IGNORED, C_CLOCK_JUMPS, C_CLOCK_HELD, C_GATED_GYRO,
 C_GATED_MAG, C_DIVERGED, C_RESTARTED, C_NON_FINITE, C_GAP, C_STUCK_GYRO, C_STUCK_MAG) = range(len(COUNT_NAMES))  # fmt: skip
SOFT_RESETS = 3  # soft resets in a row that did not bring the estimate back: start again from cold

# settings (from the filter file's [service]), see settings_array
(G_PUBLISH_PERIOD, G_STALE_TIMEOUT, G_TRACK_SIGMA, G_LATE_TOL, G_SAT_GYRO, G_SAT_MAG, G_REF_TEMP, G_GATE_NIS,
 G_RESET_AFTER, G_MAX_GAP, G_STUCK_AFTER, G_P0_ATT, G_P0_RATE) = range(13)  # fmt: skip

# clock: [n, head, ref stamp, offset, rate, last mission time, held-back stamp and mission
# time (NaN: none), frames held in a row, stamps (W), mission times (W)]
K_N, K_HEAD, K_REF, K_OFFSET, K_RATE, K_LAST, K_HELD_STAMP, K_HELD_MISSION, K_HOLDS = range(9)
K_HEADER = 9
CLOCK_JUMP_S = 0.1  # an OBC_TIME this far off the fit is an outlier, or a jump if the next is too
CLOCK_RATE_RANGE = (1e-3, 1e4)  # mission seconds per bus second that can be real
CLOCK_HOLDS = 3  # after this many held in a row, the fit is what is wrong
CLOCK_OK, CLOCK_JUMPED, CLOCK_HELD, CLOCK_BACK = 0, 1, 2, 3

# frame kinds: indices in hil.codec.RECORD_TYPES
KIND_OBC, KIND_GYRO, KIND_MAG, KIND_GYRO_HK, KIND_MAG_HK = 0, 1, 2, 3, 4

# rows: estimator.core.ROW_FIELDS
N_ROW = 25

# what run_block stopped for
DONE, NEED_INIT, NEED_SELECT, NEED_RESTART, NEED_RESET = 0, 1, 2, 3, 4

# estimate flags and modes (hil.codec.Flags, Mode)
GYRO_STALE, MAG_STALE, MEAS_REJECTED, RESET = 0x01, 0x02, 0x04, 0x08
INIT, CONVERGING, TRACKING, DEGRADED = 0, 1, 2, 3


def new_state() -> np.ndarray:
    s = np.zeros(N_STATE)
    s[[S_T, S_T_INIT, S_LAST_GYRO, S_LAST_MAG, S_NEXT_PUBLISH, S_TEMP_GYRO, S_T_FRAME, S_STAMP]] = np.nan
    s[S_Z_GYRO : S_Z_GYRO + 4] = s[S_Z_MAG : S_Z_MAG + 4] = np.nan
    return s


def new_clock(window: int) -> np.ndarray:
    c = np.zeros(K_HEADER + 2 * window)
    c[K_RATE] = 1.0
    c[K_LAST] = c[K_HELD_STAMP] = c[K_HELD_MISSION] = np.nan
    return c


# ----------------------------------------------------------------------------- clock


@jit
def clock_clear(clock: np.ndarray) -> None:
    clock[K_N] = clock[K_HEAD] = clock[K_REF] = clock[K_OFFSET] = clock[K_HOLDS] = 0.0
    clock[K_RATE] = 1.0
    clock[K_LAST] = clock[K_HELD_STAMP] = clock[K_HELD_MISSION] = np.nan


@inline
def _clock_push(clock: np.ndarray, stamp_s: float, mission_s: float) -> None:
    w = (clock.shape[0] - K_HEADER) // 2
    head = int(clock[K_HEAD])
    clock[K_HEADER + head] = stamp_s
    clock[K_HEADER + w + head] = mission_s
    clock[K_HEAD] = (head + 1) % w
    clock[K_N] = min(int(clock[K_N]) + 1, w)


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
    n0 = int(clock[K_N])
    backwards = mission_s < clock[K_LAST] - 1e-3
    off = backwards
    if n0 >= 2:
        off = off or abs(clock_time(clock, stamp_s) - mission_s) > CLOCK_JUMP_S
    elif n0 == 1:
        ds = stamp_s - clock[K_REF]
        off = off or not (ds > 0.0 and _plausible_rate((mission_s - clock[K_LAST]) / ds))
    code = CLOCK_OK
    if off:
        held_t, held_m = clock[K_HELD_STAMP], clock[K_HELD_MISSION]
        confirmed = False
        if not np.isnan(held_t) and stamp_s > held_t:
            rate = (mission_s - held_m) / (stamp_s - held_t)
            trusted = n0 >= 2 and clock[K_HOLDS] < CLOCK_HOLDS
            confirmed = _plausible_rate(rate) and (
                not trusted or abs(rate - clock[K_RATE]) < 0.2 * clock[K_RATE]
            )
        if not confirmed:
            clock[K_HELD_STAMP], clock[K_HELD_MISSION] = stamp_s, mission_s
            clock[K_HOLDS] += 1
            return CLOCK_HELD
        if backwards:  # it and the held one before the last frame kept: a restart
            clock[K_HELD_STAMP] = clock[K_HELD_MISSION] = np.nan
            clock[K_HOLDS] = 0.0
            return CLOCK_BACK
        code = CLOCK_JUMPED
        clock[K_N] = clock[K_HEAD] = 0.0
        _clock_push(clock, held_t, held_m)
    clock[K_HELD_STAMP] = clock[K_HELD_MISSION] = np.nan
    clock[K_HOLDS] = 0.0
    clock[K_LAST] = mission_s
    _clock_push(clock, stamp_s, mission_s)
    w = (clock.shape[0] - K_HEADER) // 2
    n = int(clock[K_N])
    clock[K_REF] = stamp_s
    mean_x = mean_y = 0.0
    for i in range(n):
        mean_x += clock[K_HEADER + i] - stamp_s
        mean_y += clock[K_HEADER + w + i]
    mean_x /= n
    mean_y /= n
    sxx = sxy = 0.0
    for i in range(n):
        dx = clock[K_HEADER + i] - stamp_s - mean_x
        sxx += dx * dx
        sxy += dx * (clock[K_HEADER + w + i] - mean_y)
    if n >= 2 and sxx > 0.0:
        clock[K_RATE] = sxy / sxx
        clock[K_OFFSET] = mean_y - clock[K_RATE] * mean_x
    else:  # one point: the rate as it was (1 at the start)
        clock[K_OFFSET] = mission_s
    return code


@inline
def clock_time(clock: np.ndarray, stamp_s: float) -> float:
    """Mission time of a frame stamped ``stamp_s``."""
    return clock[K_OFFSET] + clock[K_RATE] * (stamp_s - clock[K_REF])


# ----------------------------------------------------------------------------- outputs


@inline
def sigma_att_deg(p: np.ndarray) -> float:
    """Per-axis RMS 1-σ attitude uncertainty: rotation angle ≈ 2 |δqv|."""
    return math.degrees(2.0 * math.sqrt(max(0.0, (p[0, 0] + p[1, 1] + p[2, 2]) / 3.0)))


@inline
def sigma_rate_rad_s(p: np.ndarray) -> float:
    return math.sqrt(max(0.0, (p[3, 3] + p[4, 4] + p[5, 5]) / 3.0))


@jit
def mode_and_flags(state: np.ndarray, settings: np.ndarray, t: float, p: np.ndarray) -> tuple[int, int]:
    """MODE and FLAGS of the estimate at mission time ``t`` (ICD ATT_STATUS)."""
    n_bank = state[S_N_BANK]
    if n_bank == 0:
        return INIT, 0
    flags = 0
    timeout = settings[G_STALE_TIMEOUT]
    if not (t - state[S_LAST_GYRO] <= timeout):  # NaN (never seen) is stale too
        flags |= GYRO_STALE
    if not (t - state[S_LAST_MAG] <= timeout):
        flags |= MAG_STALE
    if state[S_RESET] != 0.0:
        flags |= RESET
    if state[S_REJECTED] != 0.0:
        flags |= MEAS_REJECTED
    if flags & (GYRO_STALE | MAG_STALE):
        return DEGRADED, flags
    if n_bank > 1 or sigma_att_deg(p) > settings[G_TRACK_SIGMA]:
        return CONVERGING, flags
    return TRACKING, flags


@jit
def write_row(out: np.ndarray, t: float, kind: int, x: np.ndarray, p: np.ndarray, q_ref: np.ndarray,
              nu: np.ndarray, nis: np.ndarray, mode: int, flags: int, n_hypotheses: int) -> None:  # fmt: skip
    """One row of the estimate history (estimator.core.ROW_FIELDS); q with q0 ≥ 0."""
    q = kernel.attitude4(x, q_ref)
    sign = -1.0 if q[0] < 0.0 else 1.0
    out[0], out[1] = t, kind - KIND_GYRO  # 0 gyro, 1 magnetometer
    for i in range(4):
        out[2 + i] = sign * q[i]
    for i in range(3):
        out[6 + i] = x[3 + i]
    out[9], out[10] = sigma_att_deg(p), sigma_rate_rad_s(p)
    for i in range(6):
        out[11 + i] = p[i, i]
    for i in range(3):
        out[17 + i] = nu[i]
    out[20], out[21] = nis[0], nis[1]  # NIS, log det S
    out[22], out[23], out[24] = mode, flags, n_hypotheses


@inline
def best_index(n_bank: int, scores: np.ndarray) -> int:
    """The hypothesis the estimate reports: the lowest −2 log-likelihood."""
    best = 0
    for h in range(1, n_bank):
        if scores[h] < scores[best]:
            best = h
    return best


@jit
def emit(state: np.ndarray, settings: np.ndarray, t: float, kind: int, frame: int, xs, ps, qs, nus, niss, scores,
         rows: np.ndarray, pub_rows: np.ndarray, pub_frames: np.ndarray) -> None:  # fmt: skip
    """After a step: the best hypothesis's row, and an estimate if one is due (at the
    publish rate, never in a burst after a gap); publishing clears the one-shot flags."""
    n_bank = int(state[S_N_BANK])
    b = best_index(n_bank, scores)
    mode, flags = mode_and_flags(state, settings, t, ps[b])
    r = int(state[S_ROWS])
    write_row(rows[r], t, kind, xs[b], ps[b], qs[b], nus[b], niss[b], mode, flags, n_bank)
    state[S_ROWS] = r + 1
    if np.isnan(state[S_NEXT_PUBLISH]):
        state[S_NEXT_PUBLISH] = t
    if t + 1e-9 < state[S_NEXT_PUBLISH]:
        return
    period = settings[G_PUBLISH_PERIOD]
    state[S_NEXT_PUBLISH] += period
    if state[S_NEXT_PUBLISH] <= t:  # fell behind (a gap in the data): do not burst
        state[S_NEXT_PUBLISH] = t + period
    k = int(state[S_PUBS])
    pub_rows[k] = r
    pub_frames[k] = frame
    state[S_PUBS] = k + 1
    state[S_PUBLISHED] += 1
    state[S_RESET] = state[S_REJECTED] = 0.0


# ----------------------------------------------------------------------------- defences


@inline
def finite_state(x: np.ndarray, p: np.ndarray) -> bool:
    """x and P finite, and P's diagonal positive: what every later step relies on."""
    for i in range(6):
        if not (np.isfinite(x[i]) and p[i, i] > 0.0):
            return False
        for j in range(6):
            if not np.isfinite(p[i, j]):
                return False
    return True


@inline
def stuck(state: np.ndarray, settings: np.ndarray, is_mag: bool, z: np.ndarray, stamp_s: float) -> bool:
    """A sensor whose reading repeats exactly, on all three axes, G_STUCK_AFTER times in a
    row is stuck (a hung board resending its last sample). Its frames are valid, so only
    this catches it. At the seed boards' noise (30 LSB gyro, 176 LSB magnetometer) a live
    sensor repeats a 3-axis reading about once in a million. 0: never stuck. A frame run
    again (after the filter starts, or restarts) has its own stamp: not a repeat."""
    last = S_Z_MAG if is_mag else S_Z_GYRO
    repeats = S_REPEATS_MAG if is_mag else S_REPEATS_GYRO
    if stamp_s != state[last + 3]:
        same = z[0] == state[last] and z[1] == state[last + 1] and z[2] == state[last + 2]
        state[repeats] = state[repeats] + 1.0 if same else 0.0
        for j in range(3):
            state[last + j] = z[j]
        state[last + 3] = stamp_s
    return settings[G_STUCK_AFTER] > 0.0 and state[repeats] >= settings[G_STUCK_AFTER]


@jit
def diverged(state, settings, counts, x, p, gated: bool, is_mag: bool) -> bool:
    """After a step of the one filter: count a gated measurement (FLAGS MEAS_REJECTED), and
    deal with divergence (FLAGS RESET). G_RESET_AFTER measurements of one sensor in a row
    beyond the gate mean the estimate is wrong, not the sensor: P is reset to the start-up
    uncertainty, keeping the estimate, so the measurements pull it back within seconds.
    If SOFT_RESETS of those in a row do not bring it back (the estimate is too far off for
    the start-up uncertainty), or the state is no longer finite, the filter is dropped
    (returns True) for Python to start again from the measurements, as from cold."""
    run = S_GATED_MAG if is_mag else S_GATED_GYRO
    soft = S_SOFT_MAG if is_mag else S_SOFT_GYRO
    if gated:
        counts[C_GATED_MAG if is_mag else C_GATED_GYRO] += 1
        state[S_REJECTED] = 1.0
        state[run] += 1.0
    else:
        state[run] = state[soft] = 0.0
    finite = finite_state(x, p)
    if finite and state[run] < settings[G_RESET_AFTER]:
        return False
    state[S_GATED_GYRO] = state[S_GATED_MAG] = 0.0
    state[S_RESET] = 1.0
    if finite and state[soft] < SOFT_RESETS:
        state[soft] += 1
        counts[C_DIVERGED] += 1
        p[:, :] = 0.0
        for i in range(3):
            p[i, i] = settings[G_P0_ATT]
            p[3 + i, 3 + i] = settings[G_P0_RATE]
        return False
    counts[C_RESTARTED if finite else C_NON_FINITE] += 1
    state[S_N_BANK] = state[S_SOFT_GYRO] = state[S_SOFT_MAG] = 0.0
    return True


# ----------------------------------------------------------------------------- the loop


@jit
def run_block(
    start: int,
    kinds: np.ndarray,
    stamps_s: np.ndarray,
    values: np.ndarray,
    state: np.ndarray,
    clock: np.ndarray,
    counts: np.ndarray,
    settings: np.ndarray,
    xs: np.ndarray,
    ps: np.ndarray,
    qs: np.ndarray,
    scores: np.ndarray,
    nus: np.ndarray,
    niss: np.ndarray,
    model: tuple,
    mats: np.ndarray,
    vecs: np.ndarray,
    rows: np.ndarray,
    pub_rows: np.ndarray,
    pub_frames: np.ndarray,
    frame_t: np.ndarray,
) -> tuple[int, int]:
    """Process frames ``start…`` of a decoded block (kind −1: not used) until the end or
    a frame Python must take; returns (that frame's index, DONE or what it needs).

    The filter is a bank of ``state[S_N_BANK]`` hypotheses (one once the attitude is
    known), rows of ``xs, ps, qs`` (n×6, n×6×6, n×4), each stepped in place, with its
    −2 log-likelihood score (from the magnetometer, while there are several), last
    innovation and NIS. ``model`` is estimator.model.FilterModel.step_args().
    ``frame_t`` gets the mission time of each measurement that passed its checks.
    """
    orbit, pf2eci, field, max_step_s, inertia, inertia_inv, aero, q_diag, m_inv, x0_ut, r_mag, a_inv, alpha, \
        ref_temp_degc, r_gyro = model  # fmt: skip
    n = kinds.shape[0]
    for i in range(start, n):
        kind = kinds[i]
        if kind == KIND_OBC:
            code = clock_add(clock, stamps_s[i], values[i, 0])
            if code == CLOCK_BACK:  # the boards or the OBC restarted
                return i, NEED_RESTART
            counts[C_CLOCK_JUMPS] += code == CLOCK_JUMPED
            counts[C_CLOCK_HELD] += code == CLOCK_HELD
            continue
        if kind == KIND_GYRO_HK:
            state[S_TEMP_GYRO] = values[i, 0]
            continue
        if kind == KIND_MAG_HK or kind < 0:  # the magnetometer's model has no temperature term
            continue
        if kind != KIND_GYRO and kind != KIND_MAG:
            counts[C_IGNORED] += 1  # estimates, ours or another estimator's
            continue
        if clock[K_N] == 0:
            counts[C_AWAIT_CLOCK] += 1
            continue
        z = values[i, 0:3]
        limit = settings[G_SAT_GYRO] if kind == KIND_GYRO else settings[G_SAT_MAG]
        if max(abs(z[0]), abs(z[1]), abs(z[2])) >= limit - 1e-9:  # beyond the range: not used
            counts[C_SATURATED] += 1
            state[S_REJECTED] = 1.0
            continue
        if stuck(state, settings, kind == KIND_MAG, z, stamps_s[i]):  # not used: the sensor goes stale (DEGRADED)
            counts[C_STUCK_MAG if kind == KIND_MAG else C_STUCK_GYRO] += 1
            continue
        t = clock_time(clock, stamps_s[i])
        if kind == KIND_GYRO:
            if np.isnan(state[S_TEMP_GYRO]):
                counts[C_AWAIT_TEMP] += 1
                continue
            state[S_LAST_GYRO] = t
        else:
            state[S_LAST_MAG] = t
        state[S_T_FRAME] = frame_t[i] = t
        n_bank = int(state[S_N_BANK])
        if n_bank == 0:
            return i, NEED_INIT
        # Late: stamped before the last measurement used, i.e. the capture's time runs back.
        # Judged on the stamp, not on mission time: a refit of the clock that moves mission
        # time back a few ms (jittery stamps) is no fault of the frame, which is used at the
        # filter's time below instead of being dropped.
        if stamps_s[i] < state[S_STAMP] - settings[G_LATE_TOL] / clock[K_RATE]:
            counts[C_LATE] += 1
            continue
        if t - state[S_T] > settings[G_MAX_GAP]:  # not propagated blind across a long gap: start again
            counts[C_GAP] += 1
            state[S_N_BANK] = 0.0
            state[S_RESET] = 1.0
            return i, NEED_RESET
        t = max(t, state[S_T])
        is_mag = kind == KIND_MAG
        temp = settings[G_REF_TEMP] if np.isnan(state[S_TEMP_GYRO]) else state[S_TEMP_GYRO]
        # The χ² gate once one hypothesis is left; the start-up bank scores every innovation.
        gate = settings[G_GATE_NIS] if n_bank == 1 and settings[G_GATE_NIS] > 0.0 else np.inf
        for h in range(n_bank):
            nis, logdet = kernel.ekf_step_into(xs[h], ps[h], qs[h], state[S_T], t, is_mag, z, temp, orbit, pf2eci,
                                               field, max_step_s, inertia, inertia_inv, aero, q_diag, m_inv, x0_ut,
                                               r_mag, a_inv, alpha, ref_temp_degc, r_gyro, gate, mats, vecs)  # fmt: skip
            for j in range(3):
                nus[h, j] = vecs[2, 3 + j]
            niss[h, 0] = nis
            niss[h, 1] = logdet
            if is_mag and n_bank > 1:  # −2 log-likelihood of the innovations
                scores[h] += nis + logdet
        state[S_T] = t
        state[S_STAMP] = stamps_s[i]
        if n_bank == 1 and diverged(state, settings, counts, xs[0], ps[0], niss[0, 0] > gate, is_mag):
            return i + 1, NEED_RESET
        counts[C_MAG if is_mag else C_GYRO] += 1
        if is_mag and n_bank > 1:
            state[S_T_FRAME] = t
            return i, NEED_SELECT
        emit(state, settings, t, kind, i, xs, ps, qs, nus, niss, scores, rows, pub_rows, pub_frames)
    return n, DONE
