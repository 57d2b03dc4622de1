"""The estimator's per-frame loop, compiled: over a block of decoded frames in one call, each
frame put on mission time (estimator.clock), checked (estimator.checks), stepped through the
filter (estimator.kernel), its gyro's turn weighed against the field's (estimator.consistency)
and given out as a row and, when due, an estimate (estimator.outputs).

The live service calls :func:`run_block` with a block of one frame, replay and the
tuner with blocks of thousands; either way each frame meets the same code. The loop
hands a frame back to Python (estimator.core) only where Python decides: the first
measurement (the start-up bank is built there), each magnetometer update while the
bank holds more than one hypothesis (to choose between them), and mission time going
backwards (a restart). All state lives in a few flat arrays owned by the Python
:class:`~estimator.core.Estimator`.
"""

from __future__ import annotations

import numpy as np

from estimator import consistency, kernel
from estimator.checks import (
    STAMP_BACK,
    STAMP_HELD,
    bank_valid,
    coasts,
    diverged,
    implausible,
    stamp_follows,
    stuck,
    temperature,
    valid_state,
)
from estimator.clock import (
    CLOCK_BACK,
    CLOCK_HELD,
    CLOCK_JUMPED,
    MODE_BUS,
    SOURCE_BUS,
    SOURCE_NONE,
    SOURCE_OBC,
    bus_clock_ready,
    clock_add,
    clock_time,
)
from estimator.layout import (
    CLOCK,
    COUNTS,
    MEAS,
    N_STATE,
    SETTINGS,
    STATE,
    VEC_CHECK,
    VEC_MEAS,
    Bank,
    ModelArrays,
    Outputs,
    Workspace,
)
from estimator.outputs import emit, emit_fault
from hil.icd.records import Kind
from hil.jit import jit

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
    s[STATE.gf_t_gyro] = s[STATE.gf_anchor_t] = np.nan
    return s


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
            counts[COUNTS.saturated_mag] += kind == Kind.MAG_FIELD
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
                    temperature(state, settings),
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
        temp = temperature(state, settings)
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
        # The gyro against the field: every magnetometer reading used; a gyro reading only if
        # the filter took it (not beyond the gate), as the turn the filter integrates.
        if settings[SETTINGS.gyro_field_interval_s] > 0.0:
            if is_mag:
                consistency.on_mag(state, settings, counts, z, t, xs[0], n_bank == 1, model, vecs[VEC_CHECK])
            elif not niss[0, 0] > gate:
                consistency.on_gyro(state, settings, z, t, temp, model)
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
