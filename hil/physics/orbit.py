"""Keplerian orbit, J2, and the orbital frame ORB.

ORB (MODEL.md): x along-track, y along the orbit normal ``r × v``, z radial
outward. Distances in metres, times in seconds, angles in radians unless a
name says ``_deg``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.jit import jit

MU_EARTH_M3_S2 = 3.986004418e14  # WGS-84 / EGM-96 gravitational parameter
R_EARTH_M = 6378137.0  # WGS-84 equatorial radius, also the J2 reference radius
J2_EARTH = 1.08262668e-3  # EGM-96 normalised to unnormalised C20, Vallado Table D-1
OMEGA_EARTH_RAD_S = 7.2921150e-5  # sidereal rotation rate, IERS


@dataclass(frozen=True, slots=True)
class KeplerElements:
    """Osculating elements at the epoch (t = 0). Angles in radians."""

    semi_major_axis_m: float
    eccentricity: float
    inclination_rad: float
    raan_rad: float
    arg_perigee_rad: float
    true_anomaly_rad: float


def mean_motion_rad_s(semi_major_axis_m: float, mu_m3_s2: float = MU_EARTH_M3_S2) -> float:
    """Mean motion n = sqrt(μ / a³)."""
    return float(np.sqrt(mu_m3_s2 / semi_major_axis_m**3))


def orbital_period_s(semi_major_axis_m: float, mu_m3_s2: float = MU_EARTH_M3_S2) -> float:
    """Two-body period 2π sqrt(a³ / μ)."""
    return 2.0 * np.pi / mean_motion_rad_s(semi_major_axis_m, mu_m3_s2)


def solve_kepler(mean_anomaly_rad: np.ndarray, eccentricity: float) -> np.ndarray:
    """Eccentric anomaly E from M = E − e sin E, by Newton's method to machine precision.

    Vectorised over ``mean_anomaly_rad``. Starting from E = M + e sin M, Newton
    converges quadratically for e < 1; the loop stops once no element moves by
    more than a few ulps.
    """
    m = np.asarray(mean_anomaly_rad, dtype=float)
    e_anom = m + eccentricity * np.sin(m)
    for _ in range(50):
        step = (e_anom - eccentricity * np.sin(e_anom) - m) / (1.0 - eccentricity * np.cos(e_anom))
        e_anom = e_anom - step
        if np.all(np.abs(step) <= 4.0 * np.finfo(float).eps * np.maximum(1.0, np.abs(e_anom))):
            break
    return e_anom


def true_to_mean_anomaly(true_anomaly_rad: float, eccentricity: float) -> float:
    """Mean anomaly of a true anomaly (elliptic orbits)."""
    e_anom = 2.0 * np.arctan2(
        np.sqrt(1.0 - eccentricity) * np.sin(true_anomaly_rad / 2.0),
        np.sqrt(1.0 + eccentricity) * np.cos(true_anomaly_rad / 2.0),
    )
    return float(e_anom - eccentricity * np.sin(e_anom))


def _perifocal_to_eci(el: KeplerElements) -> np.ndarray:
    """Rotation R3(−Ω) R1(−i) R3(−ω) from the perifocal frame to ECI."""
    co, so = np.cos(el.raan_rad), np.sin(el.raan_rad)
    ci, si = np.cos(el.inclination_rad), np.sin(el.inclination_rad)
    cw, sw = np.cos(el.arg_perigee_rad), np.sin(el.arg_perigee_rad)
    return np.array(
        [
            [co * cw - so * sw * ci, -co * sw - so * cw * ci, so * si],
            [so * cw + co * sw * ci, -so * sw + co * cw * ci, -co * si],
            [sw * si, cw * si, ci],
        ]
    )


def kepler_rv_eci(
    el: KeplerElements, t_s: np.ndarray | float, mu_m3_s2: float = MU_EARTH_M3_S2
) -> tuple[np.ndarray, np.ndarray]:
    """Two-body position (m) and velocity (m/s) in ECI at times ``t_s`` after the epoch.

    Returns arrays of shape (3,) for a scalar time, (n, 3) for n times.
    """
    t = np.asarray(t_s, dtype=float)
    a, e = el.semi_major_axis_m, el.eccentricity
    n = mean_motion_rad_s(a, mu_m3_s2)
    m = true_to_mean_anomaly(el.true_anomaly_rad, e) + n * t
    e_anom = solve_kepler(m, e)
    cos_e, sin_e = np.cos(e_anom), np.sin(e_anom)
    sqrt_1me2 = np.sqrt(1.0 - e * e)
    # Perifocal coordinates (P towards perigee, Q 90° ahead in the orbit plane).
    r_pf = np.stack([a * (cos_e - e), a * sqrt_1me2 * sin_e, np.zeros_like(t)], axis=-1)
    e_dot = n / (1.0 - e * cos_e)
    v_pf = np.stack([-a * sin_e * e_dot, a * sqrt_1me2 * cos_e * e_dot, np.zeros_like(t)], axis=-1)
    rot = _perifocal_to_eci(el)
    return r_pf @ rot.T, v_pf @ rot.T


def specific_energy_j_kg(
    r_eci_m: np.ndarray, v_eci_m_s: np.ndarray, mu_m3_s2: float = MU_EARTH_M3_S2
) -> np.ndarray:
    """Two-body specific orbital energy v²/2 − μ/r."""
    return 0.5 * np.sum(v_eci_m_s**2, axis=-1) - mu_m3_s2 / np.linalg.norm(r_eci_m, axis=-1)


@jit
def gravity_accel_eci(r_eci_m: np.ndarray, mu_m3_s2: float, j2: float, r_ref_m: float) -> np.ndarray:
    """Point-mass gravity plus the J2 zonal term (pass ``j2 = 0`` for two-body), m/s²."""
    x, y, z = r_eci_m[0], r_eci_m[1], r_eci_m[2]
    r2 = x * x + y * y + z * z
    r = np.sqrt(r2)
    k = -mu_m3_s2 / (r2 * r)
    acc = np.array([k * x, k * y, k * z])
    if j2 != 0.0:
        # Vallado eq. 8-30: a_J2 = −(3/2) J2 μ R² / r⁵ [x(1−5z²/r²), y(1−5z²/r²), z(3−5z²/r²)].
        f = -1.5 * j2 * mu_m3_s2 * r_ref_m * r_ref_m / (r2 * r2 * r)
        s = 5.0 * z * z / r2
        acc[0] += f * x * (1.0 - s)
        acc[1] += f * y * (1.0 - s)
        acc[2] += f * z * (3.0 - s)
    return acc


@jit
def dcm_eci2orb(r_eci_m: np.ndarray, v_eci_m_s: np.ndarray) -> np.ndarray:
    """``A_in2orb``, rows the ORB axes in ECI: x along-track, y = r×v normal, z radial.

    Written on scalars: the filter evaluates it twice a step, and numba allocates
    every temporary array.
    """
    r0, r1, r2 = r_eci_m[0], r_eci_m[1], r_eci_m[2]
    v0, v1, v2 = v_eci_m_s[0], v_eci_m_s[1], v_eci_m_s[2]
    kr = 1.0 / np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    z0, z1, z2 = r0 * kr, r1 * kr, r2 * kr
    h0, h1, h2 = r1 * v2 - r2 * v1, r2 * v0 - r0 * v2, r0 * v1 - r1 * v0
    kh = 1.0 / np.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
    y0, y1, y2 = h0 * kh, h1 * kh, h2 * kh
    out = np.empty((3, 3))
    out[0, 0], out[0, 1], out[0, 2] = y1 * z2 - y2 * z1, y2 * z0 - y0 * z2, y0 * z1 - y1 * z0
    out[1, 0], out[1, 1], out[1, 2] = y0, y1, y2
    out[2, 0], out[2, 1], out[2, 2] = z0, z1, z2
    return out


@jit
def omega_orb_eci_orb(r_eci_m: np.ndarray, v_eci_m_s: np.ndarray, a_eci_m_s2: np.ndarray) -> np.ndarray:
    """Angular velocity of ORB relative to ECI, in ORB axes, rad/s.

    For the RSW frame, ω = (h / r²) Ŵ + (r a_W / h) R̂ (Schaub & Junkins §9.6);
    in ORB's axes Ŵ is y and R̂ is z. With two-body gravity a_W = 0 and this is the
    orbital rate [0, h/r², 0], which MODEL.md approximates by [0, ω0, 0].
    """
    h_vec = np.cross(r_eci_m, v_eci_m_s)
    h = np.sqrt(np.sum(h_vec * h_vec))
    r = np.sqrt(np.sum(r_eci_m * r_eci_m))
    a_w = np.sum(a_eci_m_s2 * h_vec) / h
    return np.array([0.0, h / (r * r), r * a_w / h])
