"""The estimator's stateful shell: decoded records in, estimates and estimate frames out.

One :class:`Estimator` serves the live service, replay and the demo alike; it
does no I/O. It maps each frame's timestamp to mission time through the OBC_TIME
frames, predicts the filter to that sample time, updates it with the rows that
frame carries (gyro or magnetometer), and publishes ATT_* records at the
configured rate. Rows of the estimate history go to the ``sinks`` it is given.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from estimator import kernel
from estimator.config import FilterConfig
from estimator.model import FilterModel
from hil.codec import (
    AttQuat,
    AttRate,
    AttStatus,
    Flags,
    GyroHk,
    GyroRate,
    MagField,
    MagHk,
    Mode,
    ObcTime,
    Record,
)
from hil.quaternion import quat_mul

ROW_FIELDS = (
    "t_s", "kind", "q0", "q1", "q2", "q3", "omega_x_rad_s", "omega_y_rad_s", "omega_z_rad_s",
    "sigma_att_deg", "sigma_rate_rad_s",
    "p_q1", "p_q2", "p_q3", "p_wx", "p_wy", "p_wz",
    "nu_x", "nu_y", "nu_z", "nis", "mode", "flags", "hypotheses",
)  # fmt: skip
KIND_GYRO, KIND_MAG = 0, 1
# A reading at the end of its frame's range (ICD: ±2 rad/s, ±163.84 µT, one step short of
# the end) is saturated: the true value lies somewhere beyond it, so it is not used.
SATURATED_AT = {KIND_GYRO: 2.0 - 2.0**-14, KIND_MAG: 163.835}


class ClockMap:
    """Mission time from a frame timestamp: a line fitted to the recent OBC_TIME frames.

    Offset and rate are both fitted, so the estimator needs no shared clock with the
    boards, and a bus running faster or slower than real time is followed.
    """

    def __init__(self, window: int) -> None:
        self._stamps: deque[float] = deque(maxlen=window)
        self._mission: deque[float] = deque(maxlen=window)
        self._ref = 0.0
        self._offset = 0.0
        self._rate = 1.0

    @property
    def ready(self) -> bool:
        return bool(self._stamps)

    @property
    def last_mission_time_s(self) -> float | None:
        return self._mission[-1] if self._mission else None

    def clear(self) -> None:
        self._stamps.clear()
        self._mission.clear()

    def add(self, timestamp_s: float, mission_time_s: float) -> None:
        self._stamps.append(timestamp_s)
        self._mission.append(mission_time_s)
        ts = np.fromiter(self._stamps, float)
        ms = np.fromiter(self._mission, float)
        self._ref = ts[-1]
        dts = ts - self._ref
        if len(ts) >= 2 and np.ptp(dts) > 0:
            self._rate, self._offset = np.polyfit(dts, ms, 1)
        else:
            self._rate, self._offset = 1.0, ms[-1] - dts[-1]

    def mission_time(self, timestamp_s: float) -> float:
        return float(self._offset + self._rate * (timestamp_s - self._ref))


@dataclass
class Hypothesis:
    """One filter of the start-up bank (a single one once the attitude is known)."""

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


def sigma_att_deg(p: np.ndarray) -> float:
    """Per-axis RMS 1-σ attitude uncertainty: rotation angle ≈ 2 |δqv|."""
    return math.degrees(2.0 * math.sqrt(max(0.0, (p[0, 0] + p[1, 1] + p[2, 2]) / 3.0)))


def sigma_rate_rad_s(p: np.ndarray) -> float:
    return math.sqrt(max(0.0, (p[3, 3] + p[4, 4] + p[5, 5]) / 3.0))


class Estimator:
    def __init__(
        self,
        cfg: FilterConfig,
        model: FilterModel | None = None,
        *,
        warm_start: WarmStart | None = None,
        sinks: list[Callable[[tuple[float, ...]], None]] | None = None,
    ) -> None:
        self.cfg = cfg
        self.model = model or FilterModel.from_config(cfg)
        self._step_args = self.model.step_args()
        self.warm_start = warm_start
        self.sinks = sinks or []
        self.clock = ClockMap(cfg.service.clock_window)
        self.counts: Counter[str] = Counter()
        self.bank: list[Hypothesis] = []
        self.t_s: float | None = None  # the filter's time (mission seconds)
        self.t_init_s: float | None = None
        self.temp_gyro_degc: float | None = None
        self._last_gyro_s: float | None = None
        self._last_mag_s: float | None = None
        self._pending_gyro: np.ndarray | None = None
        self._pending_mag: np.ndarray | None = None
        self._next_publish_s: float | None = None
        self._publish_period_s = 1.0 / cfg.service.publish_rate_hz
        self._seq = 0
        self._reset_flag = False
        self._rejected_flag = False
        self.published = 0

    # ------------------------------------------------------------------ inputs

    def process(self, rec: Record) -> list[Record]:
        """Take one decoded record; return the estimate records to publish now (maybe none)."""
        if isinstance(rec, GyroRate):
            return self._measurement(rec.timestamp_s, KIND_GYRO, np.array(rec.rate_rad_s))
        if isinstance(rec, MagField):
            return self._measurement(rec.timestamp_s, KIND_MAG, np.array(rec.field_ut))
        if isinstance(rec, ObcTime):
            last = self.clock.last_mission_time_s
            if last is not None and rec.mission_time_s < last - 1e-3:  # the boards restarted
                self._restart()
            self.clock.add(rec.timestamp_s, rec.mission_time_s)
        elif isinstance(rec, GyroHk):
            self.temp_gyro_degc = rec.temp_degc
        elif isinstance(rec, MagHk):
            pass  # the magnetometer's model has no temperature term
        else:
            self.counts["estimate_frames_ignored"] += 1
        return []

    def _measurement(self, timestamp_s: float, kind: int, z: np.ndarray) -> list[Record]:
        if not self.clock.ready:
            self.counts["awaiting_clock"] += 1
            return []
        if max(abs(z[0]), abs(z[1]), abs(z[2])) >= SATURATED_AT[kind] - 1e-9:
            self.counts["saturated_rejected"] += 1
            self._rejected_flag = True
            return []
        t = self.clock.mission_time(timestamp_s)
        if kind == KIND_GYRO:
            if self.temp_gyro_degc is None:
                self.counts["awaiting_temperature"] += 1
                return []
            self._last_gyro_s = t
        else:
            self._last_mag_s = t
        if not self.bank and not self._initialise(t, kind, z):
            return []
        assert self.t_s is not None
        if t < self.t_s - self.cfg.service.late_tolerance_s:
            self.counts["late"] += 1
            return []
        self._step(max(t, self.t_s), kind, z)
        return self._maybe_publish(timestamp_s)

    def _restart(self) -> None:
        """Mission time went backwards (the boards or the OBC restarted): start afresh."""
        self.counts["restarts"] += 1
        self.clock.clear()
        self.bank = []
        self.t_s = self.t_init_s = None
        self._last_gyro_s = self._last_mag_s = None
        self._pending_gyro = self._pending_mag = None
        self._next_publish_s = None
        self.warm_start = None  # a warm start belongs to the first run only

    # ------------------------------------------------------------------ filter

    def _initialise(self, t: float, kind: int, z: np.ndarray) -> bool:
        if self.warm_start is not None:
            ws = self.warm_start
            if t < ws.t_s:
                self.counts["before_warm_start"] += 1
                return False
            q = np.asarray(ws.q_orb2b, float) / np.linalg.norm(ws.q_orb2b)
            q = -q if q[0] < 0 else q
            s_q = math.sin(math.radians(ws.sigma_att_deg) / 2)
            p = np.diag([s_q**2] * 3 + [ws.sigma_rate_rad_s**2] * 3)
            if ws.study_state:
                x = np.concatenate((q[1:4], ws.omega_b_rad_s))
                self.bank = [Hypothesis(x, p, np.array([1.0, 0.0, 0.0, 0.0]))]
            else:
                x = np.concatenate((np.zeros(3), ws.omega_b_rad_s))
                self.bank = [Hypothesis(x, p, q)]
            self.t_s = ws.t_s
        else:
            if kind == KIND_GYRO:
                self._pending_gyro = z
            else:
                self._pending_mag = z
            if self._pending_gyro is None or self._pending_mag is None:
                self.counts["awaiting_both_sensors"] += 1
                return False
            self.bank = self._cold_bank(t)
            self.t_s = t
        self.t_init_s = self.t_s
        self._reset_flag = True
        self.counts["initialisations"] += 1
        return True

    def _cold_bank(self, t: float) -> list[Hypothesis]:
        """Hypotheses that all explain the first field measurement, spread about its axis."""
        m = self.model
        assert self._pending_gyro is not None and self._pending_mag is not None
        b_body = m.calibrated_mag_ut(self._pending_mag)
        b_orb = m.field_orb_ut(t)
        u = b_body / np.linalg.norm(b_body)
        q_align = quat_between(u, b_orb / np.linalg.norm(b_orb))  # R(q) b̂_B = b̂_orb
        temp = self.temp_gyro_degc if self.temp_gyro_degc is not None else m.gyro_ref_temp_degc
        omega = m.calibrated_gyro_rad_s(self._pending_gyro, temp)
        n = self.cfg.init.hypotheses
        s_q = math.sin(min(math.pi / 2, math.pi / n) / 2)
        p0 = np.diag([s_q**2] * 3 + [self.cfg.init.sigma_rate_rad_s**2] * 3)
        bank = []
        for k in range(n):
            phi = 2 * math.pi * k / n
            about_field = np.concatenate(([math.cos(phi / 2)], math.sin(phi / 2) * u))
            q = quat_mul(q_align, about_field)
            bank.append(Hypothesis(np.concatenate((np.zeros(3), omega)), p0.copy(), q))
        return bank

    def _step(self, t: float, kind: int, z: np.ndarray) -> None:
        m = self.model
        assert self.t_s is not None
        is_mag = kind == KIND_MAG
        temp = self.temp_gyro_degc if self.temp_gyro_degc is not None else m.gyro_ref_temp_degc
        scoring = is_mag and len(self.bank) > 1
        args = self._step_args
        for h in self.bank:
            h.x, h.p, h.q_ref, nu, nis, logdet = kernel.ekf_step(
                h.x, h.p, h.q_ref, self.t_s, t, is_mag, z, temp, *args
            )
            if scoring:  # −2 log-likelihood of the innovations
                h.score += nis + logdet
            h.last_nu, h.last_nis = nu, nis
        self.t_s = t
        self.counts["gyro_updates" if kind == KIND_GYRO else "mag_updates"] += 1
        if len(self.bank) > 1 and kind == KIND_MAG:
            self._select(t)
        if self.sinks:
            row = self._row(t, kind)
            for sink in self.sinks:
                sink(row)

    def _select(self, t: float) -> None:
        """Thin the start-up bank: merge hypotheses that agree, then keep a clear winner.

        Scores are −2 log-likelihoods of the magnetometer innovations since the start,
        Σ (νᵀS⁻¹ν + log det S): a margin of m between the best and the next means a
        likelihood ratio of e^(m/2). Hypotheses further than ``prune_margin`` behind the
        best are dropped as soon as ``prune_after_s`` has passed; the winner is kept once
        it leads the next by ``select_margin`` after ``select_after_s``.
        """
        self.bank.sort(key=lambda h: h.score)
        kept: list[Hypothesis] = []
        for h in self.bank:
            q = kernel.attitude(h.x, h.q_ref)
            if all(abs(q @ kernel.attitude(k.x, k.q_ref)) < math.cos(math.radians(3.0) / 2) for k in kept):
                kept.append(h)
        assert self.t_init_s is not None
        age = t - self.t_init_s
        init = self.cfg.init
        if age >= init.prune_after_s:  # drop the hopeless early: each one costs a whole filter
            best = kept[0].score
            kept = [h for h in kept if h.score - best <= init.prune_margin]
        self.bank = kept
        if len(self.bank) > 1 and age >= init.select_after_s:
            clear = self.bank[1].score - self.bank[0].score > init.select_margin
            if clear or age >= init.select_by_s:
                self.bank = self.bank[:1]
                self._reset_flag = True
                self.counts["hypothesis_selected"] += 1
        if len(self.bank) == 1 and self.counts["hypothesis_selected"] == 0:
            self._reset_flag = True
            self.counts["hypothesis_selected"] += 1

    # ------------------------------------------------------------------ outputs

    @property
    def best(self) -> Hypothesis:
        return self.bank[0] if len(self.bank) == 1 else min(self.bank, key=lambda h: h.score)

    def attitude(self) -> np.ndarray:
        """The current estimate's unit quaternion (orbital frame → body), scalar part ≥ 0."""
        h = self.best
        q = kernel.attitude(h.x, h.q_ref)
        return -q if q[0] < 0 else q

    def mode_and_flags(self, t: float) -> tuple[int, int]:
        if not self.bank:
            return Mode.INIT, 0
        flags = 0
        timeout = self.cfg.service.stale_timeout_s
        if self._last_gyro_s is None or t - self._last_gyro_s > timeout:
            flags |= Flags.GYRO_STALE
        if self._last_mag_s is None or t - self._last_mag_s > timeout:
            flags |= Flags.MAG_STALE
        if self._reset_flag:
            flags |= Flags.RESET
        if self._rejected_flag:
            flags |= Flags.MEAS_REJECTED
        if flags & (Flags.GYRO_STALE | Flags.MAG_STALE):
            return Mode.DEGRADED, flags
        if len(self.bank) > 1 or sigma_att_deg(self.best.p) > self.cfg.service.track_sigma_deg:
            return Mode.CONVERGING, flags
        return Mode.TRACKING, flags

    def _row(self, t: float, kind: int) -> tuple[float, ...]:
        h = self.best
        q = self.attitude()
        mode, flags = self.mode_and_flags(t)
        nu = h.last_nu
        return (t, float(kind), *q, *h.x[3:6], sigma_att_deg(h.p), sigma_rate_rad_s(h.p), *np.diag(h.p),
                *nu, float(h.last_nis), float(mode), float(flags), float(len(self.bank)))  # fmt: skip

    def _maybe_publish(self, timestamp_s: float) -> list[Record]:
        assert self.t_s is not None
        t = self.t_s
        if self._next_publish_s is None:
            self._next_publish_s = t
        if t + 1e-9 < self._next_publish_s:
            return []
        self._next_publish_s += self._publish_period_s
        if self._next_publish_s <= t:  # fell behind (a gap in the data): do not burst
            self._next_publish_s = t + self._publish_period_s
        return self.estimate_records(t, timestamp_s)

    def estimate_records(self, t: float, timestamp_s: float = 0.0) -> list[Record]:
        """ATT_QUAT, ATT_RATE and ATT_STATUS of the current estimate, sharing one SEQ."""
        h = self.best
        q = self.attitude()
        mode, flags = self.mode_and_flags(t)
        seq = self._seq
        self._seq = (self._seq + 1) & 0xFF
        self._reset_flag = self._rejected_flag = False
        self.published += 1
        return [
            AttQuat(timestamp_s, seq, (float(q[1]), float(q[2]), float(q[3]))),
            AttRate(timestamp_s, seq, (float(h.x[3]), float(h.x[4]), float(h.x[5]))),
            AttStatus(timestamp_s, seq, sigma_att_deg(h.p), sigma_rate_rad_s(h.p), mode, flags),
        ]
