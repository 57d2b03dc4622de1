"""The compiled engine's data layouts, each declared once, by name.

The engine keeps its state in flat float arrays, each laid out by hil.offsets: named tuples
of integer offsets that numba reads as compile-time constants (``state[STATE.t_s]``,
``settings[SETTINGS.gate_nis]``). Growing an array is a line here.

The filter state ``x`` (:data:`X`), the model's flat parameter arrays (:data:`ORBIT`,
:data:`AERO`, :data:`FIELD`) and the model bundle (:class:`ModelArrays`) are declared here
too. Frame kinds, modes and flags are the bus contract's (hil.icd.records); estimate rows
are estimator.rows.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from estimator.rows import N_ROW, P_DIAG
from hil.jit import jit
from hil.offsets import offsets, slices

# The study's filter state: the vector part of the attitude error (relative to the reference
# attitude q_ref) and the body rate ω_B, rad/s. It is always x[0:6]; a filter for real boards
# appends the states a filter file's [estimate] turns on (:func:`state_layout`).
X, N_CORE = offsets("X", att=3, rate=3)
XS = slices(X)
# The augmented states, in this order when on: the gyro bias b_g (rad/s, gyro axes) and the
# magnetometer's hard-iron residual b_m (µT, magnetometer axes), both random walks.
AUGMENTED = ("gyro_bias", "mag_offset")
N_X_MAX = N_CORE + 3 * len(AUGMENTED)

# A row holds P's diagonal over the study's states (estimator.rows): the two grow together.
if P_DIAG.stop - P_DIAG.start != N_CORE:
    raise ImportError(
        f"estimator.rows has {P_DIAG.stop - P_DIAG.start} covariance columns for {N_CORE} states"
    )


class StateLayout(NamedTuple):
    """Where each part of one filter's state lies: ``n`` states, the augmented ones at their
    offsets (−1: not estimated). The compiled step takes the two offsets in ModelArrays."""

    n: int
    gyro_bias_at: int
    mag_offset_at: int

    def has(self, name: str) -> bool:
        return getattr(self, f"{name}_at") >= 0

    def part(self, name: str) -> slice:
        at = X._fields.index(name) * 3 if name in X._fields else getattr(self, f"{name}_at")
        return slice(at, at + 3)


def state_layout(gyro_bias: bool = False, mag_offset: bool = False) -> StateLayout:
    """The state of a filter that estimates these: ``state_layout()`` is the study's six."""
    at, n = {}, N_CORE
    for name, on in zip(AUGMENTED, (gyro_bias, mag_offset), strict=True):
        at[name] = n if on else -1
        n += 3 if on else 0
    return StateLayout(n, at["gyro_bias"], at["mag_offset"])


STUDY_STATE = state_layout()


def x_vector(
    layout: StateLayout = STUDY_STATE, **parts: float | tuple[float, ...] | np.ndarray
) -> np.ndarray:
    """A filter state from its parts by name: ``x_vector(att=qv, rate=omega)``; parts of the
    layout not given (the augmented states) start at zero."""
    x = np.zeros(layout.n)
    for name, value in parts.items():
        x[layout.part(name)] = value
    return x


def x_covariance(layout: StateLayout = STUDY_STATE, **variances: float) -> np.ndarray:
    """A diagonal covariance, one variance for each part of the layout, all of them given:
    ``x_covariance(att=s_q**2, rate=s_w**2)``."""
    names = set(X._fields) | {a for a in AUGMENTED if layout.has(a)}
    if set(variances) != names:
        raise TypeError(f"x_covariance: expected variances for {sorted(names)}, got {sorted(variances)}")
    d = np.zeros(layout.n)
    for name, v in variances.items():
        d[layout.part(name)] = v
    return np.diag(d)


