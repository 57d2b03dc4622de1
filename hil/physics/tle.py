"""The orbit from a TLE by SGP4 (the ``sgp4`` package), in TEME, and TEME → Earth-fixed.

MODEL.md: SGP4 gives r, v in TEME (the true equator, mean equinox of date); TEME → ECEF is
one rotation about z by GMST (IAU-82, UT1 = UTC; the equation of the equinoxes and polar
motion neglected). ICD.md: SGP4 is propagated to (mission epoch − TLE epoch) + mission time.
Distances in metres, velocities in m/s (the ``sgp4`` package speaks km and km/s).

The ORB frame is built from TEME's r and v as from any inertial r, v
(:func:`hil.physics.orbit.dcm_eci2orb`); TEME turns against the stars only by precession
and nutation (≲ 1e-11 rad/s), so it is inertial for the frame's rate.
"""

from __future__ import annotations

import re
from datetime import datetime

import numpy as np
from sgp4.api import SGP4_ERRORS, WGS72, Satrec

from hil.jit import jit
from hil.physics.epoch import SECONDS_PER_DAY, gmst_rad, gmst_rate_rad_s, julian_date

__all__ = [
    "omega_orb_teme_orb",
    "parse_tle",
    "propagate_teme",
    "teme_to_ecef",
    "teme_to_ecef_one",
    "tle_age_s",
    "tle_checksum",
]

_TLE_LENGTH = 69
_EXP = r"[ +-]?\d{0,5}[ +-]\d"  # an assumed-decimal mantissa and exponent: " 25000-3" is 0.25e-3
_NUM = r"[ +-]?\d*\.?\d*"
# (line, first column, last column, 1-based inclusive; field name; pattern) after Kelso's
# "NORAD Two-Line Element Set Format" (celestrak.org/columns/v04n03).
_FIELDS = (
    (1, 3, 7, "satellite number", r"[0-9A-Z ]\d{4}|\s*\d{1,5}"),
    (1, 19, 20, "epoch year", r"\d\d"),
    (1, 21, 32, "epoch day", r"[ \d]{3}\.\d+ *"),
    (1, 34, 43, "first derivative of mean motion", _NUM),
    (1, 45, 52, "second derivative of mean motion", _EXP),
    (1, 54, 61, "BSTAR drag term", _EXP),
    (2, 3, 7, "satellite number", r"[0-9A-Z ]\d{4}|\s*\d{1,5}"),
    (2, 9, 16, "inclination", _NUM),
    (2, 18, 25, "right ascension of the ascending node", _NUM),
    (2, 27, 33, "eccentricity", r"\d{7}"),
    (2, 35, 42, "argument of perigee", _NUM),
    (2, 44, 51, "mean anomaly", _NUM),
    (2, 53, 63, "mean motion", _NUM),
)
# sgp4's error codes (sgp4.api.SGP4_ERRORS) and the field of the TLE each comes from.
_ERROR_FIELDS = {
    1: "line 2 eccentricity",
    2: "line 2 mean motion",
    3: "line 2 eccentricity with line 1 drag terms",
    4: "line 2 mean motion and eccentricity",
    6: "line 2 mean motion with line 1 drag terms",
}


def tle_checksum(line: str) -> int:
    """The modulo-10 checksum of a TLE line's first 68 columns: digits count their value,
    each minus sign one."""
    return sum(int(c) if c.isdigit() else c == "-" for c in line[:68]) % 10


def _check_line(number: int, line: str) -> str:
    if not isinstance(line, str):
        raise ValueError(f"TLE line {number} must be a string, not {type(line).__name__}")
    text = line.rstrip("\r\n ")
    if len(text) != _TLE_LENGTH:
        raise ValueError(f"TLE line {number} has {len(text)} characters, not {_TLE_LENGTH}: {text!r}")
    if not text.startswith(f"{number} "):
        raise ValueError(f"TLE line {number} must start with '{number} ': {text!r}")
    if not text[68].isdigit():
        raise ValueError(f"TLE line {number}'s checksum (column 69) is {text[68]!r}, not a digit")
    if int(text[68]) != tle_checksum(text):
        raise ValueError(
            f"TLE line {number}'s checksum is {text[68]}, its columns 1-68 sum to {tle_checksum(text)}"
        )
    return text


def parse_tle(line1: str, line2: str) -> Satrec:
    """A checked TLE as an initialised SGP4 ``Satrec`` (WGS-72 constants, as SGP4 defines).

    Raises a one-line ``ValueError`` naming the line and the field: a wrong length, line
    number, checksum, a field that is not a number, different satellite numbers, or an
    error code that ``sgp4`` reports for the elements (whose C++ parser never raises).
    """
    lines = _check_line(1, line1), _check_line(2, line2)
    for number, first, last, name, pattern in _FIELDS:
        field = lines[number - 1][first - 1 : last]
        if not re.fullmatch(pattern, field) or not re.search(r"\d", field):
            raise ValueError(f"TLE line {number} {name} (columns {first}-{last}) {field!r} is not a number")
    if lines[0][2:7] != lines[1][2:7]:
        raise ValueError(f"TLE lines 1 and 2 name satellites {lines[0][2:7]!r} and {lines[1][2:7]!r}")
    sat = Satrec.twoline2rv(lines[0], lines[1], WGS72)
    if sat.error:
        where = _ERROR_FIELDS.get(sat.error, "elements")
        raise ValueError(
            f"TLE rejected by SGP4 (error {sat.error}: {SGP4_ERRORS.get(sat.error)}); check {where}"
        )
    return sat


