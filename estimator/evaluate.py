"""Estimates against the truth: the metrics of MODEL.md and the rerun error series."""

from __future__ import annotations

import dataclasses

import numpy as np

from estimator.metrics import Accuracy, errors_against_truth, residual_errors
from estimator.rerun_log import RerunLog

# The study's figures (MODEL.md, "The study's scenario and results").
STUDY = {"convergence_time_s": 250.0, "sigma_q": 0.008, "sigma_w_deg_s": 0.039}


def evaluate(rows: np.ndarray, truth: dict[str, np.ndarray], rerun: RerunLog | None = None) -> Accuracy:
    err = errors_against_truth(rows, truth)
    final = residual_errors(rows, truth)
    if rerun is not None:
        rerun.truth(
            err.t_s, err.q_true, err.attitude_deg, np.degrees(err.omega_est_rad_s - err.omega_true_rad_s)
        )
        if final:  # the filter estimates residuals, and the truth knows them
            rerun.true_residuals(truth)
    return dataclasses.replace(err.accuracy(), final_errors=final)
