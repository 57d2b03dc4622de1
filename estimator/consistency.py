"""The gyro against the field, compiled: whether the field's turn in body axes is the turn the
gyro says (docs/reliability.md, defences).

A field fixed in space, seen from a body turning at ω, turns the other way in body axes. So
the magnetometer's field directions over an interval, each carried back to one frame by the
rotation the gyro integrates, point the same way, up to the field's own turn along the orbit
(from the filter's field model at the two times, which needs no attitude), the noise, and a
bias the gyro's calibration misses. A gyro whose readings are not the body's turn (a table in
deg/s read as rad/s, two axes swapped) or a field that turns while the gyro says the body does
not (valid frames of garbage) breaks that; while it is broken, every estimate has FLAGS
MEAS_IMPLAUSIBLE and MODE at best DEGRADED.

How. Each gyro reading the filter uses (not refused, not beyond the gate) gives the calibrated
rate ω_B = A (ω_gyro − α(T)), which turns a quaternion from reading to reading (the mean of
the two rates over the step): the body now in the check's frame, the body when it started.
Each magnetometer reading used (passed its checks; the gate is the filter's opinion, not the
sensor's) gives the unit field B_B/|B_B|, B_B = M (m − x0 − b_m) with the filter's hard iron
latched for the interval, carried into that frame by the quaternion (and the last rate since
the last gyro reading), and summed into blocks of interval/BLOCKS s. The first block of an
interval is its anchor; each later block's mean direction is compared with the anchor's:

    |θ − θ_field| ≤ K_SIGMA σ + allowance · Δt,

θ the angle between them, θ_field the model field's inertial turn between their mean times
(for a working pair θ is θ_field within the errors, by the triangle inequality, both ways),
σ the two means' direction noise per axis (the larger of the magnetometer's noise over |B|
and the block's own scatter, over √n), and the allowance (``[service]
gyro_field_allowance_deg_s``) for the bias the gyro's calibration may miss. The gyro bias the
filter estimates is not taken off: over an interval a swapped pair of axes at a steady rate is
a bias, and the filter's b_g takes it up. A block whose readings scatter beyond what their
noise gives (its mean resultant length R̄: 1 − R̄ over SPREAD_VAR times the noise variance and
over SPREAD_MIN, 20° of spread) disagrees too: readings the gyro cannot bring together, as a
field turning fast, which an angle between two block means can hide by wrapping.

An interval with any disagreement is counted (COUNTS.gyro_field_disagreements); ONSET of the
last OF intervals in disagreement set the state inconsistent, CLEAR in a row that agree clear
it. A gyro silent for longer than an interval, or mission time going back, starts the check
afresh (the frame, the anchor, the block); so does a magnetometer silent for two intervals
(the anchor). The check reads the filter and never changes it: with it off
(``gyro_field_interval_s = 0``), or while it finds nothing, every estimate is the same.
"""

from __future__ import annotations

import math

import numpy as np

from estimator.algebra import mv3
from estimator.environment import environment_into
from estimator.layout import COUNTS, ENV, SETTINGS, STATE, ModelArrays
from hil.jit import inline, jit
from hil.physics.quaternion import quat_mul4

BLOCKS = 10  # blocks per interval: each block's mean against the anchor's
# A working pair's block means differ by K_SIGMA σ with a probability of e^(−K²/2) = 3.7e-6 (the
# angle between two noisy directions, per axis σ, is Rayleigh): at 9 comparisons an interval,
# 3e-5 of the intervals, and ONSET of the last OF about 7e-9.
K_SIGMA = 5.0
# A block's 1 − R̄ is σ² χ²(2n − 2)/(2n) for n readings of per-axis noise σ: beyond 8σ² with a
# probability of e^(−16) = 1e-7 at n = 2, less with more; and at least 20° of spread, a field
# turning at ~35 deg/s or more within the block (far beyond any noise, a board's noise model
# off by 2× included).
SPREAD_VAR = 8.0
SPREAD_MIN = 1.0 - math.cos(math.radians(20.0))
ONSET, OF = 2, 4  # intervals in disagreement, of the last OF: inconsistent
CLEAR = 12  # intervals in a row that agree: consistent again (two minutes at 10 s)


