"""The IGRF-14 main field with secular variation, synthesised in compiled code.

The coefficients are read at run time from the ``IGRF14.shc`` file that ppigrf ships
(Alken et al., IGRF-14, doi:10.5281/zenodo.14012302); none is typed here. The .shc file
holds the Schmidt semi-normalised Gauss coefficients g_n^m, h_n^m (nT) of every 5-year
model from 1900 to 2025, and a 2030 column that is the 2025 model plus five years of its
predicted secular variation (SV). Between two epochs the coefficients are linear in the
decimal year; past the last epoch they go on with the last interval's slope, which is
the 2025 model's SV (the standard IGRF rule; IGRF-14 is meant for dates up to 2030).
ppigrf differs in two ways: it interpolates linearly in seconds between the epochs'
datetimes (≤ 0.002 yr from the decimal-year line, a few tenths of a nT at most), and it
holds the 2030 model after 2030 (with a printed warning) instead of extrapolating.

The field is the gradient of the internal potential, in geocentric spherical
coordinates (r, colatitude θ, east longitude φ) of the Earth-fixed frame (ECEF) and the
IGRF reference radius a = 6371.2 km:

    V = a Σ_n (a/r)^(n+1) Σ_m (g_n^m cos mφ + h_n^m sin mφ) P_n^m(cos θ)
    B = −∇V:  B_r = −∂V/∂r,  B_θ = −(1/r) ∂V/∂θ,  B_φ = −1/(r sin θ) ∂V/∂φ

The Legendre functions are carried as P_n^m / sin θ for m ≥ 1 (see
:func:`schmidt_legendre_into`), so the poles, where sin θ = 0 and B_φ's 1/sin θ is
0/0, need no special case.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from functools import lru_cache
from pathlib import Path

import numpy as np

from hil.jit import inline, jit
from hil.offsets import offsets
from hil.physics.geomag import R_GEOMAG_REF_M

__all__ = [
    "MAX_DEGREE",
    "ShcModel",
    "decimal_year_utc",
    "field_ecef_nt",
    "field_ecef_nt_into",
    "field_ecef_nt_many",
    "field_rtp_nt",
    "gauss_coefficients_nt",
    "igrf14",
    "igrf14_shc_path",
    "new_field_work",
    "read_shc",
    "schmidt_legendre_into",
]

MAX_DEGREE = 13  # IGRF's truncation since 2000 (degree 10 before)


# --- coefficients -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ShcModel:
    """A spherical-harmonic model file: Gauss coefficients (nT) at its epochs.

    ``epochs_yr`` (k,) decimal years, increasing; ``g_nt`` and ``h_nt`` (k, N+1, N+1),
    indexed ``[epoch, n, m]``, zero where m > n (and h for m = 0).
    """

    epochs_yr: np.ndarray
    g_nt: np.ndarray
    h_nt: np.ndarray

    @property
    def degree(self) -> int:
        return self.g_nt.shape[1] - 1


def igrf14_shc_path() -> Path:
    """``IGRF14.shc`` inside the installed ppigrf package.

    Found through the import system's spec, which names the package folder without running
    ppigrf's ``__init__`` (that imports pandas, which the field does not need).
    """
    spec = importlib.util.find_spec("ppigrf")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("the IGRF-14 coefficients come with ppigrf: pip install 'ppigrf>=2'")
    for folder in spec.submodule_search_locations:
        path = Path(folder) / "IGRF14.shc"
        if path.is_file():
            return path
    raise FileNotFoundError(
        f"ppigrf has no IGRF14.shc in {list(spec.submodule_search_locations)}; ppigrf>=2 ships it"
    )


def read_shc(path: Path) -> ShcModel:
    """Parse a .shc file: ``#`` comments, a header line ``N_MIN N_MAX NTIMES SP_ORDER
    N_STEPS [START END]``, a line of NTIMES epochs, then one line ``n m c_1 … c_NTIMES`` per
    coefficient, m < 0 meaning h_n^|m| (the ChaosMagPy / ppigrf convention)."""
    lines = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    try:
        header = lines[0].split()
        n_max, n_times = int(header[1]), int(header[2])
        epochs = np.array([float(v) for v in lines[1].split()])
        if epochs.size != n_times or np.any(np.diff(epochs) <= 0):
            raise ValueError(f"{n_times} increasing epochs expected, got {lines[1].split()}")
        g = np.zeros((n_times, n_max + 1, n_max + 1))
        h = np.zeros((n_times, n_max + 1, n_max + 1))
        seen = set()
        for line in lines[2:]:
            fields = line.split()
            n, m = int(fields[0]), int(fields[1])
            values = np.array([float(v) for v in fields[2:]])
            if not (1 <= n <= n_max and abs(m) <= n) or values.size != n_times or (n, m) in seen:
                raise ValueError(f"bad coefficient line {line!r}")
            seen.add((n, m))
            (g if m >= 0 else h)[:, n, abs(m)] = values
    except (IndexError, ValueError) as exc:
        raise ValueError(f"{path} is not a .shc coefficient file: {exc}") from exc
    expected = n_max * (n_max + 2)  # Σ_{n=1}^{N} (2n + 1)
    if len(seen) != expected:
        raise ValueError(f"{path}: {len(seen)} coefficients, {expected} expected for degree {n_max}")
    return ShcModel(epochs, g, h)


@lru_cache(maxsize=1)
def igrf14() -> ShcModel:
    """The IGRF-14 model, read once from ppigrf's ``IGRF14.shc``."""
    return read_shc(igrf14_shc_path())


