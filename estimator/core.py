"""The estimator's stateful shell: decoded records in, estimates and estimate frames out.

One :class:`Estimator` serves the live service, replay, the demo and the tuner
alike; it does no I/O. It maps each frame's timestamp to mission time through the
OBC_TIME frames, predicts the filter to that sample time, updates it with the rows
that frame carries (gyro or magnetometer), and publishes ATT_* records at the
configured rate. Rows of the estimate history go, a block at a time, to the
``sinks`` it is given.

The per-frame work is compiled (estimator.engine) and takes frames one at a time
(:meth:`Estimator.process`, the live service) or a decoded block at a time
(:meth:`Estimator.process_block`, replay); this class keeps what is better said in
Python: the start-up bank of hypotheses and the choice between them, warm starts
and restarts.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from estimator import clock, engine, kernel, outputs
from estimator.layout import (
    CLOCK,
    CLOCK_SOURCES,
    COUNT_NAMES,
    N_COUNTS,
    N_X_MAX,
    SETTINGS,
    STATE,
    Bank,
    new_bank,
    new_outputs,
    new_workspace,
    x_covariance,
    x_vector,
)
from estimator.model import FilterModel
from estimator.published import Estimates
from hil.config.filter import CLOCK_MODES, FilterConfig
from hil.icd.records import MAX_SIGNALS, Kind
from hil.offsets import flat_array
from hil.physics.quaternion import quat_mul

# A reading at the end of its frame's range (ICD: ±2 rad/s, ±163.84 µT, one step short of
# the end) is saturated: the true value lies somewhere beyond it, so it is not used.
SATURATED_GYRO_RAD_S, SATURATED_MAG_UT = 2.0 - 2.0**-14, 163.835

RowSink = Callable[[np.ndarray], None]  # takes a block of rows, one per filter step


def clock_line(info: dict[str, object], obc_wait_s: float) -> str:
    """:meth:`Estimator.clock_info` in words, for the one line a run says about its clock."""
    if info["source"] == "obc":
        return "clock: mission time from the OBC_TIME frames"
    if info["source"] == "bus":
        return (
            f"clock: no OBC_TIME within {obc_wait_s:g} s of the first sensor frame: mission time "
            f"from the bus timestamps, the first sensor frame (stamp {info['first_sensor_stamp_s']:.6f} s) "
            f"at mission time {info['mission_start_s']:g} s"
        )
    return "clock: none yet (no sensor frame with a clock to map it)"


class ClockMap:
    """Mission time from a frame timestamp: a line fitted to the recent OBC_TIME frames
    (estimator.clock.clock_add), over the array the compiled loop reads."""

    def __init__(self, window: int) -> None:
        self.array = clock.new_clock(window)

    @property
    def ready(self) -> bool:
        return self.source != "none"

    @property
    def source(self) -> str:
        """Which clock maps stamps to mission time: "obc", "bus", or "none" yet."""
        return CLOCK_SOURCES[int(self.array[CLOCK.source])]

    @property
    def first_sensor_stamp_s(self) -> float | None:
        t = self.array[CLOCK.first_sensor_stamp_s]
        return None if math.isnan(t) else float(t)

    def clear(self) -> None:
        clock.clock_clear(self.array)

    def add(self, timestamp_s: float, mission_time_s: float) -> None:
        clock.clock_add(self.array, timestamp_s, mission_time_s)

    def mission_time(self, timestamp_s: float) -> float:
        return float(clock.clock_time(self.array, timestamp_s))


@dataclass
class Hypothesis:
    """One filter of the start-up bank (a single one once the attitude is known): views of
    the bank's arrays, which the compiled loop steps in place."""

    x: np.ndarray
    p: np.ndarray
    q_ref: np.ndarray
    score: float = 0.0
    last_nu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    last_nis: float = 0.0


@dataclass(frozen=True)
class WarmStart:
    """Start from a known estimate (as after a reset with a recent one)."""

    t_s: float
    q_orb2b: np.ndarray
    omega_b_rad_s: np.ndarray
    sigma_att_deg: float
    sigma_rate_rad_s: float
    study_state: bool = False  # start as the study's filter: qv the attitude's own vector part, no reference


