"""Estimates against the truth: the metrics of MODEL.md and the rerun error series."""

from __future__ import annotations

import numpy as np

from estimator.core import ROW_FIELDS
from estimator.metrics import Accuracy, accuracy, interpolate_truth
from estimator.rerun_log import RerunLog
from hil.physics.quaternion import attitude_error_deg

_COL = {name: i for i, name in enumerate(ROW_FIELDS)}

# The study's figures (MODEL.md, "The study's scenario and results").
STUDY = {"convergence_time_s": 250.0, "sigma_q": 0.008, "sigma_w_deg_s": 0.039}


def evaluate(rows: np.ndarray, truth: dict[str, np.ndarray], rerun: RerunLog | None = None) -> Accuracy:
    t = rows[:, _COL["t_s"]]
    inside = (t >= truth["t_s"][0]) & (t <= truth["t_s"][-1])
    rows, t = rows[inside], t[inside]
    q_est = rows[:, [_COL["q0"], _COL["q1"], _COL["q2"], _COL["q3"]]]
    w_est = rows[:, [_COL["omega_x_rad_s"], _COL["omega_y_rad_s"], _COL["omega_z_rad_s"]]]
    q_true, w_true = interpolate_truth(truth, t)
    if rerun is not None:
        rerun.truth(t, q_true, attitude_error_deg(q_true, q_est), np.degrees(w_est - w_true))
    return accuracy(t, q_est, w_est, q_true, w_true)
