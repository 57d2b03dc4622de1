"""An SGP4 orbit tabulated once, and interpolated (compiled) at any mission time.

The compiled filter needs r, v at arbitrary times and cannot call ``sgp4``: the table holds
SGP4's r, v every ``step_s`` seconds and :func:`hermite_rv` interpolates r by the cubic
Hermite polynomial through the two nodes around t with v as its derivative, and returns that
polynomial's derivative as v. For the ORB frame's out-of-plane rate (ω_z = r a·y/|h|,
:func:`hil.physics.tle.omega_orb_teme_orb`) the table also holds a = dv/dt, SGP4's velocity
differentiated centrally over ±0.5 s, interpolated linearly: the Hermite curve's own second
derivative is off by 5e-3 m/s² at a 30 s step, more than the ~1e-2 m/s² out-of-plane
acceleration it would serve; the linear a's out-of-plane part is good to ~1e-5 m/s²
(ω_z to ~1e-9 rad/s).

Measured against SGP4 at 1,000 random times over a day of a 15.2 rev/day LEO orbit
(``tests/hil/physics/test_ephemeris.py``), worst case of |Δr|, |Δv|:

| step | 10 s | 20 s | 30 s | 60 s | 90 s | 120 s |
|---|---|---|---|---|---|---|
| r | 2.3 cm | 4.7 cm | 7.2 cm | 0.37 m | 1.8 m | 5.7 m |
| v | 3.6 cm/s | 3.6 cm/s | 3.6 cm/s | 3.9 cm/s | 7.5 cm/s | 15 cm/s |

The truncation error goes as step⁴ (r) and step³ (v), but below ~60 s a floor shows: SGP4's
velocity is not exactly the derivative of its position (measured: they differ by up to
2.4 cm/s), so a Hermite curve that takes SGP4's v
as its slope is off by ~|Δv| step / 8 in r and ~|Δv| in v between the nodes. 30 s is the
default: r within 10 cm, v within 4 cm/s (5e-6 of |v|, an ORB-frame direction error of 1″).
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

import numpy as np
from sgp4.api import Satrec

from hil.jit import inline, jit
from hil.physics.tle import propagate_teme

__all__ = ["DEFAULT_STEP_S", "OrbitTable", "hermite_into", "hermite_rv", "orbit_table"]

DEFAULT_STEP_S = 30.0
_DIFF_S = 0.5  # half-interval of the central difference for a = dv/dt


@dataclass(frozen=True, slots=True)
class OrbitTable:
    """r (m), v (m/s) in TEME at mission times ``t0_s + k step_s``, k = 0 … n − 1."""

    t0_s: float
    step_s: float
    r_teme_m: np.ndarray  # (n, 3)
    v_teme_m_s: np.ndarray  # (n, 3)
    a_teme_m_s2: np.ndarray  # (n, 3), dv/dt by central differences of SGP4's v

    @property
    def t_end_s(self) -> float:
        return self.t0_s + self.step_s * (len(self.r_teme_m) - 1)

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:func:`hermite_rv` on this table."""
        return hermite_rv(
            float(t_s), self.t0_s, self.step_s, self.r_teme_m, self.v_teme_m_s, self.a_teme_m_s2
        )


def orbit_table(
    sat: Satrec,
    epoch_utc: datetime,
    t_start_s: float,
    t_end_s: float,
    step_s: float = DEFAULT_STEP_S,
    *,
    until_failure: bool = False,
) -> OrbitTable:
    """SGP4 tabulated from ``t_start_s`` to at least ``t_end_s`` (mission time) every ``step_s``.
    ``until_failure``: where SGP4 fails within the span (a TLE far from its epoch, a decaying
    orbit), the table ends at the last node before, instead of raising (if two nodes are left)."""
    if not step_s > 0.0 or not t_end_s >= t_start_s:
        raise ValueError(
            f"an orbit table needs step_s > 0 and t_end_s ≥ t_start_s, not {step_s}, {t_start_s}…{t_end_s}"
        )
    n = max(2, int(np.ceil((t_end_s - t_start_s) / step_s - 1e-9)) + 1)
    t = t_start_s + step_s * np.arange(n)
    if until_failure:
        r, v = propagate_teme(sat, epoch_utc, t, nan_on_failure=True)
        ahead, behind = (
            propagate_teme(sat, epoch_utc, t + d, nan_on_failure=True)[1] for d in (_DIFF_S, -_DIFF_S)
        )
        a = (ahead - behind) / (2.0 * _DIFF_S)
        bad = np.flatnonzero(~np.isfinite(np.hstack((r, v, a))).all(axis=1))
        end = bad[0] if bad.size else n
        if end < 2:
            propagate_teme(sat, epoch_utc, t[: end + 1])  # raises, saying where and why
        r, v, a = r[:end], v[:end], a[:end]
    else:
        r, v = propagate_teme(sat, epoch_utc, t)
        ahead, behind = (propagate_teme(sat, epoch_utc, t + d)[1] for d in (_DIFF_S, -_DIFF_S))
        a = (ahead - behind) / (2.0 * _DIFF_S)
    return OrbitTable(float(t_start_s), float(step_s), *(np.ascontiguousarray(x) for x in (r, v, a)))


@inline
def hermite_into(
    t_s: float,
    t0_s: float,
    step_s: float,
    r_tab: np.ndarray,
    v_tab: np.ndarray,
    a_tab: np.ndarray,
    r: np.ndarray,
    v: np.ndarray,
    a: np.ndarray,
) -> bool:
    """r (m), v (m/s) at ``t_s`` from the cubic Hermite interpolant of the table, and a (m/s²)
    interpolated linearly, into ``r``, ``v``, ``a`` (3,) each: whether ``t_s`` is inside the
    table (outside, all NaN: the hot path does not raise; the filter's finite check sees it).

    With s = (t − t_k)/h in [0, 1] between nodes k and k + 1:
    r(s) = (2s³−3s²+1) r_k + (s³−2s²+s) h v_k + (−2s³+3s²) r_k+1 + (s³−s²) h v_k+1,
    v = dr/dt (so r, v are consistent), a = (1 − s) a_k + s a_k+1.
    """
    n = r_tab.shape[0]
    x = (t_s - t0_s) / step_s
    if not (x >= 0.0 and x <= n - 1.0):
        for i in range(3):
            r[i] = v[i] = a[i] = np.nan
        return False
    k = min(int(x), n - 2)
    s = x - k
    s2 = s * s
    s3 = s2 * s
    h = step_s
    p00, p10, p01, p11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
    d00, d10, d01, d11 = 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s, 3 * s2 - 2 * s
    for i in range(3):
        r0, r1 = r_tab[k, i], r_tab[k + 1, i]
        hv0, hv1 = h * v_tab[k, i], h * v_tab[k + 1, i]
        r[i] = p00 * r0 + p10 * hv0 + p01 * r1 + p11 * hv1
        v[i] = (d00 * r0 + d10 * hv0 + d01 * r1 + d11 * hv1) / h
        a[i] = (1.0 - s) * a_tab[k, i] + s * a_tab[k + 1, i]
    return True


@jit
def hermite_rv(
    t_s: float, t0_s: float, step_s: float, r_tab: np.ndarray, v_tab: np.ndarray, a_tab: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`hermite_into` into new arrays."""
    r, v, a = np.empty(3), np.empty(3), np.empty(3)
    hermite_into(t_s, t0_s, step_s, r_tab, v_tab, a_tab, r, v, a)
    return r, v, a