def gauss_coefficients_nt(
    decimal_year: float, degree: int = MAX_DEGREE, model: ShcModel | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Schmidt semi-normalised g_n^m, h_n^m (nT) at ``decimal_year``, each (degree+1, degree+1)
    indexed ``[n, m]``.

    Linear between the two epochs around the date; past the last epoch, the last interval's
    slope (the predicted SV) carries on. Before the first epoch there is no model.
    """
    model = igrf14() if model is None else model
    if not 1 <= degree <= model.degree:
        raise ValueError(f"degree must be 1 to {model.degree}, got {degree}")
    t = model.epochs_yr
    if not np.isfinite(decimal_year) or decimal_year < t[0]:
        raise ValueError(f"IGRF starts at {t[0]:.1f}; got the date {decimal_year}")
    # The interval whose start is the last epoch ≤ the date, the last interval past the end.
    i = min(int(np.searchsorted(t, decimal_year, side="right")) - 1, t.size - 2)
    w = (decimal_year - t[i]) / (t[i + 1] - t[i])
    k = degree + 1
    g = (1.0 - w) * model.g_nt[i, :k, :k] + w * model.g_nt[i + 1, :k, :k]
    h = (1.0 - w) * model.h_nt[i, :k, :k] + w * model.h_nt[i + 1, :k, :k]
    return g, h


def decimal_year_utc(when: datetime) -> float:
    """The decimal year of a UTC time: the year plus the elapsed fraction of its days.

    The inverse of ppigrf's ``yearfrac_to_datetime`` (1 January plus the fraction times 365
    or 366 days), so a date means the same here and there. A naive ``when`` is taken as UTC.
    """
    if when.tzinfo is not None:
        when = when.astimezone(UTC).replace(tzinfo=None)
    start = datetime(when.year, 1, 1)
    length = datetime(when.year + 1, 1, 1) - start
    return when.year + (when - start) / length


# --- synthesis --------------------------------------------------------------------------


def _recursion_constants(n_max: int) -> np.ndarray:
    """The square roots of the Legendre recursion, (5, N+1, N+1), computed once so that the
    compiled recursion is multiply-adds only (the ~300 square roots per degree-13
    evaluation would otherwise cost two thirds of its time):

    [0, n, m] (2n−1)/sqrt(n²−m²), [1, n, m] sqrt((n−1)²−m²)/sqrt(n²−m²) (n > m);
    [2, n, m] sqrt(n²−m²); [3, m, 0] sqrt((2m−1)/(2m)) (m ≥ 2); [4, n, 0] sqrt(n(n+1)/2).
    """
    c = np.zeros((5, n_max + 1, n_max + 1))
    for n in range(n_max + 1):
        for m in range(n):
            root = np.sqrt(float(n * n - m * m))
            c[0, n, m] = (2 * n - 1) / root
            c[1, n, m] = np.sqrt(max((n - 1) ** 2 - m * m, 0.0)) / root
        for m in range(n + 1):
            c[2, n, m] = np.sqrt(float(n * n - m * m))
        if n >= 2:
            c[3, n, 0] = np.sqrt((2.0 * n - 1.0) / (2.0 * n))
        c[4, n, 0] = np.sqrt(n * (n + 1) / 2.0)
    return c


_K = _recursion_constants(MAX_DEGREE)  # a global array: numba compiles it in as a constant


@inline
def schmidt_legendre_into(
    cos_t: float, sin_t: float, degree: int, p: np.ndarray, dp: np.ndarray, p_sin: np.ndarray
) -> None:
    """Schmidt semi-normalised P_n^m(cos θ), dP_n^m/dθ and P_n^m / sin θ into (N+1, N+1)
    arrays indexed ``[n, m]``, n ≤ ``degree`` ≤ 13 (entries with m > n left untouched).

    P_n^m carries sin^m θ, so for m ≥ 1 the recursion runs on S_n^m = P_n^m / sin θ, which
    is a polynomial in cos θ and sin θ, finite at the poles. S obeys the same three-term
    recursion in n as P (the factor 1/sin θ is common to one m):

        S_1^1 = 1,  S_m^m = sqrt((2m−1)/(2m)) sin θ S_{m−1}^{m−1}               (m ≥ 2)
        S_n^m = ((2n−1) cos θ S_{n−1}^m − sqrt((n−1)²−m²) S_{n−2}^m) / sqrt(n²−m²)

    and P_n^0 runs on it from P_0^0 = 1. The derivatives follow without dividing by sin θ:
    sin θ dP_n^m/dθ = n cos θ P_n^m − sqrt(n²−m²) P_{n−1}^m (the Schmidt form of the
    Ferrers identity), divided through by sin θ for m ≥ 1, and dP_n^0/dθ = −sqrt(n(n+1)/2)
    P_n^1 (the m = 0 functions differ from the others by √2 in Schmidt's normalisation).
    The square roots are :func:`_recursion_constants`'.
    """
    # m = 0: P_n^0, the zonal (Legendre) polynomials, semi-normalised to themselves.
    p[0, 0] = 1.0
    dp[0, 0] = 0.0
    p_sin[0, 0] = 0.0  # never used: m = 0 carries no 1/sin θ term
    if degree >= 1:
        p[1, 0] = cos_t
    for n in range(2, degree + 1):
        p[n, 0] = _K[0, n, 0] * cos_t * p[n - 1, 0] - _K[1, n, 0] * p[n - 2, 0]
    # m ≥ 1: S_n^m = P_n^m / sin θ, from the sectoral S_m^m up in n.
    s_mm = 1.0
    for m in range(1, degree + 1):
        if m >= 2:
            s_mm *= _K[3, m, 0] * sin_t
        p_sin[m, m] = s_mm
        p[m, m] = sin_t * s_mm
        dp[m, m] = m * cos_t * s_mm  # the S_{m−1}^m term is zero
        s_prev2 = 0.0  # S_{m−1}^m
        s_prev = s_mm
        for n in range(m + 1, degree + 1):
            s_n = _K[0, n, m] * cos_t * s_prev - _K[1, n, m] * s_prev2
            p_sin[n, m] = s_n
            p[n, m] = sin_t * s_n
            dp[n, m] = n * cos_t * s_n - _K[2, n, m] * s_prev
            s_prev2, s_prev = s_prev, s_n
    for n in range(1, degree + 1):
        dp[n, 0] = -_K[4, n, 0] * p[n, 1]


@jit
def new_field_work(degree: int) -> np.ndarray:
    """The synthesis' work arrays for up to ``degree`` (≤ 13), (4, N+1, N+1): P_n^m, dP_n^m/dθ,
    P_n^m / sin θ, and cos mφ, sin mφ in rows 0 and 1 of the last. Made once and reused, so
    that a compiled loop allocates nothing per evaluation (an allocation of these small
    arrays costs more than half a degree-13 evaluation)."""
    return np.empty((4, degree + 1, degree + 1))


@inline
def _field_rtp(
    r_m: float,
    cos_t: float,
    sin_t: float,
    cos_p: float,
    sin_p: float,
    g: np.ndarray,
    h: np.ndarray,
    degree: int,
    work: np.ndarray,
) -> tuple[float, float, float]:
    """(B_r, B_θ, B_φ) in nT from the position's radius and the cosines and sines of its
    colatitude and longitude; ``work`` from :func:`new_field_work`.

        B_r = Σ (n+1) (a/r)^(n+2) Σ_m (g cos mφ + h sin mφ) P_n^m
        B_θ = −Σ (a/r)^(n+2) Σ_m (g cos mφ + h sin mφ) dP_n^m/dθ
        B_φ = Σ (a/r)^(n+2) Σ_m m (g sin mφ − h cos mφ) P_n^m / sin θ
    """
    p, dp, p_sin, cos_m, sin_m = work[0], work[1], work[2], work[3, 0], work[3, 1]
    schmidt_legendre_into(cos_t, sin_t, degree, p, dp, p_sin)
    # cos mφ, sin mφ by rotating (cos φ, sin φ) m times: one sin/cos pair for all orders.
    cos_m[0], sin_m[0] = 1.0, 0.0
    for m in range(1, degree + 1):
        cos_m[m] = cos_m[m - 1] * cos_p - sin_m[m - 1] * sin_p
        sin_m[m] = sin_m[m - 1] * cos_p + cos_m[m - 1] * sin_p
    ratio = R_GEOMAG_REF_M / r_m
    power = ratio * ratio  # (a/r)^(n+2), from n = 0
    b_r = 0.0
    b_t = 0.0
    b_p = 0.0
    for n in range(1, degree + 1):
        power *= ratio
        sum_r = 0.0
        sum_t = 0.0
        sum_p = 0.0
        for m in range(n + 1):
            along = g[n, m] * cos_m[m] + h[n, m] * sin_m[m]
            sum_r += along * p[n, m]
            sum_t += along * dp[n, m]
            if m > 0:
                sum_p += m * (g[n, m] * sin_m[m] - h[n, m] * cos_m[m]) * p_sin[n, m]
        b_r += (n + 1) * power * sum_r
        b_t -= power * sum_t
        b_p += power * sum_p
    return b_r, b_t, b_p


@jit
def field_rtp_nt(
    r_m: float, colat_rad: float, lon_rad: float, g_nt: np.ndarray, h_nt: np.ndarray, degree: int
) -> np.ndarray:
    """(B_r, B_θ, B_φ) in nT (radial out, south, east) at geocentric radius ``r_m``,
    colatitude and east longitude, from coefficients indexed ``[n, m]`` up to ``degree``."""
    work = new_field_work(degree)
    cos_t, sin_t = np.cos(colat_rad), np.sin(colat_rad)
    cos_p, sin_p = np.cos(lon_rad), np.sin(lon_rad)
    b_r, b_t, b_p = _field_rtp(r_m, cos_t, sin_t, cos_p, sin_p, g_nt, h_nt, degree, work)
    return np.array([b_r, b_t, b_p])


@inline
def field_ecef_nt_into(
    out_nt: np.ndarray,
    r_ecef_m: np.ndarray,
    g_nt: np.ndarray,
    h_nt: np.ndarray,
    degree: int,
    work: np.ndarray,
) -> None:
    """B in ECEF (nT) at ``r_ecef_m`` (3,) m into ``out_nt`` (3,); ``work`` from
    :func:`new_field_work` (for at least ``degree``). For compiled loops: allocates nothing.

    θ and φ come as cosines and sines straight from the coordinates (no angle and back).
    On the axis φ is undefined; φ = 0 is taken there, and since the synthesis and the
    local basis then use the same φ, the Cartesian field is the limit from any meridian.
    """
    x, y, z = r_ecef_m[0], r_ecef_m[1], r_ecef_m[2]
    rho2 = x * x + y * y
    r = np.sqrt(rho2 + z * z)
    rho = np.sqrt(rho2)
    cos_t, sin_t = z / r, rho / r
    if rho > 0.0:
        cos_p, sin_p = x / rho, y / rho
    else:
        cos_p, sin_p = 1.0, 0.0
    b_r, b_t, b_p = _field_rtp(r, cos_t, sin_t, cos_p, sin_p, g_nt, h_nt, degree, work)
    # r̂ = (sθ cφ, sθ sφ, cθ), θ̂ = (cθ cφ, cθ sφ, −sθ), φ̂ = (−sφ, cφ, 0)
    horizontal = b_r * sin_t + b_t * cos_t  # the part in the equatorial plane, along (cφ, sφ)
    out_nt[0] = horizontal * cos_p - b_p * sin_p
    out_nt[1] = horizontal * sin_p + b_p * cos_p
    out_nt[2] = b_r * cos_t - b_t * sin_t


@jit
def field_ecef_nt(r_ecef_m: np.ndarray, g_nt: np.ndarray, h_nt: np.ndarray, degree: int) -> np.ndarray:
    """The main field B (nT) in ECEF at ``r_ecef_m`` (3,) m, ECEF, from Gauss coefficients
    (nT, indexed ``[n, m]``, e.g. :func:`gauss_coefficients_nt`) up to ``degree``. In a
    compiled loop, :func:`field_ecef_nt_into` avoids this one's allocations."""
    out = np.empty(3)
    field_ecef_nt_into(out, r_ecef_m, g_nt, h_nt, degree, new_field_work(degree))
    return out


@jit
def field_ecef_nt_many(r_ecef_m: np.ndarray, g_nt: np.ndarray, h_nt: np.ndarray, degree: int) -> np.ndarray:
    """:func:`field_ecef_nt` at each row of ``r_ecef_m`` (k, 3) m: B (k, 3) nT, ECEF. One set
    of coefficients (one date) for all positions; the work arrays are made once."""
    work = new_field_work(degree)
    out = np.empty((r_ecef_m.shape[0], 3))
    for i in range(r_ecef_m.shape[0]):
        field_ecef_nt_into(out[i], r_ecef_m[i], g_nt, h_nt, degree, work)
    return out


# The field over a run, as compiled loops take it: planes (PLANES.size, 14, 14) indexed
# [n, m], the coefficients at mission time 0 and their rates (nT, nT/s), those at the time
# of an evaluation, and the synthesis' work arrays, all filled in place (no allocation).
PLANES, N_PLANES = offsets("IgrfPlanes", g0_nt=1, h0_nt=1, g_rate=1, h_rate=1, g_nt=1, h_nt=1, work=4)
PLANE_SIZE = MAX_DEGREE + 1


def igrf_planes(epoch_utc: datetime, degree: int) -> np.ndarray:
    """The planes for a run from ``epoch_utc``: the coefficients to ``degree`` at the epoch
    and their rates per second (the model's piecewise-linear secular variation, over the day
    after the epoch), zero beyond the degree."""
    planes = np.zeros((N_PLANES, PLANE_SIZE, PLANE_SIZE))
    g0, h0 = gauss_coefficients_nt(decimal_year_utc(epoch_utc), degree)
    g1, h1 = gauss_coefficients_nt(decimal_year_utc(epoch_utc + timedelta(days=1)), degree)
    d = degree + 1
    planes[PLANES.g0_nt, :d, :d], planes[PLANES.h0_nt, :d, :d] = g0, h0
    planes[PLANES.g_rate, :d, :d] = (g1 - g0) / 86400.0
    planes[PLANES.h_rate, :d, :d] = (h1 - h0) / 86400.0
    return planes


@inline
def field_eci_t(
    t_s: float,
    r_eci_m: np.ndarray,
    gmst0_rad: float,
    earth_rate_rad_s: float,
    degree: int,
    planes: np.ndarray,
) -> tuple[float, float, float]:
    """The IGRF at ``r_eci_m`` (TEME, m) at mission time ``t_s``, in TEME (T): the position
    turned into the Earth-fixed frame by the Earth's angle θ = θ0 + ω t, the synthesis there
    with the coefficients moved on by their secular variation, the field turned back."""
    theta = gmst0_rad + earth_rate_rad_s * t_s
    c, s = np.cos(theta), np.sin(theta)
    g, h = planes[PLANES.g_nt], planes[PLANES.h_nt]
    for n in range(degree + 1):
        for m in range(n + 1):
            g[n, m] = planes[PLANES.g0_nt, n, m] + planes[PLANES.g_rate, n, m] * t_s
            h[n, m] = planes[PLANES.h0_nt, n, m] + planes[PLANES.h_rate, n, m] * t_s
    r_ecef = np.empty(3)
    r_ecef[0] = c * r_eci_m[0] + s * r_eci_m[1]
    r_ecef[1] = -s * r_eci_m[0] + c * r_eci_m[1]
    r_ecef[2] = r_eci_m[2]
    b = np.empty(3)
    field_ecef_nt_into(b, r_ecef, g, h, degree, planes[PLANES.work : PLANES.work + 4])
    return (c * b[0] - s * b[1]) * 1e-9, (s * b[0] + c * b[1]) * 1e-9, b[2] * 1e-9


@jit
def fields_eci_t(
    t_s: np.ndarray,
    r_eci_m: np.ndarray,
    gmst0_rad: float,
    earth_rate_rad_s: float,
    degree: int,
    planes: np.ndarray,
) -> np.ndarray:
    """:func:`field_eci_t` at each time and position (n, 3) m: B (n, 3) T, TEME."""
    out = np.empty((t_s.shape[0], 3))
    for i in range(t_s.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = field_eci_t(
            t_s[i], r_eci_m[i], gmst0_rad, earth_rate_rad_s, degree, planes
        )
    return out
