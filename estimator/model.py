"""The filter's model as the flat arrays the compiled kernel takes, built once from a filter file."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator.environment import environment
from estimator.layout import (
    AERO,
    ENV,
    FIELD,
    N_ORBIT_TABLE,
    ORBIT,
    ModelArrays,
    StateLayout,
    state_layout,
)
from hil.config.filter import FilterConfig
from hil.offsets import flat_array
from hil.physics.ephemeris import orbit_table
from hil.physics.epoch import earth_rotation, parse_epoch_utc
from hil.physics.geomag import R_GEOMAG_REF_M, dipole_model
from hil.physics.igrf import N_PLANES, PLANE_SIZE, igrf_planes
from hil.physics.orbit import (
    MU_EARTH_M3_S2,
    R_EARTH_M,
    _perifocal_to_eci,
    mean_motion_rad_s,
    true_to_mean_anomaly,
)
from hil.physics.sensors import gyro_drift_many_rad_s
from hil.physics.tle import parse_tle


@dataclass(frozen=True)
class FilterModel:
    """Everything the filter step needs, as numpy arrays (layouts: estimator.layout)."""

    orbit: np.ndarray
    pf2eci: np.ndarray
    aero: np.ndarray
    field: np.ndarray
    orbit_table: np.ndarray
    igrf: np.ndarray
    inertia: np.ndarray
    inertia_inv: np.ndarray
    gyro_a_inv: np.ndarray
    gyro_alpha: np.ndarray
    gyro_ref_temp_degc: float
    mag_m_inv: np.ndarray
    mag_x0_ut: np.ndarray
    r_mag: np.ndarray  # diagonal of R for one magnetometer frame, µT²
    r_gyro: np.ndarray  # diagonal of R for one gyro frame, (rad/s)²
    q_diag_per_s: np.ndarray  # one density per state of ``layout``
    max_step_s: float
    layout: StateLayout

    @property
    def gyro_bias_at(self) -> int:
        return self.layout.gyro_bias_at

    @property
    def mag_offset_at(self) -> int:
        return self.layout.mag_offset_at

    @property
    def mag_m(self) -> np.ndarray:
        return np.linalg.inv(self.mag_m_inv)

    @property
    def gyro_a(self) -> np.ndarray:
        return np.linalg.inv(self.gyro_a_inv)

    def arrays(self) -> ModelArrays:
        """The model as the compiled filter step takes it (one named bundle)."""
        return ModelArrays(**{name: getattr(self, name) for name in ModelArrays._fields})

    @classmethod
    def from_config(cls, cfg: FilterConfig) -> FilterModel:
        epoch = cfg.model.epoch_utc
        orbit, pf2eci, table = _orbit(cfg)
        ae = cfg.aero
        drag = cfg.torques.aerodynamic and ae is not None  # no [aero] is allowed only with it off
        aero = flat_array(
            AERO,
            cd_area_m2=ae.drag_coefficient * ae.area_m2 if drag else 0.0,
            rho0_kg_m3=ae.rho0_kg_m3 if ae else 0.0,
            h0_m=ae.h0_km * 1e3 if ae else 0.0,
            scale_height_m=ae.scale_height_km * 1e3 if ae else 1.0,
            r_cp_b_m=ae.cop_offset_b_m if ae else (0.0, 0.0, 0.0),
            gravity_gradient=1.0 if cfg.torques.gravity_gradient else 0.0,
        )
        f = cfg.field
        k, b0 = dipole_model("tilted" if f.model == "igrf" else f.model, f.g10_nt, f.g11_nt, f.h11_nt)
        gmst0_rad, earth_rate = earth_rotation(epoch, f.gmst0_deg)
        field = flat_array(
            FIELD,
            b0_t=b0,
            k=k,
            tilted=float(f.model == "tilted"),
            gmst0_rad=gmst0_rad,
            r_ref_m=R_GEOMAG_REF_M,
            igrf=float(f.model == "igrf"),
            degree=f.degree,
            earth_rate_rad_s=earth_rate,
        )
        inertia = np.asarray(cfg.spacecraft.inertia_kg_m2, dtype=float)
        noise = cfg.noise
        layout = state_layout(cfg.estimate.gyro_bias, cfg.estimate.mag_offset)
        q_diag = [noise.q_att_per_s] * 3 + [noise.q_rate_per_s] * 3
        q_diag += [noise.q_gyro_bias_per_s] * 3 if layout.has("gyro_bias") else []
        q_diag += [noise.q_mag_offset_per_s] * 3 if layout.has("mag_offset") else []
        return cls(
            orbit=orbit,
            pf2eci=pf2eci,
            aero=aero,
            field=field,
            orbit_table=table,
            igrf=(
                igrf_planes(parse_epoch_utc(epoch), f.degree)
                if f.model == "igrf"
                else np.zeros((N_PLANES, PLANE_SIZE, PLANE_SIZE))
            ),
            inertia=inertia,
            inertia_inv=np.linalg.inv(inertia),
            gyro_a_inv=np.linalg.inv(np.asarray(cfg.gyro.misalignment, dtype=float)),
            gyro_alpha=np.asarray(cfg.gyro.alpha_coeffs_rad_s, dtype=float),
            gyro_ref_temp_degc=cfg.gyro.alpha_ref_temp_degc,
            mag_m_inv=np.linalg.inv(np.asarray(cfg.mag.calibration, dtype=float)),
            mag_x0_ut=np.asarray(cfg.mag.offset_ut, dtype=float),
            r_mag=np.full(3, cfg.mag.noise_ut**2),
            r_gyro=np.full(3, cfg.gyro.noise_rad_s**2),
            q_diag_per_s=np.array(q_diag),
            max_step_s=cfg.model.max_step_s,
            layout=layout,
        )

    # Thin conveniences over the kernel, for the estimator and the tests.

    def environment(self, t_s: float) -> np.ndarray:
        """The environment at ``t_s`` (estimator.layout.ENV)."""
        return environment(t_s, self.orbit, self.pf2eci, self.aero, self.field, self.orbit_table, self.igrf)

    def field_orb_ut(self, t_s: float) -> np.ndarray:
        return self.environment(t_s)[ENV.b_orb_ut : ENV.b_orb_ut + 3]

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


# A TLE's orbit is tabulated from a little before mission time 0 to this long after it: a TLE
# is refreshed daily and good for days; beyond the table the environment is NaN, the state
# invalid, and the node publishes FAULT rather than extrapolating.
ORBIT_TABLE_BEFORE_S = 600.0
ORBIT_TABLE_SPAN_S = 7 * 86400.0


def _orbit(cfg: FilterConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ORBIT array, the perifocal → ECI rotation (Kepler) and the SGP4 table (a TLE)."""
    if cfg.orbit.tle:
        sat = parse_tle(*cfg.orbit.tle)
        n = sat.no_kozai / 60.0  # rad/min to rad/s
        a = (MU_EARTH_M3_S2 / (n * n)) ** (1.0 / 3.0)
        tab = orbit_table(
            sat,
            parse_epoch_utc(cfg.model.epoch_utc),
            -ORBIT_TABLE_BEFORE_S,
            ORBIT_TABLE_SPAN_S,
            until_failure=True,  # a TLE far from its epoch: the table as far as SGP4 goes
        )
        table = np.ascontiguousarray(np.hstack((tab.r_teme_m, tab.v_teme_m_s, tab.a_teme_m_s2)))
        orbit = flat_array(
            ORBIT,
            a_m=a,
            e=sat.ecco,
            n_rad_s=n,
            m0_rad=0.0,
            mu_m3_s2=MU_EARTH_M3_S2,
            circular=float(cfg.model.circular_orbit),
            r_earth_m=R_EARTH_M,
            tabled=1.0,
            table_t0_s=tab.t0_s,
            table_step_s=tab.step_s,
        )
        return orbit, np.eye(3), table
    el = cfg.orbit.elements()
    a = el.semi_major_axis_m
    orbit = flat_array(
        ORBIT,
        a_m=a,
        e=el.eccentricity,
        n_rad_s=mean_motion_rad_s(a),
        m0_rad=true_to_mean_anomaly(el.true_anomaly_rad, el.eccentricity),
        mu_m3_s2=MU_EARTH_M3_S2,
        circular=float(cfg.model.circular_orbit),
        r_earth_m=R_EARTH_M,
        tabled=0.0,
        table_t0_s=0.0,
        table_step_s=1.0,
    )
    return orbit, _perifocal_to_eci(el), np.zeros((0, N_ORBIT_TABLE))