@inline
def start_afresh(state: np.ndarray) -> None:
    """Drop the frame, the anchor and the block (the verdicts so far are kept)."""
    state[STATE.gf_t_gyro] = np.nan
    state[STATE.gf_anchor_t] = np.nan
    state[STATE.gf_block_n] = 0.0
    state[STATE.gf_bad] = 0.0


@inline
def _turn(w0: float, w1: float, w2: float, dt: float):
    """The quaternion of a turn at the rate w (rad/s, body axes) for dt seconds."""
    th = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2) * dt
    if th < 1e-9:
        return 1.0, 0.5 * w0 * dt, 0.5 * w1 * dt, 0.5 * w2 * dt
    k = math.sin(0.5 * th) * dt / th
    return math.cos(0.5 * th), k * w0, k * w1, k * w2


@inline
def _rotate(q0, q1, q2, q3, v0, v1, v2):
    """R(q) v: a body vector in the check's frame."""
    c0 = q2 * v2 - q3 * v1
    c1 = q3 * v0 - q1 * v2
    c2 = q1 * v1 - q2 * v0
    return (
        v0 + 2.0 * (q0 * c0 + q2 * c2 - q3 * c1),
        v1 + 2.0 * (q0 * c1 + q3 * c0 - q1 * c2),
        v2 + 2.0 * (q0 * c2 + q1 * c1 - q2 * c0),
    )


@inline
def _angle(a0, a1, a2, b0, b1, b2) -> float:
    """The angle between two vectors, rad (atan2 of |a × b| and a · b: exact at 0 and π)."""
    c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    return math.atan2(math.sqrt(c0 * c0 + c1 * c1 + c2 * c2), a0 * b0 + a1 * b1 + a2 * b2)


@inline
def _drift(alpha: np.ndarray, axis: int, dtemp: float) -> float:
    """α(T) on one axis (hil.physics.sensors.gyro_drift_rad_s, without its array)."""
    top = alpha.shape[0] - 1
    acc = alpha[top, axis]
    for k in range(top - 1, -1, -1):
        acc = acc * dtemp + alpha[k, axis]
    return acc


@jit
def on_gyro(
    state: np.ndarray, settings: np.ndarray, z: np.ndarray, t: float, temp: float, model: ModelArrays
) -> None:
    """A gyro reading the filter used, at mission time ``t``: turn the frame by the mean of its
    calibrated rate and the last one over the time between them."""
    interval = settings[SETTINGS.gyro_field_interval_s]
    dtemp = temp - model.gyro_ref_temp_degc
    r0 = z[0] - _drift(model.gyro_alpha, 0, dtemp)
    r1 = z[1] - _drift(model.gyro_alpha, 1, dtemp)
    r2 = z[2] - _drift(model.gyro_alpha, 2, dtemp)
    w0, w1, w2 = mv3(model.gyro_a, r0, r1, r2)
    dt = t - state[STATE.gf_t_gyro]
    q = STATE.gf_q
    if not (0.0 <= dt <= interval):  # none yet (NaN), a gap, or mission time went back
        start_afresh(state)
        state[q], state[q + 1], state[q + 2], state[q + 3] = 1.0, 0.0, 0.0, 0.0
    else:
        o = STATE.gf_omega
        d = _turn(0.5 * (state[o] + w0), 0.5 * (state[o + 1] + w1), 0.5 * (state[o + 2] + w2), dt)
        p = quat_mul4(state[q], state[q + 1], state[q + 2], state[q + 3], d[0], d[1], d[2], d[3])
        norm = math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2] + p[3] * p[3])
        for j in range(4):
            state[q + j] = p[j] / norm
    state[STATE.gf_t_gyro] = t
    state[STATE.gf_omega], state[STATE.gf_omega + 1], state[STATE.gf_omega + 2] = w0, w1, w2


