"""The filter's model as the flat arrays the compiled kernel takes, built once from a filter file."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimator import kernel
from hil.config.filter import FilterConfig
from hil.physics.geomag import R_GEOMAG_REF_M, dipole_model
from hil.physics.orbit import (
    MU_EARTH_M3_S2,
    R_EARTH_M,
    _perifocal_to_eci,
    mean_motion_rad_s,
    true_to_mean_anomaly,
)
from hil.physics.sensors import gyro_drift_many_rad_s


@dataclass(frozen=True)
class FilterModel:
    """Everything the kernel needs, as numpy arrays (see estimator.kernel for the layouts)."""

    orbit: np.ndarray
    pf2eci: np.ndarray
    aero: np.ndarray
    field: np.ndarray
    inertia: np.ndarray
    inertia_inv: np.ndarray
    gyro_a_inv: np.ndarray
    gyro_alpha: np.ndarray
    gyro_ref_temp_degc: float
    mag_m_inv: np.ndarray
    mag_x0_ut: np.ndarray
    r_mag: np.ndarray  # diagonal of R for one magnetometer frame, µT²
    r_gyro: np.ndarray  # diagonal of R for one gyro frame, (rad/s)²
    q_diag_per_s: np.ndarray
    max_step_s: float

    def step_args(self) -> tuple:
        """The model's part of :func:`estimator.kernel.ekf_step`'s arguments, in order."""
        return (self.orbit, self.pf2eci, self.field, self.max_step_s, self.inertia, self.inertia_inv, self.aero,
                self.q_diag_per_s, self.mag_m_inv, self.mag_x0_ut, self.r_mag, self.gyro_a_inv, self.gyro_alpha,
                self.gyro_ref_temp_degc, self.r_gyro)  # fmt: skip

    @classmethod
    def from_config(cls, cfg: FilterConfig) -> FilterModel:
        el = cfg.orbit.elements()
        a = el.semi_major_axis_m
        orbit = np.array([a, el.eccentricity, mean_motion_rad_s(a), true_to_mean_anomaly(el.true_anomaly_rad,
                          el.eccentricity), MU_EARTH_M3_S2, float(cfg.model.circular_orbit), R_EARTH_M])  # fmt: skip
        ae = cfg.aero
        aero = np.array([
            ae.drag_coefficient * ae.area_m2 if cfg.torques.aerodynamic else 0.0,
            ae.rho0_kg_m3, ae.h0_km * 1e3, ae.scale_height_km * 1e3, *ae.cop_offset_b_m,
            1.0 if cfg.torques.gravity_gradient else 0.0,
        ])  # fmt: skip
        f = cfg.field
        k, b0 = dipole_model(f.model, f.g10_nt, f.g11_nt, f.h11_nt)
        field = np.array([b0, *k, float(f.model == "tilted"), math.radians(f.gmst0_deg), R_GEOMAG_REF_M])
        inertia = np.asarray(cfg.spacecraft.inertia_kg_m2, dtype=float)
        nq, nw = cfg.noise.q_att_per_s, cfg.noise.q_rate_per_s
        return cls(
            orbit=orbit,
            pf2eci=_perifocal_to_eci(el),
            aero=aero,
            field=field,
            inertia=inertia,
            inertia_inv=np.linalg.inv(inertia),
            gyro_a_inv=np.linalg.inv(np.asarray(cfg.gyro.misalignment, dtype=float)),
            gyro_alpha=np.asarray(cfg.gyro.alpha_coeffs_rad_s, dtype=float),
            gyro_ref_temp_degc=cfg.gyro.alpha_ref_temp_degc,
            mag_m_inv=np.linalg.inv(np.asarray(cfg.mag.calibration, dtype=float)),
            mag_x0_ut=np.asarray(cfg.mag.offset_ut, dtype=float),
            r_mag=np.full(3, cfg.mag.noise_ut**2),
            r_gyro=np.full(3, cfg.gyro.noise_rad_s**2),
            q_diag_per_s=np.array([nq, nq, nq, nw, nw, nw]),
            max_step_s=cfg.model.max_step_s,
        )

    def with_noise(self, q_att_per_s: float, q_rate_per_s: float) -> FilterModel:
        """The same model with another process noise (for a Q study or a tuner)."""
        from dataclasses import replace

        q = np.array([q_att_per_s] * 3 + [q_rate_per_s] * 3)
        return replace(self, q_diag_per_s=q)

    # Thin conveniences over the kernel, for the estimator and the tests.

    def environment(self, t_s: float) -> np.ndarray:
        return kernel.environment(t_s, self.orbit, self.pf2eci, self.aero, self.field)

    def field_orb_ut(self, t_s: float) -> np.ndarray:
        return self.environment(t_s)[8:11]

    def calibrated_gyro_rad_s(self, raw_rad_s: np.ndarray, temp_degc: float | np.ndarray) -> np.ndarray:
        """Invert the gyro model: ω_B = A (ω_gyro − α(T)); one reading (3,) at one temperature,
        or n readings (n, 3) at n temperatures."""
        raw = np.asarray(raw_rad_s, dtype=float)
        temps = np.atleast_1d(np.asarray(temp_degc, dtype=float))
        drift = gyro_drift_many_rad_s(temps, self.gyro_alpha, self.gyro_ref_temp_degc)
        return np.linalg.solve(self.gyro_a_inv, (raw.reshape(-1, 3) - drift).T).T.reshape(raw.shape)

    def calibrated_mag_ut(self, raw_ut: np.ndarray) -> np.ndarray:
        """Invert the magnetometer model: B_B = M (m − x0); (3,) or (n, 3)."""
        raw = np.asarray(raw_ut, dtype=float)
        return np.linalg.solve(self.mag_m_inv, (raw.reshape(-1, 3) - self.mag_x0_ut).T).T.reshape(raw.shape)
