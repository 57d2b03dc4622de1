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
from estimator.layout import (
    CLOCK,
    CLOCK_HEADER,
    CLOCK_SOURCES,
    COUNTS,
    MEAS,
    N_CORE,
    N_STATE,
    SETTINGS,
    STATE,
    VEC_MEAS,
    Bank,
    ModelArrays,
    Outputs,
    Workspace,
    X,
)
from estimator.rows import ROW, Sensor
from hil.config.filter import CLOCK_MODES
from hil.icd.records import Flags, Kind, Mode
from hil.jit import inline, jit

SOFT_RESETS = 3  # soft resets in a row that did not bring the estimate back: start again from cold

CLOCK_JUMP_S = 0.1  # an OBC_TIME this far off the fit is an outlier, or a jump if the next is too
CLOCK_RATE_RANGE = (1e-3, 1e4)  # mission seconds per bus second that can be real
CLOCK_HOLDS = 3  # after this many held in a row, the fit is what is wrong
CLOCK_LIMIT_S = 1e12  # a stamp or mission time beyond this (MISSION_TIME's uint48 µs end at 2.8e8 s) is none
CLOCK_OK, CLOCK_JUMPED, CLOCK_HELD, CLOCK_BACK = 0, 1, 2, 3
# [service] clock and CLOCK.source, as indices in CLOCK_MODES and CLOCK_SOURCES
MODE_AUTO, MODE_OBC, MODE_BUS = (CLOCK_MODES.index(m) for m in ("auto", "obc", "bus"))
SOURCE_NONE, SOURCE_OBC, SOURCE_BUS = (CLOCK_SOURCES.index(m) for m in ("none", "obc", "bus"))

# what run_block stopped for
DONE, NEED_INIT, NEED_SELECT, NEED_RESTART, NEED_RESET = 0, 1, 2, 3, 4


def new_state() -> np.ndarray:
    s = np.zeros(N_STATE)
    s[
        [
            STATE.t_s,
            STATE.t_init_s,
            STATE.last_gyro_s,
            STATE.last_mag_s,
            STATE.next_publish_s,
            STATE.temp_gyro_degc,
            STATE.t_frame_s,
            STATE.stamp_s,
        ]
    ] = np.nan
    for at in (STATE.z_gyro, STATE.z_mag, STATE.z_gyro_used, STATE.z_mag_used):
        s[at : at + 4] = np.nan
    s[STATE.ref_stamp_s] = s[STATE.held_stamp_s] = np.nan
    return s


def new_clock(window: int) -> np.ndarray:
    c = np.zeros(CLOCK_HEADER + 2 * window)
    clock_clear(c)
    return c


# ----------------------------------------------------------------------------- clock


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
    n_bank = state[STATE.n_bank]
    if n_bank == 0:
        return Mode.INIT.value, 0
    flags = 0
    timeout = settings[SETTINGS.stale_timeout_s]
    if not (t - state[STATE.last_gyro_s] <= timeout):  # NaN (never seen) is stale too
        flags |= Flags.GYRO_STALE
    if not (t - state[STATE.last_mag_s] <= timeout):
        flags |= Flags.MAG_STALE
    if state[STATE.reset] != 0.0:
        flags |= Flags.RESET
    if state[STATE.rejected] != 0.0:
        flags |= Flags.MEAS_REJECTED
    if state[STATE.implausible] != 0.0:
        flags |= Flags.MEAS_IMPLAUSIBLE
    if flags & (Flags.GYRO_STALE | Flags.MAG_STALE):
        return Mode.DEGRADED.value, flags
    if n_bank > 1 or sigma_att_deg(p) > settings[SETTINGS.track_sigma_deg]:
        return Mode.CONVERGING.value, flags
    return Mode.TRACKING.value, flags