@jit
def on_mag(
    state: np.ndarray,
    settings: np.ndarray,
    counts: np.ndarray,
    z: np.ndarray,
    t: float,
    x: np.ndarray,
    one: bool,
    model: ModelArrays,
    env: np.ndarray,
) -> None:
    """A magnetometer reading used, at mission time ``t``: into the block, and a complete block
    against the anchor. ``x``: the filter's state, whose hard iron is latched for the
    interval when ``one`` (a single filter; the start-up bank's are the calibration's, zero).
    ``env``: scratch for the field model (estimator.layout.ENV)."""
    interval = settings[SETTINGS.gyro_field_interval_s]
    since_gyro = t - state[STATE.gf_t_gyro]
    if not (0.0 <= since_gyro <= interval):  # no gyro to carry it into the frame
        return
    if state[STATE.gf_block_n] == 0.0:
        if np.isnan(state[STATE.gf_anchor_t]):  # an interval starts: the hard iron for it
            at = model.mag_offset_at
            for j in range(3):
                state[STATE.gf_offset + j] = x[at + j] if one and at >= 0 else 0.0
        state[STATE.gf_block_start] = t
        state[STATE.gf_block_t] = state[STATE.gf_block_var] = 0.0
        for j in range(3):
            state[STATE.gf_block + j] = 0.0
    m, r = model.mag_m, model.r_mag
    d0 = z[0] - model.mag_x0_ut[0] - state[STATE.gf_offset]
    d1 = z[1] - model.mag_x0_ut[1] - state[STATE.gf_offset + 1]
    d2 = z[2] - model.mag_x0_ut[2] - state[STATE.gf_offset + 2]
    b0, b1, b2 = mv3(m, d0, d1, d2)
    norm = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    if not norm > 0.0:
        return
    var = 0.0  # the calibrated field's noise variance, per axis on average: M R Mᵀ's trace / 3
    for i in range(3):
        for j in range(3):
            var += m[i, j] * m[i, j] * r[j]
    q, o = STATE.gf_q, STATE.gf_omega
    d = _turn(state[o], state[o + 1], state[o + 2], since_gyro)
    p = quat_mul4(state[q], state[q + 1], state[q + 2], state[q + 3], d[0], d[1], d[2], d[3])
    u = _rotate(p[0], p[1], p[2], p[3], b0 / norm, b1 / norm, b2 / norm)
    for j in range(3):
        state[STATE.gf_block + j] += u[j]
    state[STATE.gf_block_n] += 1.0
    state[STATE.gf_block_t] += t
    state[STATE.gf_block_var] += var / (3.0 * norm * norm)
    if t - state[STATE.gf_block_start] >= interval / BLOCKS - 1e-9:
        _block_done(state, settings, counts, model, env)


@inline
def _field_inertial(t: float, model: ModelArrays, env: np.ndarray):
    """The model field's direction in the inertial frame at ``t`` (NaN where it has none)."""
    environment_into(
        t, model.orbit, model.pf2eci, model.aero, model.field, model.orbit_table, model.igrf, env
    )
    r0, r1, r2 = env[ENV.r_eci_m], env[ENV.r_eci_m + 1], env[ENV.r_eci_m + 2]
    v0, v1, v2 = env[ENV.v_eci_m_s], env[ENV.v_eci_m_s + 1], env[ENV.v_eci_m_s + 2]
    kr = 1.0 / math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    z0, z1, z2 = r0 * kr, r1 * kr, r2 * kr  # ORB's axes in ECI (hil.physics.orbit.dcm_eci2orb)
    h0, h1, h2 = r1 * v2 - r2 * v1, r2 * v0 - r0 * v2, r0 * v1 - r1 * v0
    kh = 1.0 / math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
    y0, y1, y2 = h0 * kh, h1 * kh, h2 * kh
    x0, x1, x2 = y1 * z2 - y2 * z1, y2 * z0 - y0 * z2, y0 * z1 - y1 * z0
    b = ENV.b_orb_ut
    c0, c1, c2 = env[b], env[b + 1], env[b + 2]
    e0 = x0 * c0 + y0 * c1 + z0 * c2
    e1 = x1 * c0 + y1 * c1 + z1 * c2
    e2 = x2 * c0 + y2 * c1 + z2 * c2
    k = 1.0 / math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    return e0 * k, e1 * k, e2 * k


