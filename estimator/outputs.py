"""What the compiled loop gives out after a step, compiled: the estimate row
(estimator.rows), MODE and FLAGS (ICD ATT_STATUS), the publishing schedule, and a FAULT
where no estimate is valid.
"""

from __future__ import annotations

import math

import numpy as np

from estimator import kernel
from estimator.layout import (
    COUNTS,
    N_CORE,
    SETTINGS,
    STATE,
    Bank,
    ModelArrays,
    Outputs,
    X,
)
from estimator.rows import ROW, Sensor
from hil.icd.records import Flags, Kind, Mode
from hil.jit import inline, jit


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
    inconsistent = state[STATE.gf_inconsistent] != 0.0  # gyro and field disagree: DEGRADED at best
    if state[STATE.implausible] != 0.0 or inconsistent:
        flags |= Flags.MEAS_IMPLAUSIBLE
    if flags & (Flags.GYRO_STALE | Flags.MAG_STALE) or inconsistent:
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
    if state[STATE.implausible] != 0.0 or state[STATE.gf_inconsistent] != 0.0:
        flags |= Flags.MEAS_IMPLAUSIBLE.value
    counts[COUNTS.faults_published] += 1
    _publish(state, out, -1, frame, flags)
