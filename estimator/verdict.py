"""Whether a run's estimates can be trusted, from what the frames alone tell (no truth):
HEALTHY, SUSPECT or FAILED, with the reasons (docs/accuracy.md, the verdict).

Everything is judged over the run's last part (the last LAST_PART of its mission time, at
least LAST_PART_MIN_S): a cold start spends its first minutes converging, and what matters
is where the filter ended. The thresholds and the error rates they were chosen for are in
docs/accuracy.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimator.rows import GYRO_BIAS, MAG_OFFSET, NU, ROW, Sensor
from hil.config.filter import FilterConfig
from hil.icd.records import Mode

HEALTHY, SUSPECT, FAILED = "HEALTHY", "SUSPECT", "FAILED"
LAST_PART, LAST_PART_MIN_S = 0.25, 60.0
CHI2_3_99 = 11.345  # χ²(3) at 99 %: a consistent filter's NIS is inside 99 % of the time
# FAILED below these, SUSPECT below the second (docs/accuracy.md, the verdict: measured).
TRACKING_FAILED, TRACKING_SUSPECT = 0.5, 0.95
NIS_INSIDE_FAILED, NIS_INSIDE_SUSPECT = 0.8, 0.95
MEAN_NIS_SUSPECT = (0.2, 10.0)  # the magnetometer's mean NIS over the last part (3 if consistent)
WHITENESS_SUSPECT = 0.3  # lag-1 autocorrelation of the magnetometer's innovations
BOUND_SIGMAS = 4.0  # an augmented state this many start-up σ from zero: at its bound
RATE_TOLERANCE = 0.05  # a board's frame rate this far from its description
# A shorter run that is not tracking may be converging still: SUSPECT rather than FAILED.
# 1.5× the slowest cold start measured (289 s, docs/accuracy.md, the verdict).
CONVERGE_WITHIN_S = 450.0

CAUSES = (
    "calibration (A, M, x0), units or axes of the readings (the bus profile), the orbit or epoch, the clock"
)


@dataclass(frozen=True)
class Verdict:
    word: str  # HEALTHY, SUSPECT or FAILED
    reasons: tuple[str, ...]  # why, in words (empty when HEALTHY)
    figures: dict[str, Any] = field(default_factory=dict)  # what it was judged on

    @property
    def empty(self) -> bool:
        """No estimate at all (no row, or no magnetometer reading taken): nothing was judged
        (exit status 2, not FAILED's 1)."""
        return not self.figures

    def as_dict(self) -> dict[str, Any]:
        return {"verdict": self.word, "reasons": list(self.reasons), **self.figures}

    def line(self) -> str:
        """The verdict in one line; FAILED with the likely causes in the user's terms."""
        if self.word == HEALTHY:
            return "HEALTHY: " + self.figures_line()
        text = f"{self.word}: " + "; ".join(self.reasons)
        return text + (f". Likely causes: {CAUSES}" if self.word == FAILED else "")

    def figures_line(self) -> str:
        f = self.figures
        return (
            f"over the last {f['last_part_s']:.0f} s, TRACKING {100 * f['tracking_share']:.0f} %, "
            f"magnetometer NIS inside its 99 % band {100 * f['mag_nis_inside']:.0f} %, "
            f"{f['divergence_resets']} divergence resets"
        )


def last_part(t_s: np.ndarray) -> np.ndarray:
    """The rows of the run's last part (a mask)."""
    span = t_s[-1] - t_s[0]
    start = t_s[-1] - max(LAST_PART * span, min(LAST_PART_MIN_S, span))
    return t_s >= start


def lag1_autocorrelation(nu: np.ndarray) -> float:
    """The innovations' lag-1 autocorrelation, averaged over the axes (0: white)."""
    if len(nu) < 3:
        return float("nan")
    d = nu - nu.mean(axis=0)
    den = (d * d).sum(axis=0)
    ok = den > 0
    if not ok.any():
        return float("nan")
    return float(np.mean((d[1:] * d[:-1]).sum(axis=0)[ok] / den[ok]))


def judge(
    rows: np.ndarray,
    counts: Mapping[str, int],
    *,
    start_sigmas: Mapping[str, float] | None = None,
    rates_hz: Mapping[str, tuple[float, float]] | None = None,
) -> Verdict:
    """The verdict on a run's rows (estimator.rows) and counts (the estimator's).
    ``start_sigmas``: each augmented state's start-up 1-σ (gyro_bias rad/s, mag_offset µT);
    ``rates_hz``: per board (gyro, mag), the rate described and the rate seen."""
    # The attitude comes from the field: with no magnetometer reading taken, the rows are the
    # start-up guess turned by the gyro.
    if not len(rows) or not counts.get("mag_updates", 0):
        return Verdict(FAILED, ("no estimate at all",), {})
    t = rows[:, ROW.t_s]
    last = last_part(t)
    tail = rows[last]
    mag = tail[tail[:, ROW.kind] == Sensor.MAG]
    tracking = float(np.mean(tail[:, ROW.mode] == Mode.TRACKING))
    nis = mag[:, ROW.nis]
    nis = nis[np.isfinite(nis)]
    inside = float(np.mean(nis <= CHI2_3_99)) if len(nis) else 0.0
    mean_nis = float(np.mean(nis)) if len(nis) else float("nan")
    white = lag1_autocorrelation(mag[:, NU][np.all(np.isfinite(mag[:, NU]), axis=1)])
    resets = int(counts.get("divergence_resets", 0) + counts.get("divergence_restarts", 0))
    disagree = int(counts.get("gyro_field_disagreements", 0))
    figures = {
        "last_part_s": float(t[-1] - t[last][0]),
        "tracking_share": tracking,
        "mag_nis_inside": inside,
        "mag_nis_mean": mean_nis,
        "mag_innovation_lag1": white,
        "divergence_resets": resets,
        "gyro_field_disagreements": disagree,
    }
    failed, suspect = [], []
    if tracking < TRACKING_FAILED:
        failed.append(f"TRACKING only {100 * tracking:.0f} % of the last {figures['last_part_s']:.0f} s")
    elif tracking < TRACKING_SUSPECT:
        suspect.append(f"TRACKING {100 * tracking:.0f} % of the last {figures['last_part_s']:.0f} s")
    if inside < NIS_INSIDE_FAILED:
        failed.append(
            f"the magnetometer's NIS inside its 99 % band only {100 * inside:.0f} % of the last part"
        )
    elif inside < NIS_INSIDE_SUSPECT:
        suspect.append(f"the magnetometer's NIS inside its 99 % band {100 * inside:.0f} % of the last part")
    if np.isfinite(mean_nis) and not MEAN_NIS_SUSPECT[0] <= mean_nis <= MEAN_NIS_SUSPECT[1]:
        suspect.append(f"the magnetometer's mean NIS {mean_nis:.2f} (3 if consistent)")
    if np.isfinite(white) and white > WHITENESS_SUSPECT:
        # Correlated innovations while not tracking all the time: the model is not these boards'.
        (failed if tracking < TRACKING_SUSPECT else suspect).append(
            f"the magnetometer's innovations are not white (lag-1 correlation {white:.2f})"
        )
    if disagree:
        (failed if tracking < TRACKING_SUSPECT else suspect).append(
            f"the gyro and the field's turn disagreed {disagree} times (units or axes of the gyro?)"
        )
    if resets:
        (suspect if tracking >= TRACKING_FAILED else failed).append(f"{resets} divergence resets")
    suspect += _at_bounds(tail, start_sigmas or {})
    suspect += _rates(rates_hz or {})
    span = float(t[-1] - t[0])
    if failed and span < CONVERGE_WITHIN_S and not disagree:
        suspect = [
            f"a {span:.0f} s run, shorter than a cold start may take ({CONVERGE_WITHIN_S:g} s): " + r
            for r in failed
        ] + suspect
        failed = []
    word = FAILED if failed else SUSPECT if suspect else HEALTHY
    return Verdict(word, tuple(failed + suspect), figures)


def _at_bounds(tail: np.ndarray, start_sigmas: Mapping[str, float]) -> list[str]:
    """An augmented state whose last estimate is BOUND_SIGMAS start-up σ from zero or more: the
    residual it stands for is larger than the filter was told to expect."""
    said = []
    for name, cols, unit, scale in (
        ("gyro_bias", GYRO_BIAS, "deg/s", 180 / np.pi),
        ("mag_offset", MAG_OFFSET, "µT", 1.0),
    ):
        sigma = start_sigmas.get(name)
        if not sigma:
            continue
        value = tail[-1, cols]
        if np.all(np.isfinite(value)) and np.max(np.abs(value)) >= BOUND_SIGMAS * sigma:
            said.append(
                f"{name} estimated at {np.max(np.abs(value)) * scale:.3g} {unit}, {BOUND_SIGMAS:g}× its "
                f"start-up σ or more (the calibration's?)"
            )
    return said


def _rates(rates_hz: Mapping[str, tuple[float, float]]) -> list[str]:
    said = []
    for board, (described, seen) in rates_hz.items():
        if described > 0 and np.isfinite(seen) and abs(seen - described) > RATE_TOLERANCE * described:
            said.append(f"the {board}'s frames come at {seen:.3g} Hz, the filter file says {described:g} Hz")
    return said


def verdict_for(
    rows: np.ndarray, counts: Mapping[str, int], cfg: FilterConfig, accepted: Mapping[str, int]
) -> Verdict:
    """The verdict on a run of filter ``cfg`` (estimator.verdict), its boards' frame rates
    (accepted readings over the estimates' span) against the filter file's."""
    span = float(rows[-1, ROW.t_s] - rows[0, ROW.t_s]) if len(rows) > 1 else 0.0
    rates = {
        board: (described, accepted.get(frame, 0) / span if span > 0 else float("nan"))
        for board, frame, described in (
            ("gyro", "GYRO_RATE", cfg.gyro.rate_hz),
            ("mag", "MAG_FIELD", cfg.mag.rate_hz),
        )
    }
    sigmas = {
        "gyro_bias": cfg.init.sigma_gyro_bias_rad_s if cfg.estimate.gyro_bias else 0.0,
        "mag_offset": cfg.init.sigma_mag_offset_ut if cfg.estimate.mag_offset else 0.0,
    }
    return judge(rows, counts, start_sigmas=sigmas, rates_hz=rates)