# The estimator's scalars (one flat array, estimator.engine).
STATE, N_STATE = offsets(
    "State",
    t_s=1,  # filter time, mission s (NaN before the first measurement)
    t_init_s=1,  # when the filter started
    last_gyro_s=1,  # mission time of the last gyro / magnetometer measurement (NaN: none)
    last_mag_s=1,
    next_publish_s=1,  # NaN: nothing published yet
    temp_gyro_degc=1,  # latest gyro temperature (NaN: none yet)
    reset=1,  # 1: FLAGS.RESET on the next estimate
    rejected=1,  # 1: FLAGS.MEAS_REJECTED on the next estimate
    implausible=1,  # 1: FLAGS.MEAS_IMPLAUSIBLE on the next estimate
    invalid=1,  # 1: no valid estimate since the state failed its checks (MODE FAULT)
    n_bank=1,  # hypotheses: 0 none yet, 1 tracking, >1 the start-up bank
    t_frame_s=1,  # mission time of the frame handed back to Python
    published=1,  # estimates published so far (their SEQ is this count mod 256)
    rows=1,  # rows and publications written into the current block's outputs
    pubs=1,
    gated_gyro=1,  # measurements in a row the χ² gate turned away, per sensor
    gated_mag=1,
    soft_gyro=1,  # soft resets since a measurement of that sensor last passed the gate
    soft_mag=1,
    stamp_s=1,  # bus stamp of the last measurement used (NaN: none)
    repeats_gyro=1,  # how many readings in a row were the one before, exactly, per sensor
    repeats_mag=1,
    z_gyro=4,  # the last reading (3) and its stamp, per sensor (NaN: none)
    z_mag=4,
    z_gyro_used=4,  # the last reading that passed the checks, and its stamp, per sensor
    z_mag_used=4,
    # The gyro against the field (estimator.consistency): the frame the gyro turns, the hard
    # iron latched for the interval, the block being summed, the interval's anchor, verdicts.
    gf_t_gyro=1,  # mission time of the last gyro reading turned in (NaN: the check starts afresh)
    gf_omega=3,  # its calibrated rate, rad/s, body axes
    gf_q=4,  # the body in the check's frame (scalar first)
    gf_offset=3,  # b_m for the interval, µT
    gf_block=3,  # the block: its unit fields summed in the check's frame, how many, their
    gf_block_n=1,  # mission times and noise variances summed, and when it started
    gf_block_t=1,
    gf_block_var=1,
    gf_block_start=1,
    gf_anchor=3,  # the interval's first block: its mean direction, mean time (NaN: none yet),
    gf_anchor_t=1,  # the mean's variance per axis, and the model field's inertial direction then
    gf_anchor_var=1,
    gf_anchor_field=3,
    gf_bad=1,  # 1: this interval disagrees so far
    gf_history=1,  # the last intervals' verdicts, one bit each (1: disagreed), newest lowest
    gf_agreeing=1,  # intervals in a row that agreed
    gf_inconsistent=1,  # 1: the gyro and the field disagree (FLAGS MEAS_IMPLAUSIBLE, MODE DEGRADED)
    ref_stamp_s=1,  # the latest stamp that followed on from the frames before (NaN: none)
    held_stamp_s=1,  # a sensor frame's stamp that did not, held for the next to confirm
)

# What the engine counts (the keys of the summary's counts, in this order).
COUNTS, N_COUNTS = offsets(
    "Counts",
    gyro_updates=1,
    mag_updates=1,
    late=1,
    saturated_rejected=1,
    saturated_mag=1,  # of those, the magnetometer's (no estimate at all says which sensor)
    non_finite_readings=1,  # readings refused as impossible (MEAS_IMPLAUSIBLE), by reason
    implausible_field=1,
    implausible_gyro_step=1,
    implausible_field_step=1,
    gyro_field_disagreements=1,  # intervals whose field turn in body axes is not the gyro's
    coasted=1,  # predictions to a refused reading's time, the estimate going on on the model
    bad_stamps=1,  # frames stamped NaN or ±inf: dropped
    off_stamps=1,  # sensor frames stamped max_gap_s off the frames before them: dropped
    awaiting_clock=1,
    awaiting_temperature=1,
    estimate_frames_ignored=1,
    clock_jumps=1,
    clock_frames_held=1,
    gated_gyro=1,
    gated_mag=1,
    divergence_resets=1,
    divergence_restarts=1,
    invalid_state_resets=1,  # the state failed valid_state: started again from cold
    gap_resets=1,
    stuck_gyro=1,
    stuck_mag=1,
    obc_time_ignored=1,
    faults_published=1,  # ATT_STATUS alone, MODE FAULT
)
COUNT_NAMES: tuple[str, ...] = COUNTS._fields