@jit
def write_row(
    out: np.ndarray,
    t: float,
    kind: int,
    x: np.ndarray,
    p: np.ndarray,
    q_ref: np.ndarray,
    nu: np.ndarray,
    nis: np.ndarray,
    mode: int,
    flags: int,
    n_hypotheses: int,
    gyro_bias_at: int,
    mag_offset_at: int,
) -> None:
    """One row of the estimate history (estimator.rows); q with q0 ≥ 0; the augmented
    states' columns NaN where the filter does not estimate them (offset −1)."""
    q = kernel.attitude4(x, q_ref)
    sign = -1.0 if q[0] < 0.0 else 1.0
    out[ROW.t_s] = t
    out[ROW.kind] = Sensor.MAG.value if kind == Kind.MAG_FIELD else Sensor.GYRO.value
    for i in range(4):
        out[ROW.q0 + i] = sign * q[i]
    for i in range(3):
        out[ROW.omega_x_rad_s + i] = x[X.rate + i]
    out[ROW.sigma_att_deg], out[ROW.sigma_rate_rad_s] = sigma_att_deg(p), sigma_rate_rad_s(p)
    for i in range(N_CORE):
        out[ROW.p_q1 + i] = p[i, i]
    out[ROW.p_q1q2], out[ROW.p_q1q3], out[ROW.p_q2q3] = p[0, 1], p[0, 2], p[1, 2]
    for i in range(3):
        out[ROW.nu_x + i] = nu[i]
    out[ROW.nis], out[ROW.logdet_s] = nis[0], nis[1]
    out[ROW.mode], out[ROW.flags], out[ROW.hypotheses] = mode, flags, n_hypotheses
    for at, value, sigma in (
        (gyro_bias_at, ROW.gyro_bias_x_rad_s, ROW.sigma_gyro_bias_x_rad_s),
        (mag_offset_at, ROW.mag_offset_x_ut, ROW.sigma_mag_offset_x_ut),
    ):
        for i in range(3):
            out[value + i] = x[at + i] if at >= 0 else np.nan
            out[sigma + i] = math.sqrt(max(0.0, p[at + i, at + i])) if at >= 0 else np.nan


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
def best_index(n_bank: int, scores: np.ndarray) -> int:
    """The hypothesis the estimate reports: the lowest −2 log-likelihood."""
    best = 0
    for h in range(1, n_bank):
        if scores[h] < scores[best]:
            best = h
    return best


@jit
def emit(
    state: np.ndarray,
    settings: np.ndarray,
    t: float,
    kind: int,
    frame: int,
    bank: Bank,
    model: ModelArrays,
    out: Outputs,
) -> None:
    """After a step: the best hypothesis's row, and an estimate if one is due (at the
    publish rate, never in a burst after a gap); publishing clears the one-shot flags."""
    n_bank = int(state[STATE.n_bank])
    b = best_index(n_bank, bank.scores)
    mode, flags = mode_and_flags(state, settings, t, bank.ps[b])
    r = int(state[STATE.rows])
    write_row(
        out.rows[r],
        t,
        kind,
        bank.xs[b],
        bank.ps[b],
        bank.qs[b],
        bank.nus[b],
        bank.niss[b],
        mode,
        flags,
        n_bank,
        model.gyro_bias_at,
        model.mag_offset_at,
    )
    state[STATE.rows] = r + 1
    state[STATE.invalid] = 0.0
    if publish_due(state, settings, t):
        _publish(state, out, r, frame, 0)


@inline
def publish_due(state: np.ndarray, settings: np.ndarray, t: float) -> bool:
    """Whether an estimate is due at mission time ``t`` (the publish rate, never a burst
    after a gap); if so the schedule moves on."""
    if np.isnan(state[STATE.next_publish_s]):
        state[STATE.next_publish_s] = t
    if t + 1e-9 < state[STATE.next_publish_s]:
        return False
    period = settings[SETTINGS.publish_period_s]
    state[STATE.next_publish_s] += period
    if state[STATE.next_publish_s] <= t:  # fell behind (a gap in the data): do not burst
        state[STATE.next_publish_s] = t + period
    return True


@inline
def _publish(state: np.ndarray, out: Outputs, row: int, frame: int, fault_flags: int) -> None:
    """One publication: a row, or (row −1) a FAULT with these FLAGS; clears the one-shot flags."""
    k = int(state[STATE.pubs])
    out.pub_rows[k] = row
    out.pub_frames[k] = frame
    out.pub_faults[k] = fault_flags
    state[STATE.pubs] = k + 1
    state[STATE.published] += 1
    state[STATE.reset] = state[STATE.rejected] = state[STATE.implausible] = 0.0


@jit
def emit_fault(
    state: np.ndarray, settings: np.ndarray, counts: np.ndarray, t: float, frame: int, out: Outputs
) -> None:
    """While there is no valid estimate (``STATE.invalid``), a FAULT where an estimate is due
    (ICD, Estimator → bus: ATT_STATUS alone, FLAGS saying why)."""
    if state[STATE.invalid] == 0.0 or not np.isfinite(t) or not publish_due(state, settings, t):
        return
    flags = Flags.STATE_INVALID.value
    if state[STATE.implausible] != 0.0:
        flags |= Flags.MEAS_IMPLAUSIBLE.value
    counts[COUNTS.faults_published] += 1
    _publish(state, out, -1, frame, flags)