@inline
def _block_done(
    state: np.ndarray, settings: np.ndarray, counts: np.ndarray, model: ModelArrays, env: np.ndarray
) -> None:
    """A complete block: its mean direction against the anchor's, its own scatter, and at the
    interval's end the verdict."""
    interval = settings[SETTINGS.gyro_field_interval_s]
    n = state[STATE.gf_block_n]
    state[STATE.gf_block_n] = 0.0
    s0, s1, s2 = state[STATE.gf_block], state[STATE.gf_block + 1], state[STATE.gf_block + 2]
    length = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2) / n  # the mean resultant length R̄
    if not length > 0.0:
        return
    tb = state[STATE.gf_block_t] / n
    noise = state[STATE.gf_block_var] / n  # a reading's direction variance, per axis
    scatter = n * (1.0 - length) / (n - 1.0) if n > 1.0 else 0.0
    var = max(noise, scatter) / n  # the mean direction's
    spread = n > 1.0 and 1.0 - length > max(SPREAD_VAR * noise, SPREAD_MIN)
    k = 1.0 / (length * n)
    u0, u1, u2 = s0 * k, s1 * k, s2 * k
    e0, e1, e2 = _field_inertial(tb, model, env)
    anchor_t = state[STATE.gf_anchor_t]
    if np.isnan(anchor_t) or tb - anchor_t > 2.0 * interval:  # the interval's first block
        state[STATE.gf_anchor_t], state[STATE.gf_anchor_var] = tb, var
        a, f = STATE.gf_anchor, STATE.gf_anchor_field
        state[a], state[a + 1], state[a + 2] = u0, u1, u2
        state[f], state[f + 1], state[f + 2] = e0, e1, e2
        state[STATE.gf_bad] = 1.0 if spread else 0.0
        return
    a, f = STATE.gf_anchor, STATE.gf_anchor_field
    theta = _angle(u0, u1, u2, state[a], state[a + 1], state[a + 2])
    turn = _angle(e0, e1, e2, state[f], state[f + 1], state[f + 2])
    dt = tb - anchor_t
    bound = K_SIGMA * math.sqrt(state[STATE.gf_anchor_var] + var)
    bound += settings[SETTINGS.gyro_field_allowance_rad_s] * dt
    if spread or abs(theta - turn) > bound:  # NaN (no field model there): no verdict on it
        state[STATE.gf_bad] = 1.0
    if dt >= interval - 0.5 * interval / BLOCKS:
        _verdict(state, counts)


@inline
def _verdict(state: np.ndarray, counts: np.ndarray) -> None:
    """The interval's end: its verdict into the history and the state; the next block anchors
    the next interval."""
    bad = state[STATE.gf_bad] != 0.0
    counts[COUNTS.gyro_field_disagreements] += 1 if bad else 0
    history = ((int(state[STATE.gf_history]) << 1) | (1 if bad else 0)) & ((1 << OF) - 1)
    state[STATE.gf_history] = history
    state[STATE.gf_agreeing] = 0.0 if bad else state[STATE.gf_agreeing] + 1.0
    ones = 0
    for i in range(OF):
        ones += (history >> i) & 1
    if ones >= ONSET:
        state[STATE.gf_inconsistent] = 1.0
    elif state[STATE.gf_agreeing] >= CLEAR:
        state[STATE.gf_inconsistent] = 0.0
    state[STATE.gf_bad] = 0.0
    state[STATE.gf_anchor_t] = np.nan
