"""Sensor model pieces that the boards (the truth) and the filter (its model) share."""

from __future__ import annotations

import numpy as np

from hil.jit import jit


@jit
def gyro_drift_rad_s(temp_degc: float, alpha_coeffs_rad_s: np.ndarray, ref_temp_degc: float) -> np.ndarray:
    """Zero drift α(T) = Σ_k c_k (T − T_ref)^k, one row of ``alpha_coeffs`` per power k (Horner)."""
    dt = temp_degc - ref_temp_degc
    n, m = alpha_coeffs_rad_s.shape
    out = np.empty(m)
    for j in range(m):
        acc = alpha_coeffs_rad_s[n - 1, j]
        for k in range(n - 2, -1, -1):
            acc = acc * dt + alpha_coeffs_rad_s[k, j]
        out[j] = acc
    return out


@jit
def gyro_drift_many_rad_s(
    temps_degc: np.ndarray, alpha_coeffs_rad_s: np.ndarray, ref_temp_degc: float
) -> np.ndarray:
    """:func:`gyro_drift_rad_s` at each temperature: n×3."""
    out = np.empty((temps_degc.shape[0], alpha_coeffs_rad_s.shape[1]))
    for i in range(temps_degc.shape[0]):
        out[i] = gyro_drift_rad_s(temps_degc[i], alpha_coeffs_rad_s, ref_temp_degc)
    return out