def quat_between(u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The smallest rotation q with R(q) u = w (unit vectors), scalar first."""
    d = float(u @ w)
    if d < -1 + 1e-9:  # opposite: any perpendicular axis
        axis = np.cross(u, [1.0, 0, 0]) if abs(u[0]) < 0.9 else np.cross(u, [0, 1.0, 0])
        return np.concatenate(([0.0], axis / np.linalg.norm(axis)))
    q = np.concatenate(([1.0 + d], np.cross(u, w)))
    return q / np.linalg.norm(q)


class Estimator:
    def __init__(
        self,
        cfg: FilterConfig,
        model: FilterModel | None = None,
        *,
        warm_start: WarmStart | None = None,
        sinks: list[RowSink] | None = None,
    ) -> None:
        self.cfg = cfg
        self.model = model or FilterModel.from_config(cfg)
        # The bundles the engine takes, as plain tuples (estimator.engine.run_block says why).
        self._model_fields = tuple(self.model.arrays())
        self.warm_start = warm_start
        self.sinks = sinks or []
        self.clock = ClockMap(cfg.service.clock_window)
        self.state = engine.new_state()
        self._counts = np.zeros(N_COUNTS, dtype=np.int64)
        self._py_counts: Counter[str] = Counter()
        sv = cfg.service
        layout = self.model.layout
        p0 = np.zeros(N_X_MAX)
        p0[: layout.n] = np.diag(self._start_p())
        p_max = np.full(N_X_MAX, np.inf)
        p_max[: layout.n] = np.diag(self._largest_p(sv.max_field_ut))
        self.settings = flat_array(
            SETTINGS,
            publish_period_s=1.0 / sv.publish_rate_hz,
            stale_timeout_s=sv.stale_timeout_s,
            track_sigma_deg=sv.track_sigma_deg,
            late_tolerance_s=sv.late_tolerance_s,
            saturated_gyro_rad_s=SATURATED_GYRO_RAD_S,
            saturated_mag_ut=SATURATED_MAG_UT,
            gyro_ref_temp_degc=self.model.gyro_ref_temp_degc,
            gate_nis=sv.gate_nis,
            reset_after_gated=sv.reset_after_gated,
            max_gap_s=sv.max_gap_s,
            stuck_after=sv.stuck_after,
            clock_mode=CLOCK_MODES.index(sv.clock),
            obc_wait_s=sv.obc_wait_s,
            mission_start_s=sv.mission_start_s,
            min_field_ut=sv.min_field_ut,
            max_field_ut=sv.max_field_ut,
            max_gyro_step_rad_s=sv.max_gyro_step_rad_s,
            max_field_step_ut=sv.max_field_step_ut,
            gyro_field_interval_s=sv.gyro_field_interval_s,
            gyro_field_allowance_rad_s=math.radians(sv.gyro_field_allowance_deg_s),
            p0_diag=p0,
            p_max_diag=p_max,
        )
        self._model_arrays = self.model.arrays()
        self._work = new_workspace(layout.n)
        # The bank of hypotheses, the first state[STATE.n_bank] rows of its arrays.
        self._bank = new_bank(max(1, cfg.init.hypotheses), layout.n)
        self._bank_fields, self._work_fields = tuple(self._bank), tuple(self._work)
        self._pending_gyro: np.ndarray | None = None
        self._pending_mag: np.ndarray | None = None
        self._first_mag_t_s: float | None = None  # mission time of the first pending MAG_FIELD

    def set_saturation(self, gyro_rad_s: float, mag_ut: float) -> None:
        """The magnitudes beyond which a bus's gyro and magnetometer readings may have been
        clipped (its profile's signal ranges; the ICD's by default): such a reading is not used."""
        self.settings[SETTINGS.saturated_gyro_rad_s] = gyro_rad_s
        self.settings[SETTINGS.saturated_mag_ut] = mag_ut

    def without_mission_clock(self) -> None:
        """A bus that carries no mission-time message: ``auto`` takes the bus stamps at once
        instead of waiting ``obc_wait_s`` for one (``obc``, asked for, still waits)."""
        if self.settings[SETTINGS.clock_mode] == clock.MODE_AUTO:
            self.settings[SETTINGS.clock_mode] = clock.MODE_BUS

    def assume_gyro_temperature(self) -> None:
        """A bus that does not carry the gyro's temperature: the gyro is used at once, its
        drift taken at the calibration's reference temperature (no drift term)."""
        self.state[STATE.temp_gyro_degc] = self.model.gyro_ref_temp_degc

    # ------------------------------------------------------------------ views

    @property
    def counts(self) -> Counter[str]:
        out = Counter({k: int(v) for k, v in zip(COUNT_NAMES, self._counts, strict=True) if v})
        return out + self._py_counts

    @property
    def t_s(self) -> float | None:
        """The filter's time (mission seconds), None before it starts."""
        t = self.state[STATE.t_s]
        return None if math.isnan(t) else float(t)

    @property
    def temp_gyro_degc(self) -> float | None:
        t = self.state[STATE.temp_gyro_degc]
        return None if math.isnan(t) else float(t)

    def clock_info(self) -> dict[str, object]:
        """Which clock gave mission time (the summary's ``clock``), with what it needs to say so."""
        source = self.clock.source
        info: dict[str, object] = {"source": source}
        if source == "bus":
            info["mission_start_s"] = self.cfg.service.mission_start_s
            info["first_sensor_stamp_s"] = self.clock.first_sensor_stamp_s
        return info

    @property
    def last_field_ut(self) -> float | None:
        """|m| of the last magnetometer reading not saturated, used or refused (None before one)."""
        z = self.state[STATE.z_mag : STATE.z_mag + 3]
        return None if np.isnan(z).any() else float(np.linalg.norm(z))

    @property
    def published(self) -> int:
        return int(self.state[STATE.published])

    @property
    def bank(self) -> list[Hypothesis]:
        """The hypotheses, best first once chosen between (views: they follow the filter)."""
        n = int(self.state[STATE.n_bank])
        return [
            Hypothesis(
                self._bank.xs[h],
                self._bank.ps[h],
                self._bank.qs[h],
                float(self._bank.scores[h]),
                self._bank.nus[h],
                float(self._bank.niss[h, 0]),
            )
            for h in range(n)
        ]

    def _set_bank(self, hypotheses: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> None:
        for h, (x, p, q) in enumerate(hypotheses):
            self._bank.xs[h], self._bank.ps[h], self._bank.qs[h] = x, p, q
        self._bank.scores[:] = self._bank.nus[:] = self._bank.niss[:] = 0.0
        self.state[STATE.n_bank] = len(hypotheses)

    def _keep(self, kept: list[int]) -> None:
        """Keep these hypotheses, in this order."""
        for a in self._bank:
            a[: len(kept)] = a[kept]
        self.state[STATE.n_bank] = len(kept)

    def warm_up(self) -> None:
        """Compile (or load from the cache) everything the estimator calls, before any frame
        arrives: a live service must not spend its first frame's deadline in the compiler."""
        self.process_block(np.full(1, -1, dtype=np.int64), np.zeros(1), np.zeros((1, MAX_SIGNALS)))
        self.model.field_orb_ut(0.0)
        self.model.calibrated_gyro_rad_s(np.zeros(3), 20.0)
        x, q = np.zeros(self.model.layout.n), np.array([1.0, 0.0, 0.0, 0.0])
        kernel.attitude(x, q)
        state = self.state.copy()
        state[STATE.n_bank] = 1
        bank = Bank(*(a.copy() for a in self._bank))
        bank.qs[0] = q
        outputs.emit(
            state, self.settings, 0.0, int(Kind.MAG_FIELD), 0, bank, self._model_arrays, new_outputs(1)
        )

    # ------------------------------------------------------------------ inputs

    def process_block(self, kinds: np.ndarray, stamps_s: np.ndarray, values: np.ndarray) -> Estimates:
        """Take a block of decoded frames (kind: hil.icd.records.Kind, −1 for a frame not to
        use; frame timestamps; signal values, n×MAX_SIGNALS) and return what it produced."""
        n = len(kinds)
        out = new_outputs(n)
        st = self.state
        st[STATE.rows] = st[STATE.pubs] = 0
        first_seq = self.published
        i = 0
        while i < n:
            i, need = engine.run_block(
                i,
                kinds,
                stamps_s,
                values,
                st,
                self.clock.array,
                self._counts,
                self.settings,
                self._bank_fields,
                self._model_fields,
                self._work_fields,
                tuple(out),
            )
            if need == engine.DONE:
                break
            t = float(st[STATE.t_frame_s])
            if need == engine.NEED_RESTART:
                self._restart()  # then the same OBC_TIME frame again, into the cleared clock
            elif need == engine.NEED_RESET:  # the filter diverged: start again from the next measurements
                self._pending_gyro = self._pending_mag = self._first_mag_t_s = None
                self.warm_start = None  # a warm start belongs to the first start only
            elif need == engine.NEED_INIT:
                if not self._initialise(t, int(kinds[i]), values[i, :3].copy()):
                    outputs.emit_fault(
                        st, self.settings, self._counts, t, i, out
                    )  # if no estimate since a fault
                    i += 1  # else the same frame again, now with a filter
            else:  # NEED_SELECT: the bank has taken a magnetometer update
                self._select(t)
                outputs.emit(st, self.settings, t, int(kinds[i]), i, self._bank, self._model_arrays, out)
                i += 1
        m, k = int(st[STATE.rows]), int(st[STATE.pubs])
        est = Estimates(
            out.rows[:m],
            out.pub_rows[:k],
            stamps_s[out.pub_frames[:k]],
            first_seq,
            out.frame_t,
            out.pub_faults[:k],
        )
        if m:
            for sink in self.sinks:
                sink(est.rows)
        return est

    def _restart(self) -> None:
        """Mission time went backwards (the boards or the OBC restarted): start afresh."""
        self._py_counts["restarts"] += 1
        self.clock.clear()
        st = self.state
        st[
            [
                STATE.t_s,
                STATE.t_init_s,
                STATE.last_gyro_s,
                STATE.last_mag_s,
                STATE.next_publish_s,
                STATE.stamp_s,
            ]
        ] = np.nan
        st[STATE.n_bank] = 0
        self._pending_gyro = self._pending_mag = self._first_mag_t_s = None
        self.warm_start = None  # a warm start belongs to the first run only

    # ------------------------------------------------------------------ filter

    def _initialise(self, t: float, kind: int, z: np.ndarray) -> bool:
        if self.warm_start is not None:
            ws = self.warm_start
            if t < ws.t_s:
                self._py_counts["before_warm_start"] += 1
                return False
            q = np.asarray(ws.q_orb2b, float) / np.linalg.norm(ws.q_orb2b)
            q = -q if q[0] < 0 else q
            s_q = math.sin(math.radians(ws.sigma_att_deg) / 2)
            p = self._covariance(s_q**2, ws.sigma_rate_rad_s**2)
            w = np.asarray(ws.omega_b_rad_s, float)
            layout = self.model.layout
            if ws.study_state:
                x = x_vector(layout, att=q[1:4], rate=w)
                self._set_bank([(x, p, np.array([1.0, 0.0, 0.0, 0.0]))])
            else:
                self._set_bank([(x_vector(layout, att=np.zeros(3), rate=w), p, q)])
            t0 = ws.t_s
        else:
            if kind == Kind.GYRO_RATE:
                self._pending_gyro = z
            else:
                self._pending_mag = z
                self._first_mag_t_s = t if self._first_mag_t_s is None else self._first_mag_t_s
            if self._pending_mag is None or (
                self._pending_gyro is None and t - self._first_mag_t_s < self.cfg.init.mag_only_after_s
            ):
                self._py_counts["awaiting_both_sensors"] += 1
                return False
            if self._pending_gyro is None:
                self._py_counts["magnetometer_only_starts"] += 1
            self._set_bank(self._cold_bank(t))
            t0 = t
        st = self.state
        st[STATE.t_s] = st[STATE.t_init_s] = t0
        st[STATE.reset] = 1.0
        self._py_counts["initialisations"] += 1
        return True

    def _start_p(self, sigma_rate_rad_s: float | None = None) -> np.ndarray:
        """A cold start's covariance: half the spacing of the hypotheses about the field, and
        the rate's 1-σ given (default [init] sigma_rate_rad_s, about a gyro reading)."""
        s_q = math.sin(min(math.pi / 2, math.pi / self.cfg.init.hypotheses) / 2)
        return self._covariance(s_q**2, (sigma_rate_rad_s or self.cfg.init.sigma_rate_rad_s) ** 2)

    def _largest_p(self, max_field_ut: float) -> np.ndarray:
        """The variances beyond which an estimate says nothing (checks.valid_state): the
        attitude error's vector part is at most 1, the rate and a gyro bias at most the gyro's
        range, a hard iron at most the largest field a magnetometer can read as plausible."""
        return self._p_diag(1.0, SATURATED_GYRO_RAD_S**2, SATURATED_GYRO_RAD_S**2, max_field_ut**2)

    def _covariance(self, var_att: float, var_rate: float) -> np.ndarray:
        """A start's covariance: these attitude and rate variances, and the augmented states'
        from the filter file's [init] (they always start at zero)."""
        init = self.cfg.init
        return self._p_diag(var_att, var_rate, init.sigma_gyro_bias_rad_s**2, init.sigma_mag_offset_ut**2)

    def _p_diag(self, att: float, rate: float, gyro_bias: float, mag_offset: float) -> np.ndarray:
        """A covariance of this filter's layout with these variances, the augmented states'
        only where the layout has them."""
        layout = self.model.layout
        extra = {
            name: var
            for name, var in (("gyro_bias", gyro_bias), ("mag_offset", mag_offset))
            if layout.has(name)
        }
        return x_covariance(layout, att=att, rate=rate, **extra)

    def _cold_bank(self, t: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Hypotheses that all explain the first field measurement, spread about its axis; the
        rate from the first gyro reading, or from zero with the magnetometer alone."""
        m = self.model
        assert self._pending_mag is not None
        b_body = m.calibrated_mag_ut(self._pending_mag)
        b_orb = m.field_orb_ut(t)
        u = b_body / np.linalg.norm(b_body)
        q_align = quat_between(u, b_orb / np.linalg.norm(b_orb))  # R(q) b̂_B = b̂_orb
        n = self.cfg.init.hypotheses
        if self._pending_gyro is None:
            omega, p0 = np.zeros(3), self._start_p(self.cfg.init.mag_only_sigma_rate_rad_s)
        else:
            temp = self.temp_gyro_degc if self.temp_gyro_degc is not None else m.gyro_ref_temp_degc
            omega, p0 = m.calibrated_gyro_rad_s(self._pending_gyro, temp), self._start_p()
        bank = []
        for k in range(n):
            phi = 2 * math.pi * k / n
            about_field = np.concatenate(([math.cos(phi / 2)], math.sin(phi / 2) * u))
            q = quat_mul(q_align, about_field)
            bank.append((x_vector(m.layout, att=np.zeros(3), rate=omega), p0, q))
        return bank

    def _select(self, t: float) -> None:
        """Thin the start-up bank: merge hypotheses that agree, then keep a clear winner.

        Scores are −2 log-likelihoods of the magnetometer innovations since the start,
        Σ (νᵀS⁻¹ν + log det S): a margin of m between the best and the next means a
        likelihood ratio of e^(m/2). Hypotheses further than ``prune_margin`` behind the
        best are dropped as soon as ``prune_after_s`` has passed; the winner is kept once
        it leads the next by ``select_margin`` after ``select_after_s``.
        """
        n = int(self.state[STATE.n_bank])
        scores = self._bank.scores
        # +inf: failed checks.valid_state (checks.bank_valid leaves at least one)
        order = [int(h) for h in np.argsort(scores[:n], kind="stable") if np.isfinite(scores[h])]
        attitudes = {h: kernel.attitude(self._bank.xs[h], self._bank.qs[h]) for h in order}
        kept: list[int] = []
        for h in order:
            if all(abs(attitudes[h] @ attitudes[k]) < math.cos(math.radians(3.0) / 2) for k in kept):
                kept.append(h)
        age = t - float(self.state[STATE.t_init_s])
        init = self.cfg.init
        if age >= init.prune_after_s:  # drop the hopeless early: each one costs a whole filter
            best = scores[kept[0]]
            kept = [h for h in kept if scores[h] - best <= init.prune_margin]
        if len(kept) > 1 and age >= init.select_after_s:
            clear = scores[kept[1]] - scores[kept[0]] > init.select_margin
            if clear or age >= init.select_by_s:
                kept = kept[:1]
                self.state[STATE.reset] = 1.0
                self._py_counts["hypothesis_selected"] += 1
        if len(kept) == 1 and self._py_counts["hypothesis_selected"] == 0:
            self.state[STATE.reset] = 1.0
            self._py_counts["hypothesis_selected"] += 1
        self._keep(kept)

    @property
    def best(self) -> Hypothesis:
        """The hypothesis the estimate reports (the lowest −2 log-likelihood)."""
        n = int(self.state[STATE.n_bank])
        return self.bank[outputs.best_index(n, self._bank.scores)]
