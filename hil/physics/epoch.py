"""The mission epoch: an ISO 8601 UTC date, its Julian date and the Greenwich sidereal time.

MODEL.md: the Earth's rotation from the UTC epoch by GMST (IAU-82) with UT1 = UTC (the
≤ 0.9 s of UT1 − UTC, ≤ 6.6e-5 rad of rotation, neglected). Julian dates travel as two
floats, a whole part and a fraction of a day, as the ``sgp4`` package takes them: one float
of ~2.46e6 days holds only ~40 µs.
"""

from __future__ import annotations

import math
from datetime import UTC, date, datetime, timedelta

import numpy as np

from hil.physics.orbit import OMEGA_EARTH_RAD_S

__all__ = [
    "GMST_EXAMPLE",
    "gmst_iau82_rad",
    "gmst_rad",
    "gmst_rate_rad_s",
    "julian_date",
    "parse_epoch_utc",
]

JD_J2000 = 2451545.0  # 2000-01-01T12:00 TT; here read on the UT1 = UTC scale, as IAU-82 does
_JD_2000_01_01 = 2451544.5  # 2000-01-01T00:00
SECONDS_PER_DAY = 86400.0
DAYS_PER_CENTURY = 36525.0
# IAU-82 GMST, Vallado (2013) eq. 3-47: seconds of time, T in Julian centuries of UT1 from J2000.
_GMST_C0_S = 67310.54841
_GMST_C1_S = 876600.0 * 3600.0 + 8640184.812866
_GMST_C2_S = 0.093104
_GMST_C3_S = -6.2e-6

# Vallado (2013), Example 3-5: 1992 August 20, 12:14 UT1 → θ_GMST = 152.578787886°.
GMST_EXAMPLE = (datetime(1992, 8, 20, 12, 14, tzinfo=UTC), 152.578787886)

_EXAMPLE_TEXT = "like 2026-03-20T12:00:00Z"


def parse_epoch_utc(text: str, what: str = "epoch_utc") -> datetime:
    """An ISO 8601 date and time in UTC (``Z`` or ``+00:00``) as an aware ``datetime``.

    Raises a one-line ``ValueError`` naming ``what`` and what is wrong: not a date and
    time, no time zone, or a zone other than UTC.
    """
    if not isinstance(text, str):
        raise ValueError(f"{what} must be a string {_EXAMPLE_TEXT}, not {type(text).__name__}")
    stripped = text.strip()
    if "T" not in stripped.upper() and " " not in stripped:
        raise ValueError(f"{what} {text!r} has no time of day; write a date and time {_EXAMPLE_TEXT}")
    try:
        when = datetime.fromisoformat(stripped)
    except ValueError as exc:
        raise ValueError(
            f"{what} {text!r} is not an ISO 8601 date and time {_EXAMPLE_TEXT} ({exc})"
        ) from None
    offset = when.utcoffset()
    if offset is None:
        raise ValueError(f"{what} {text!r} has no time zone; write it in UTC with a Z, {_EXAMPLE_TEXT}")
    if offset != timedelta(0):
        raise ValueError(f"{what} {text!r} is not UTC ({when.tzname()}); convert it to UTC and write Z")
    return when.astimezone(UTC)


def julian_date(when: datetime) -> tuple[float, float]:
    """Julian date of an aware UTC ``datetime`` as (whole part ending in .5, fraction of day).

    The fraction counts from 0 h UTC and is exact to the microsecond of ``when``.
    """
    if when.utcoffset() is None:
        raise ValueError(f"{when.isoformat()} has no time zone; give a UTC datetime")
    utc = when.astimezone(UTC)
    whole = _JD_2000_01_01 + (utc.date() - date(2000, 1, 1)).days
    micro = ((utc.hour * 60 + utc.minute) * 60 + utc.second) * 1_000_000 + utc.microsecond
    return float(whole), micro / (SECONDS_PER_DAY * 1e6)


def gmst_iau82_rad(jd_ut1: np.ndarray | float, fraction: np.ndarray | float = 0.0) -> np.ndarray:
    """Greenwich mean sidereal time (IAU-82, Vallado eq. 3-47) in [0, 2π), radians.

    The Julian date of UT1 is ``jd_ut1 + fraction`` (broadcast; either may carry the
    fraction). The large term ``876600 h · T`` is whole days plus the day's fraction, so
    it is reduced to the fraction before it is added: no precision is lost to the ~1e9 s
    the formula reaches before its modulo.
    """
    jd = np.asarray(jd_ut1, dtype=float)
    fr = np.asarray(fraction, dtype=float)
    whole_days, frac_days = np.divmod(jd - JD_J2000, 1.0)  # exact for a float Julian date
    fr_total = frac_days + fr
    t_cent = (whole_days + fr_total) / DAYS_PER_CENTURY
    # 876600 h · 3600 s/h · T = 86400 s · (days since J2000); only its fraction matters.
    seconds = (
        _GMST_C0_S
        + SECONDS_PER_DAY * np.mod(fr_total, 1.0)
        + ((_GMST_C1_S - 876600.0 * 3600.0) + (_GMST_C2_S + _GMST_C3_S * t_cent) * t_cent) * t_cent
    )
    return np.mod(seconds, SECONDS_PER_DAY) * (2.0 * np.pi / SECONDS_PER_DAY)


def gmst_rad(epoch_utc: datetime, t_s: np.ndarray | float = 0.0) -> np.ndarray:
    """GMST (IAU-82, UT1 = UTC) at ``epoch_utc`` plus mission time ``t_s`` (s), radians.

    Vectorised over ``t_s``; a scalar time gives a 0-d array.
    """
    jd, fr = julian_date(epoch_utc)
    return gmst_iau82_rad(jd, fr + np.asarray(t_s, dtype=float) / SECONDS_PER_DAY)


def gmst_rate_rad_s(epoch_utc: datetime, t_s: np.ndarray | float = 0.0) -> np.ndarray:
    """dθ_GMST/dt of the IAU-82 formula (rad/s): ≈ 7.2921158e-5, the rate TEME turns at in ECEF.

    1 + (8640184.812866 + 2·0.093104 T − 3·6.2e-6 T²) / 36525 / 86400 sidereal seconds per
    second of UT1, times 2π/86400.
    """
    jd, fr = julian_date(epoch_utc)
    t_cent = ((jd - JD_J2000) + fr + np.asarray(t_s, dtype=float) / SECONDS_PER_DAY) / DAYS_PER_CENTURY
    d_seconds = 1.0 + (
        (_GMST_C1_S - 876600.0 * 3600.0) + (2.0 * _GMST_C2_S + 3.0 * _GMST_C3_S * t_cent) * t_cent
    ) / (DAYS_PER_CENTURY * SECONDS_PER_DAY)
    return d_seconds * (2.0 * np.pi / SECONDS_PER_DAY)


def earth_rotation(epoch_utc: str, gmst0_deg: float) -> tuple[float, float]:
    """The Earth's rotation angle at mission time 0 (rad) and its rate (rad/s): GMST (IAU-82)
    from an ISO 8601 epoch, or with none ``gmst0_deg`` (NaN: 0) turning at the sidereal rate."""
    if epoch_utc:
        when = parse_epoch_utc(epoch_utc)
        return float(gmst_rad(when)), float(gmst_rate_rad_s(when))
    return (0.0 if math.isnan(gmst0_deg) else math.radians(gmst0_deg)), OMEGA_EARTH_RAD_S