def tle_age_s(sat: Satrec, epoch_utc: datetime) -> float:
    """Seconds from the TLE's epoch to the mission epoch (negative if the TLE is newer)."""
    jd, fr = julian_date(epoch_utc)
    return ((jd - sat.jdsatepoch) + (fr - sat.jdsatepochF)) * SECONDS_PER_DAY


def propagate_teme(
    sat: Satrec, epoch_utc: datetime, t_s: np.ndarray | float, *, nan_on_failure: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """SGP4 position (m) and velocity (m/s) in TEME at mission times ``t_s`` after ``epoch_utc``.

    The dates go to ``sgp4_array`` as the epoch's whole Julian day and its fraction plus
    t/86400, so ``sgp4`` itself takes the difference to the TLE's epoch (ICD.md's
    (mission epoch − TLE epoch) + mission time) without rounding the ~2.46e6 days.
    Shapes (3,) for a scalar time, (n, 3) for n times. Raises ``ValueError`` if SGP4
    fails at a time (a decayed orbit), naming the first such time; ``nan_on_failure``: NaN
    rows at those times instead.
    """
    t = np.asarray(t_s, dtype=float)
    flat = np.atleast_1d(t).ravel()
    jd, fr = julian_date(epoch_utc)
    err, r_km, v_km_s = sat.sgp4_array(np.full(flat.shape, jd), fr + flat / SECONDS_PER_DAY)
    bad = np.flatnonzero(err)
    if bad.size and nan_on_failure:
        r_km[bad], v_km_s[bad] = np.nan, np.nan
    elif bad.size:
        code = int(err[bad[0]])
        raise ValueError(
            f"SGP4 fails at mission time {flat[bad[0]]:.3f} s (error {code}: {SGP4_ERRORS.get(code)})"
        )
    shape = (*t.shape, 3)
    return (r_km * 1e3).reshape(shape), (v_km_s * 1e3).reshape(shape)


def teme_to_ecef(
    r_teme_m: np.ndarray, v_teme_m_s: np.ndarray, epoch_utc: datetime, t_s: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """TEME → ECEF (pseudo Earth-fixed: no polar motion) at mission times ``t_s``.

    r_ecef = R3(θ) r_teme with θ = GMST(t); v_ecef = R3(θ) v_teme − ω_E × r_ecef with
    ω_E = [0, 0, dθ/dt], the IAU-82 formula's own rate (:func:`gmst_rate_rad_s`, about
    7.2921158e-5 rad/s), so that v_ecef is exactly the time derivative of r_ecef.
    ``r``, ``v`` of shape (..., 3), ``t_s`` broadcast against their leading shape.
    """
    theta = gmst_rad(epoch_utc, t_s)
    omega = gmst_rate_rad_s(epoch_utc, t_s)
    c, s = np.cos(theta), np.sin(theta)
    r = np.asarray(r_teme_m, dtype=float)
    v = np.asarray(v_teme_m_s, dtype=float)
    rx = c * r[..., 0] + s * r[..., 1]
    ry = -s * r[..., 0] + c * r[..., 1]
    r_ecef = np.stack([rx, ry, np.broadcast_to(r[..., 2], rx.shape)], axis=-1)
    vx = c * v[..., 0] + s * v[..., 1] + omega * ry
    vy = -s * v[..., 0] + c * v[..., 1] - omega * rx
    v_ecef = np.stack([vx, vy, np.broadcast_to(v[..., 2], vx.shape)], axis=-1)
    return r_ecef, v_ecef


@jit
def teme_to_ecef_one(r_teme_m: np.ndarray, gmst_rad_: float) -> np.ndarray:
    """R3(θ) r: one vector TEME → ECEF (compiled, for the filter's field evaluation)."""
    c, s = np.cos(gmst_rad_), np.sin(gmst_rad_)
    out = np.empty(3)
    out[0] = c * r_teme_m[0] + s * r_teme_m[1]
    out[1] = -s * r_teme_m[0] + c * r_teme_m[1]
    out[2] = r_teme_m[2]
    return out


def omega_orb_teme_orb(r_m: np.ndarray, v_m_s: np.ndarray, a_m_s2: np.ndarray) -> np.ndarray:
    """The ORB frame's exact angular velocity relative to TEME, in ORB axes (rad/s), vectorised.

    With z = r/|r|, y = h/|h| (h = r × v), x = y × z: ż = (v − z (z·v))/r has no y part,
    so ω_x = 0 and ω_y = (v·x)/r = |h|/r²; ẏ = (ḣ − y (y·ḣ))/|h| with ḣ = r × a gives
    ω_z = r (a·y)/|h|: the orbit plane turning about the radius under the out-of-plane
    acceleration (J2, drag), ~1e-7 rad/s in LEO against |h|/r² ~ 1e-3. This is
    :func:`hil.physics.orbit.omega_orb_eci_orb` over arrays of shape (..., 3).
    """
    r = np.asarray(r_m, dtype=float)
    h_vec = np.cross(r, v_m_s)
    h = np.linalg.norm(h_vec, axis=-1)
    r_norm = np.linalg.norm(r, axis=-1)
    a_w = np.sum(np.asarray(a_m_s2) * h_vec, axis=-1) / h
    return np.stack([np.zeros_like(h), h / r_norm**2, r_norm * a_w / h], axis=-1)