# The service's settings, from the filter file's [service] and the start-up covariance.
SETTINGS, _ = offsets(
    "Settings",
    publish_period_s=1,
    stale_timeout_s=1,
    track_sigma_deg=1,
    late_tolerance_s=1,
    saturated_gyro_rad_s=1,
    saturated_mag_ut=1,
    gyro_ref_temp_degc=1,
    gate_nis=1,
    reset_after_gated=1,
    max_gap_s=1,
    stuck_after=1,
    clock_mode=1,  # CLOCK_MODES: which clock maps a frame's stamp to mission time
    obc_wait_s=1,  # auto: bus seconds after the first sensor frame to wait for an OBC_TIME
    mission_start_s=1,  # the bus clock: the mission time of the first sensor frame
    min_field_ut=1,  # the calibrated field's magnitude a working magnetometer can read
    max_field_ut=1,
    max_gyro_step_rad_s=1,  # the most two readings 0.1 s apart can differ by (0: no check)
    max_field_step_ut=1,
    gyro_field_interval_s=1,  # the gyro against the field over this (0: no check)
    gyro_field_allowance_rad_s=1,  # the disagreement rate a bias the calibration misses may give
    p0_diag=N_X_MAX,  # the start-up covariance's diagonal (a divergence reset's P), n used
    p_max_diag=N_X_MAX,  # the largest variance of each state a valid estimate can have
)


# The clock a run ended up with (CLOCK.source; 0: none yet); [service] clock chooses how.
CLOCK_SOURCES = ("none", "obc", "bus")

# The clock map: a header, then the last W OBC_TIME stamps and the last W mission times.
CLOCK, CLOCK_HEADER = offsets(
    "Clock",
    source=1,  # index in CLOCK_SOURCES
    first_sensor_stamp_s=1,  # the stamp of the first sensor frame (NaN: none yet)
    n=1,  # points in the window
    head=1,  # where the next one goes
    ref_stamp_s=1,  # the fit: mission time = offset + rate (stamp − ref)
    offset_s=1,
    rate=1,
    last_mission_s=1,
    held_stamp_s=1,  # a frame held back as off the fit (NaN: none)
    held_mission_s=1,
    holds=1,  # frames held in a row
)

# The model's flat parameter arrays (built by estimator.model, read by estimator.kernel).
ORBIT, _ = offsets(
    "Orbit",
    a_m=1,
    e=1,
    n_rad_s=1,
    m0_rad=1,
    mu_m3_s2=1,
    circular=1,
    r_earth_m=1,
    tabled=1,  # 1: r, v, a from ModelArrays.orbit_table (a TLE by SGP4), not Kepler's elements
    table_t0_s=1,
    table_step_s=1,
)
ORBIT_TABLE, N_ORBIT_TABLE = offsets("OrbitTable", r_m=3, v_m_s=3, a_m_s2=3)  # a row, in TEME
AERO, _ = offsets(
    "Aero", cd_area_m2=1, rho0_kg_m3=1, h0_m=1, scale_height_m=1, r_cp_b_m=3, gravity_gradient=1
)
FIELD, _ = offsets(
    "Field", b0_t=1, k=3, tilted=1, gmst0_rad=1, r_ref_m=1, igrf=1, degree=1, earth_rate_rad_s=1
)


# The environment at a time (estimator.environment): the orbital frame's rate and the orbit's
# velocity in ORB, n² = μ/r³, the air density, the field in ORB, and r, v in ECI.
ENV, N_ENV = offsets("Env", omega_orb=3, n2=1, v_orb=3, rho_kg_m3=1, b_orb_ut=3, r_eci_m=3, v_eci_m_s=3)


