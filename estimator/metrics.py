"""Accuracy metrics of MODEL.md ("Metrics"), as pure functions of time series."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from estimator.rows import AUGMENTED_STATES, OMEGA, ROW, Q
from hil.physics.quaternion import attitude_error_deg

CONVERGED_DEG = 2.0
# `hil tune`'s default --burn-in: the first 300 s of a capture are not scored (a cold start
# converges in 95–225 s on the foreign captures).
BURN_IN_S = 300.0


def interpolate_truth(truth: dict[str, np.ndarray], t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True quaternion (normalised linear interpolation) and rate at times ``t_s``."""
    tt = truth["t_s"]
    q = np.stack([np.interp(t_s, tt, truth[f"q{i}"]) for i in range(4)], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w = np.stack([np.interp(t_s, tt, truth[f"omega_{a}_rad_s"]) for a in "xyz"], axis=1)
    return q, w


@dataclass(frozen=True)
class TruthErrors:
    """Estimates against the truth at their own times: the rows within the truth's span,
    the truth interpolated there, and the attitude error θ (MODEL.md)."""

    t_s: np.ndarray
    q_est: np.ndarray  # (n, 4), q0 ≥ 0
    omega_est_rad_s: np.ndarray  # (n, 3)
    q_true: np.ndarray
    omega_true_rad_s: np.ndarray
    attitude_deg: np.ndarray

    def accuracy(self) -> Accuracy:
        return accuracy(self.t_s, self.q_est, self.omega_est_rad_s, self.q_true, self.omega_true_rad_s)


def errors_against_truth(rows: np.ndarray, truth: dict[str, np.ndarray]) -> TruthErrors:
    """The one place estimate rows (estimator.rows) meet the truth (hil.io.truth_file columns)."""
    t = rows[:, ROW.t_s]
    inside = (t >= truth["t_s"][0]) & (t <= truth["t_s"][-1])
    rows, t = rows[inside], t[inside]
    q_est, w_est = rows[:, Q], rows[:, OMEGA]
    q_true, w_true = interpolate_truth(truth, t)
    return TruthErrors(t, q_est, w_est, q_true, w_true, attitude_error_deg(q_true, q_est))


def convergence_time_s(t_s: np.ndarray, error_deg: np.ndarray, threshold_deg: float = CONVERGED_DEG) -> float:
    """The earliest time after which the error stays below the threshold to the end (NaN if never)."""
    above = np.nonzero(error_deg >= threshold_deg)[0]
    if len(above) == 0:
        return float(t_s[0])
    if above[-1] == len(t_s) - 1:
        return float("nan")
    return float(t_s[above[-1] + 1])


@dataclass(frozen=True)
class Accuracy:
    convergence_time_s: float
    sigma_q: float
    sigma_w_deg_s: float
    armse: float
    attitude_error_mean_deg: float
    attitude_error_rms_deg: float
    samples: int
    # The same ARMSE over the samples after BURN_IN_S only: what `hil tune` scores by default
    # (its --burn-in), named apart so that the two are never taken for one another.
    armse_after_burn_in: float = float("nan")
    # The last estimate's errors in the augmented states (residual_errors), when both the
    # filter and the truth have them: gyro_bias_deg_s, mag_offset_ut, per axis.
    final_errors: dict[str, list[float]] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        d = asdict(self)
        extra = {"final_errors": d["final_errors"]} if d["final_errors"] else {}
        return {
            "convergence_time_s": d["convergence_time_s"],
            "sigma_q": d["sigma_q"],
            "sigma_w_deg_s": d["sigma_w_deg_s"],
            "armse": d["armse"],
            "armse_after_burn_in": {"burn_in_s": BURN_IN_S, "armse": d["armse_after_burn_in"]},
            "attitude_error_deg": {"mean": d["attitude_error_mean_deg"], "rms": d["attitude_error_rms_deg"]},
            "samples": d["samples"],
            **extra,
        }


def state_errors(
    q_est: np.ndarray, w_est: np.ndarray, q_true: np.ndarray, w_true: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """ARMSE's error terms: q1..q3 (the estimate's sign chosen so that q_true · q_est ≥ 0) and ω."""
    sign = np.where(np.sum(q_true * q_est, axis=1) < 0, -1.0, 1.0)[:, None]
    return q_true[:, 1:4] - (q_est * sign)[:, 1:4], w_true - w_est


def accuracy(
    t_s: np.ndarray, q_est: np.ndarray, w_est: np.ndarray, q_true: np.ndarray, w_true: np.ndarray
) -> Accuracy:
    """MODEL.md's metrics of an estimate series against the truth at the same times.

    ⟨σ_q⟩ and ⟨σ_ω⟩ average over t ≥ T_conv; ARMSE runs over the whole series and the
    six state components [q1, q2, q3, ωx, ωy, ωz], with the estimate's quaternion sign
    chosen so that q_true · q_est ≥ 0.
    """
    err = attitude_error_deg(q_true, q_est)
    t_conv = convergence_time_s(t_s, err)
    after = t_s >= t_conv if np.isfinite(t_conv) else np.zeros(len(t_s), bool)
    dq, dw = state_errors(q_est, w_est, q_true, w_true)
    sigma_q = np.sqrt(np.mean(dq**2, axis=1))
    sigma_w = np.degrees(np.sqrt(np.mean(dw**2, axis=1)))
    # ARMSE = sqrt((1/T) Σ_i Σ_t (x − x̂)²), T the number of time samples.
    armse = float(np.sqrt(np.sum(dq**2) + np.sum(dw**2)) / np.sqrt(len(t_s)))
    late = t_s >= t_s[0] + BURN_IN_S if len(t_s) else np.zeros(0, bool)
    terms = np.sum(dq**2, axis=1) + np.sum(dw**2, axis=1)
    nan = float("nan")
    return Accuracy(
        convergence_time_s=t_conv,
        sigma_q=float(np.mean(sigma_q[after])) if after.any() else nan,
        sigma_w_deg_s=float(np.mean(sigma_w[after])) if after.any() else nan,
        armse=armse,
        armse_after_burn_in=float(np.sqrt(np.mean(terms[late]))) if late.any() else float("nan"),
        attitude_error_mean_deg=float(np.mean(err[after])) if after.any() else nan,
        attitude_error_rms_deg=float(np.sqrt(np.mean(err[after] ** 2))) if after.any() else nan,
        samples=len(t_s),
    )


def attitude_error_vectors(q_true: np.ndarray, q_est: np.ndarray) -> np.ndarray:
    """The filter's attitude error, n×3: the vector part of q̂⁻¹ ⊗ q (scalar part ≥ 0), the
    quantity whose covariance is P's attitude block (estimator.kernel)."""
    w1, v1 = q_est[:, :1], -q_est[:, 1:4]  # q̂⁻¹ of a unit quaternion
    w2, v2 = q_true[:, :1], q_true[:, 1:4]
    scalar = w1[:, 0] * w2[:, 0] - np.sum(v1 * v2, axis=1)
    vec = w1 * v2 + w2 * v1 + np.cross(v1, v2)
    return vec * np.where(scalar < 0, -1.0, 1.0)[:, None]


def attitude_nees(rows: np.ndarray, truth: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The attitude NEES eᵀ P_att⁻¹ e (3 dof) of each row within the truth's span: (t, NEES).
    P_att from the rows' p_q1..p_q3 and off-diagonal columns."""
    err = errors_against_truth(rows, truth)
    inside = (rows[:, ROW.t_s] >= truth["t_s"][0]) & (rows[:, ROW.t_s] <= truth["t_s"][-1])
    r = rows[inside]
    p = np.empty((len(r), 3, 3))
    for (i, j), col in {
        (0, 0): ROW.p_q1, (1, 1): ROW.p_q2, (2, 2): ROW.p_q3,
        (0, 1): ROW.p_q1q2, (0, 2): ROW.p_q1q3, (1, 2): ROW.p_q2q3,
    }.items():  # fmt: skip
        p[:, i, j] = p[:, j, i] = r[:, col]
    e = attitude_error_vectors(err.q_true, err.q_est)
    return err.t_s, np.einsum("ni,ni->n", e, np.linalg.solve(p, e[:, :, None])[:, :, 0])


def residual_errors(rows: np.ndarray, truth: dict[str, np.ndarray]) -> dict[str, list[float]]:
    """The last row's errors in the augmented states it has, against the truth's residuals
    (hil.io.truth_file columns): ``gyro_bias_deg_s`` and ``mag_offset_ut`` per axis, estimate
    minus truth. Empty where the rows or the truth lack them."""
    out: dict[str, list[float]] = {}
    if not len(rows):
        return out
    last = rows[-1]
    for name, cols in AUGMENTED_STATES.items():
        names = [cols.truth.format(a) for a in "xyz"]
        if np.isnan(last[cols.value]).any() or not all(n in truth for n in names):
            continue
        true = np.array([np.interp(last[ROW.t_s], truth["t_s"], truth[n]) for n in names])
        out[f"{name}_{cols.shown_in}"] = ((last[cols.value] - true) * cols.scale).tolist()
    return out