# ----------------------------------------------------------------------------- defences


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
def _temperature(state: np.ndarray, settings: np.ndarray) -> float:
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
    bank_fields: tuple,
    model_fields: tuple,
    work_fields: tuple,
    out_fields: tuple,
) -> tuple[int, int]:
    """Process frames ``start…`` of a decoded block (kinds: hil.icd.records.Kind, −1 for a
    frame not to use) until the end or a frame Python must take; returns (that frame's
    index, DONE or what it needs).

    The bundles come as plain tuples of the fields of :class:`~estimator.layout.Bank`,
    ``ModelArrays``, ``Workspace`` and ``Outputs`` (``tuple(bundle)``) and are named again
    here: numba types a plain tuple argument in C but a named tuple in Python, which at
    one call per frame on a live bus costs ~4 µs. The filter is the bank of
    ``state[STATE.n_bank]`` hypotheses, each stepped in place, scored from the magnetometer
    while there are several. ``out.frame_t`` gets the mission time of each measurement that
    passed its checks.
    """
    bank = Bank(*bank_fields)
    model = ModelArrays(*model_fields)
    work = Workspace(*work_fields)
    out = Outputs(*out_fields)
    xs, ps, qs, scores, nus, niss = bank.xs, bank.ps, bank.qs, bank.scores, bank.nus, bank.niss
    vecs = work.vecs
    frame_t = out.frame_t
    n = kinds.shape[0]
    for i in range(start, n):
        kind = kinds[i]
        if kind < 0:
            continue
        if not np.isfinite(stamps_s[i]):  # no place in time: not used, and no restart
            counts[COUNTS.bad_stamps] += 1
            continue
        if kind == Kind.OBC_TIME:
            if clock[CLOCK.source] == SOURCE_BUS or settings[SETTINGS.clock_mode] == MODE_BUS:
                counts[COUNTS.obc_time_ignored] += 1
                continue
            code = clock_add(clock, stamps_s[i], values[i, 0])
            if clock[CLOCK.n] > 0:
                clock[CLOCK.source] = SOURCE_OBC
            if code == CLOCK_BACK:  # the boards or the OBC restarted
                return i, NEED_RESTART
            if code != CLOCK_HELD:
                state[STATE.ref_stamp_s] = stamps_s[i]
            counts[COUNTS.clock_jumps] += code == CLOCK_JUMPED
            counts[COUNTS.clock_frames_held] += code == CLOCK_HELD
            continue
        if kind == Kind.GYRO_HK:
            state[STATE.temp_gyro_degc] = values[i, 0]
            continue
        if kind == Kind.MAG_HK:  # the magnetometer's model has no temperature term
            continue
        if kind != Kind.GYRO_RATE and kind != Kind.MAG_FIELD:
            counts[COUNTS.estimate_frames_ignored] += 1  # estimates, ours or another estimator's
            continue
        follows = stamp_follows(state, settings, clock[CLOCK.rate], stamps_s[i])
        if follows == STAMP_HELD:
            counts[COUNTS.off_stamps] += 1
            continue
        if follows == STAMP_BACK:
            return i, NEED_RESTART
        if clock[CLOCK.source] == SOURCE_NONE and not bus_clock_ready(clock, settings, stamps_s[i]):
            counts[COUNTS.awaiting_clock] += 1
            continue
        z = values[i, 0:3]
        limit = (
            settings[SETTINGS.saturated_gyro_rad_s]
            if kind == Kind.GYRO_RATE
            else settings[SETTINGS.saturated_mag_ut]
        )
        if max(abs(z[0]), abs(z[1]), abs(z[2])) >= limit - 1e-9:  # beyond the range: not used
            counts[COUNTS.saturated_rejected] += 1
            state[STATE.rejected] = 1.0
            continue
        is_mag = kind == Kind.MAG_FIELD
        impossible = implausible(state, settings, counts, is_mag, z, stamps_s[i], model)
        is_stuck = stuck(state, settings, is_mag, z, stamps_s[i])  # the reading is seen either way
        if impossible:
            state[STATE.implausible] = 1.0
            t = clock_time(clock, stamps_s[i])
            if state[STATE.n_bank] == 0:
                emit_fault(state, settings, counts, t, i, out)
            elif state[STATE.n_bank] == 1 and coasts(state, settings, t, stamps_s[i], z):
                # The sensor is not silent, its readings are refused: the estimate goes on on
                # the model alone (P grows as Q says, the sensor goes stale: DEGRADED) rather
                # than stopping, and a stream of garbage is not a gap to start again after.
                nis, logdet = kernel.ekf_step_into(
                    xs[0],
                    ps[0],
                    qs[0],
                    state[STATE.t_s],
                    t,
                    is_mag,
                    z,
                    _temperature(state, settings),
                    model,
                    -1.0,
                    work,
                )
                nus[0, :] = vecs[VEC_MEAS, MEAS.nu : MEAS.nu + 3]
                niss[0, 0], niss[0, 1] = nis, logdet
                state[STATE.t_s], state[STATE.stamp_s] = t, stamps_s[i]
                counts[COUNTS.coasted] += 1
                if not valid_state(xs[0], qs[0], ps[0], settings, work.mats[0]):
                    counts[COUNTS.invalid_state_resets] += 1
                    state[STATE.invalid] = state[STATE.reset] = 1.0
                    state[STATE.n_bank] = 0.0
                    emit_fault(state, settings, counts, t, i, out)
                    return i + 1, NEED_RESET
                emit(state, settings, t, kind, i, bank, model, out)
            continue
        if is_stuck:  # not used: the sensor goes stale (DEGRADED)
            counts[COUNTS.stuck_mag if is_mag else COUNTS.stuck_gyro] += 1
            continue
        t = clock_time(clock, stamps_s[i])
        if kind == Kind.GYRO_RATE:
            if np.isnan(state[STATE.temp_gyro_degc]):
                counts[COUNTS.awaiting_temperature] += 1
                continue
            state[STATE.last_gyro_s] = t
            for j in range(3):
                state[STATE.z_gyro_used + j] = z[j]
            state[STATE.z_gyro_used + 3] = stamps_s[i]
        else:
            state[STATE.last_mag_s] = t
            for j in range(3):
                state[STATE.z_mag_used + j] = z[j]
            state[STATE.z_mag_used + 3] = stamps_s[i]
        state[STATE.t_frame_s] = frame_t[i] = t
        n_bank = int(state[STATE.n_bank])
        if n_bank == 0:
            return i, NEED_INIT
        # Late: stamped before the last measurement used, i.e. the capture's time runs back.
        # Judged on the stamp, not on mission time: a refit of the clock that moves mission
        # time back a few ms (jittery stamps) is no fault of the frame, which is used at the
        # filter's time below instead of being dropped.
        if stamps_s[i] < state[STATE.stamp_s] - settings[SETTINGS.late_tolerance_s] / clock[CLOCK.rate]:
            counts[COUNTS.late] += 1
            continue
        if (
            t - state[STATE.t_s] > settings[SETTINGS.max_gap_s]
        ):  # not propagated blind across a long gap: start again
            counts[COUNTS.gap_resets] += 1
            state[STATE.n_bank] = 0.0
            state[STATE.reset] = 1.0
            return i, NEED_RESET
        t = max(t, state[STATE.t_s])
        temp = _temperature(state, settings)
        # The χ² gate once one hypothesis is left; the start-up bank scores every innovation.
        gate = settings[SETTINGS.gate_nis] if n_bank == 1 and settings[SETTINGS.gate_nis] > 0.0 else np.inf
        for h in range(n_bank):
            nis, logdet = kernel.ekf_step_into(
                xs[h], ps[h], qs[h], state[STATE.t_s], t, is_mag, z, temp, model, gate, work
            )
            for j in range(3):
                nus[h, j] = vecs[VEC_MEAS, MEAS.nu + j]
            niss[h, 0] = nis
            niss[h, 1] = logdet
            if is_mag and n_bank > 1:  # −2 log-likelihood of the innovations
                scores[h] += nis + logdet
        state[STATE.t_s] = t
        state[STATE.stamp_s] = stamps_s[i]
        if n_bank == 1 and diverged(
            state, settings, counts, xs[0], qs[0], ps[0], niss[0, 0] > gate, is_mag, work.mats[0]
        ):
            emit_fault(state, settings, counts, t, i, out)
            return i + 1, NEED_RESET
        if n_bank > 1 and not bank_valid(state, settings, counts, bank, work.mats[0]):
            emit_fault(state, settings, counts, t, i, out)
            return i + 1, NEED_RESET
        counts[COUNTS.mag_updates if is_mag else COUNTS.gyro_updates] += 1
        if is_mag and n_bank > 1:
            state[STATE.t_frame_s] = t
            return i, NEED_SELECT
        emit(state, settings, t, kind, i, bank, model, out)
    return n, DONE