class ModelArrays(NamedTuple):
    """Everything the filter step needs of the model, as numba takes it (one bundle)."""

    orbit: np.ndarray  # ORBIT
    pf2eci: np.ndarray  # perifocal → ECI, 3×3
    field: np.ndarray  # FIELD
    orbit_table: np.ndarray  # rows ORBIT_TABLE every ORBIT.table_step_s (0 rows: Kepler)
    igrf: np.ndarray  # hil.physics.igrf.PLANES (zeros: a dipole)
    max_step_s: float  # RK4 step bound
    inertia: np.ndarray  # kg m², 3×3
    inertia_inv: np.ndarray
    aero: np.ndarray  # AERO
    q_diag_per_s: np.ndarray  # process noise densities, one per state
    mag_m_inv: np.ndarray  # magnetometer M⁻¹, 3×3
    mag_m: np.ndarray  # its M: the calibrated field B_B = M (m − x0)
    mag_x0_ut: np.ndarray  # its zero offset, µT
    r_mag: np.ndarray  # diagonal of R for one magnetometer frame, µT²
    gyro_a_inv: np.ndarray  # gyro A⁻¹, 3×3
    gyro_a: np.ndarray  # its A: the calibrated rate ω_B = A (ω_gyro − α(T))
    gyro_alpha: np.ndarray  # drift polynomial coefficients, rad/s
    gyro_ref_temp_degc: float
    r_gyro: np.ndarray  # diagonal of R for one gyro frame, (rad/s)²
    gyro_bias_at: int  # StateLayout: where b_g and b_m lie in x (−1: not estimated)
    mag_offset_at: int


# The rows of Workspace.vecs, and the measurement row's parts; VEC_CHECK: the environment for
# estimator.consistency, outside the filter step.
VEC_ENV_MID, VEC_ENV_END, VEC_MEAS, VEC_CHECK = 0, 1, 2, 3
MEAS, _ = offsets("Meas", hx=3, nu=3, drift=3)


class Workspace(NamedTuple):
    """Scratch of one filter step (new_workspace; its use: estimator.kernel), reused so that the
    per-frame path allocates nothing."""

    mats: np.ndarray  # (9, n, n), n the filter's states
    dyn: np.ndarray  # (5, 6, 6): the study's states' prediction (Φ and its products)
    vecs: np.ndarray  # (4, N_ENV)


@jit
def new_workspace(n: int = N_CORE) -> Workspace:
    return Workspace(np.zeros((9, n, n)), np.zeros((5, N_CORE, N_CORE)), np.zeros((4, N_ENV)))


class Bank(NamedTuple):
    """The bank of hypotheses: the first ``state[STATE.n_bank]`` rows of each array (one row
    once the attitude is known), each filter stepped in place by the engine."""

    xs: np.ndarray  # (m, n) states
    ps: np.ndarray  # (m, n, n) covariances
    qs: np.ndarray  # (m, 4) reference attitudes
    scores: np.ndarray  # (m,) −2 log-likelihood of the magnetometer innovations
    nus: np.ndarray  # (m, 3) last innovation
    niss: np.ndarray  # (m, 2) last NIS and log det S


def new_bank(m: int, n: int = N_CORE) -> Bank:
    return Bank(
        np.zeros((m, n)),
        np.zeros((m, n, n)),
        np.zeros((m, 4)),
        np.zeros(m),
        np.zeros((m, 3)),
        np.zeros((m, 2)),
    )


class Outputs(NamedTuple):
    """What one call of the engine writes, for a block of n frames."""

    rows: np.ndarray  # (n, N_ROW) estimate rows (estimator.rows)
    pub_rows: np.ndarray  # (n,) the rows published, by index
    pub_frames: np.ndarray  # (n,) the frame each publication is stamped with
    pub_faults: np.ndarray  # (n,) FLAGS of a FAULT publication (no row: pub_rows −1), else 0
    frame_t: np.ndarray  # (n,) mission time of each measurement used (NaN for other frames)


def new_outputs(n: int) -> Outputs:
    return Outputs(
        np.empty((n, N_ROW)),
        np.empty(n, dtype=np.int64),
        np.empty(n, dtype=np.int64),
        np.zeros(n, dtype=np.int64),
        np.full(n, np.nan),
    )
