"""Geomagnetic field: the straight (axial) dipole of MODEL.md and a tilted dipole.

The dipole is written through its equatorial surface field ``b0_t`` at the
reference radius, so that ``μ0 μ_m / 4π = b0_t · r_ref³``:

    B = −(b0 r_ref³ / r⁵) (k r² − 3 (k·r) r)

with ``k`` the unit dipole moment direction (which points roughly to geographic
south, so the field points north at the equator and down at the north pole).
"""

from __future__ import annotations

import numpy as np

from hil.jit import jit
from hil.physics.orbit import OMEGA_EARTH_RAD_S

# IGRF-13, epoch 2020.0, degree-1 Gauss coefficients (nT). Alken et al., Earth Planets
# Space 73:49 (2021), Table 2.
IGRF13_G10_NT = -29404.8
IGRF13_G11_NT = -1450.9
IGRF13_H11_NT = 4652.5
R_GEOMAG_REF_M = 6371200.0  # IGRF reference radius


@jit
def dipole_field(r_m: np.ndarray, k_unit: np.ndarray, b0_t: float, r_ref_m: float) -> np.ndarray:
    """Dipole field (T) at position ``r_m``, both in the frame of ``k_unit``:
    B = −B0 R³/r⁵ (k r² − 3 (k·r) r)."""
    x, y, z = r_m[0], r_m[1], r_m[2]
    r2 = x * x + y * y + z * z
    c = -b0_t * r_ref_m**3 / (r2 * r2 * np.sqrt(r2))
    kr3 = 3.0 * (k_unit[0] * x + k_unit[1] * y + k_unit[2] * z)
    out = np.empty(3)
    out[0] = c * (k_unit[0] * r2 - kr3 * x)
    out[1] = c * (k_unit[1] * r2 - kr3 * y)
    out[2] = c * (k_unit[2] * r2 - kr3 * z)
    return out


def igrf_dipole_ecef(
    g10_nt: float = IGRF13_G10_NT, g11_nt: float = IGRF13_G11_NT, h11_nt: float = IGRF13_H11_NT
) -> tuple[np.ndarray, float]:
    """Unit dipole direction in ECEF and its equatorial surface field (T), from g10, g11, h11.

    The degree-1 potential a³/r² (g10 cos θ + (g11 cos φ + h11 sin φ) sin θ) is that
    of a dipole along (g11, h11, g10).
    """
    m = np.array([g11_nt, h11_nt, g10_nt])
    norm = float(np.linalg.norm(m))
    return m / norm, norm * 1e-9


def axial_dipole_eci(g10_nt: float = IGRF13_G10_NT) -> np.ndarray:
    """The straight dipole's axis: along ECI z, with the sign of g10 (−z for the Earth)."""
    return np.array([0.0, 0.0, np.sign(g10_nt)])


@jit
def tilted_dipole_eci(k_ecef: np.ndarray, t_s: float, gmst0_rad: float) -> np.ndarray:
    """A dipole fixed in the Earth, turned into ECI by the Earth rotation angle at ``t_s``."""
    theta = gmst0_rad + OMEGA_EARTH_RAD_S * t_s
    c, s = np.cos(theta), np.sin(theta)
    return np.array([c * k_ecef[0] - s * k_ecef[1], s * k_ecef[0] + c * k_ecef[1], k_ecef[2]])


def dipole_model(model: str, g10_nt: float, g11_nt: float, h11_nt: float) -> tuple[np.ndarray, float]:
    """The dipole of a ``[field]`` section: its axis (ECI for ``axial``, ECEF for ``tilted``,
    to be turned with :func:`tilted_dipole_eci`) and its equatorial surface field (T)."""
    if model == "axial":
        return axial_dipole_eci(g10_nt), abs(g10_nt) * 1e-9
    return igrf_dipole_ecef(g10_nt, g11_nt, h11_nt)
