"""``summary.png``: a run's estimates at a glance, without a viewer.

Drawn from estimate rows (:mod:`estimator.rows`) and, when it is known, the truth
(:mod:`hil.io.truth_file` columns): the attitude error θ and the filter's 1-σ against mission
time (σ alone without the truth), the NIS of every update against the 95 % band of χ²(3), a
panel for each augmented state the filter estimates (estimate ± 1-σ per axis, the truth
dashed), and the filter's mode as coloured spans along the time axis.

:func:`summary_figure` is pure (rows in, a matplotlib ``Figure`` out, no pyplot, no global
state); :func:`write_summary_png` writes it. The rows are decimated for drawing (at most
:data:`MAX_DRAWN` points a series): an orbit at 10 Hz has ~110,000 rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from estimator.metrics import errors_against_truth
from estimator.rows import AUGMENTED_STATES, ROW, Sensor
from hil.icd.records import Mode
from hil.io.folders import open_output

if TYPE_CHECKING:
    from matplotlib.figure import Figure

MAX_DRAWN = 3000  # points a drawn series keeps at most
# One update's NIS against χ²(3): its 2.5 % and 97.5 % quantiles (scipy.stats.chi2.ppf, checked
# by a test), constants so that a replay does not import scipy.stats (1.3 s) to draw them.
NIS_BAND_95 = (0.2157953, 9.3484036)
MODE_COLOURS = {
    Mode.INIT: "0.65",
    Mode.CONVERGING: "tab:orange",
    Mode.TRACKING: "tab:green",
    Mode.DEGRADED: "gold",
    Mode.FAULT: "tab:red",
}
# How each augmented state is titled and the unit its AugmentedColumns.shown_in names.
STATE_TITLES = {"gyro_bias": "gyro bias b_g (gyro axes)", "mag_offset": "hard iron b_m (magnetometer axes)"}
UNIT_LABELS = {"deg_s": "deg/s", "ut": "µT"}
# A panel's title at a fixed height: placed automatically, it costs a third of the drawing.
TITLE = {"fontsize": 10, "y": 1.0, "pad": 4}


@dataclass(frozen=True)
class ModeSpan:
    """A stretch of rows in one mode: from its first row's time to the next span's first."""

    start_s: float
    end_s: float
    mode: int  # hil.icd.records.Mode's value

    @property
    def name(self) -> str:
        return Mode(self.mode).name if self.mode in Mode._value2member_map_ else f"mode {self.mode}"


def mode_spans(t_s: np.ndarray, mode: np.ndarray) -> list[ModeSpan]:
    """The runs of equal ``mode`` along ``t_s`` (rows in time order), each ending where the
    next begins, the last at the last row."""
    if not len(t_s):
        return []
    starts = np.r_[0, np.flatnonzero(np.diff(mode) != 0) + 1]
    ends = np.r_[t_s[starts[1:]], t_s[-1]]
    return [ModeSpan(float(t_s[i]), float(e), int(mode[i])) for i, e in zip(starts, ends, strict=True)]


def drawn(n: int, max_points: int = MAX_DRAWN) -> slice:
    """The rows of an n-row series to draw: every k-th, at most ``max_points`` of them."""
    return slice(None, None, max(1, math.ceil(n / max_points)))


def nis_inside_band(nis: np.ndarray) -> float:
    """The share of one-update NIS values inside the 95 % band of χ²(3) (0.95 if consistent)."""
    lo, hi = NIS_BAND_95
    return float(np.mean((nis >= lo) & (nis <= hi))) if len(nis) else math.nan


def summary_figure(rows: np.ndarray, truth: dict[str, np.ndarray] | None = None, title: str = "") -> Figure:
    """The figure of a run's estimate ``rows`` (n×N_ROW) and, if given, its ``truth``."""
    from matplotlib.figure import Figure  # in-function, for start-up time (~0.5 s)

    states = [s for s, c in AUGMENTED_STATES.items() if len(rows) and not np.isnan(rows[:, c.value]).all()]
    heights = [3.0, 2.4] + [2.2] * len(states) + [0.45]
    height_in = sum(heights) + 0.45 * len(heights) + 1.0  # the panels, their titles, the margins
    fig = Figure(figsize=(10, height_in))
    # Margins fixed rather than a layout engine's: constrained layout doubles the drawing time.
    axes = fig.subplots(len(heights), 1, sharex=True, height_ratios=heights)
    fig.subplots_adjust(left=0.08, right=0.86, top=1 - 0.75 / height_in, bottom=0.55 / height_in, hspace=0.3)
    fig.suptitle(title or "estimates against mission time", y=1 - 0.2 / height_in)
    if not len(rows):
        axes[0].text(0.5, 0.5, "no estimate rows", ha="center", va="center", transform=axes[0].transAxes)
        return fig
    t = rows[:, ROW.t_s]
    _attitude_panel(axes[0], rows, truth)
    _nis_panel(axes[1], rows)
    for ax, state in zip(axes[2:-1], states, strict=True):
        _state_panel(ax, rows, truth, state)
    _mode_panel(axes[-1], t, rows[:, ROW.mode])
    axes[-1].set_xlabel("mission time, s")
    if t[-1] > t[0]:  # rows at one instant: matplotlib's own limits (equal ones it warns of)
        axes[-1].set_xlim(t[0], t[-1])
    return fig


def _attitude_panel(ax, rows: np.ndarray, truth: dict[str, np.ndarray] | None) -> None:
    r = rows[drawn(len(rows))]
    if truth is not None:
        err = errors_against_truth(r, truth)
        ax.semilogy(
            err.t_s,
            np.maximum(err.attitude_deg, 1e-3),
            lw=0.8,
            color="tab:blue",
            label="attitude error θ (truth)",
        )
    ax.semilogy(
        r[:, ROW.t_s],
        np.maximum(r[:, ROW.sigma_att_deg], 1e-3),
        lw=1.0,
        color="black",
        label="1-σ, per-axis RMS (sigma_att_deg)",
    )
    ax.axhline(2.0, color="0.5", ls=":", lw=0.8, label="2° (converged)")
    ax.minorticks_off()  # a log axis's minor ticks cost a third of the drawing: whole decades
    lowest = min(float(np.nanmin(line.get_ydata(), initial=2.0)) for line in ax.get_lines())
    ax.set_ylim(bottom=10.0 ** math.floor(math.log10(lowest)))  # so that a decade's tick is shown
    ax.set_ylabel("attitude, deg")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title("attitude error and 1-σ" if truth is not None else "attitude 1-σ (no truth)", **TITLE)


def _nis_panel(ax, rows: np.ndarray) -> None:
    lo, hi = NIS_BAND_95
    ax.axhspan(lo, hi, color="0.88", label=f"95 % band of χ²(3), {lo:.2f}…{hi:.2f}")
    t, kind, nis = rows[:, ROW.t_s], rows[:, ROW.kind], rows[:, ROW.nis]
    chosen = rows[:, ROW.hypotheses] == 1
    for sensor, colour in ((Sensor.GYRO, "tab:purple"), (Sensor.MAG, "tab:cyan")):
        mine = np.flatnonzero(kind == sensor)
        at = mine[drawn(len(mine))]
        share = nis_inside_band(nis[(kind == sensor) & chosen])
        inside = f", {100 * share:.1f} % inside" if math.isfinite(share) else ""
        ax.plot(
            t[at],
            np.maximum(nis[at], 1e-3),
            ".",
            ms=1.5,
            color=colour,
            alpha=0.6,
            label=f"{sensor.name.lower()} NIS{inside}",
        )
    ax.set_yscale("log")
    ax.set_ylim(1e-3, max(100.0, 2 * float(np.nanmax(rows[:, ROW.nis], initial=1.0))))
    ax.minorticks_off()
    ax.set_ylabel("NIS")
    ax.legend(fontsize=8, loc="upper right", markerscale=6)
    ax.set_title("normalised innovation squared (95 % expected inside the band)", **TITLE)


def _state_panel(ax, rows: np.ndarray, truth: dict[str, np.ndarray] | None, state: str) -> None:
    cols = AUGMENTED_STATES[state]
    r = rows[drawn(len(rows))]
    t = r[:, ROW.t_s]
    value, sigma = r[:, cols.value] * cols.scale, r[:, cols.sigma] * cols.scale
    for i, (axis, colour) in enumerate(zip("xyz", ("tab:red", "tab:green", "tab:blue"), strict=True)):
        ax.plot(t, value[:, i], lw=0.9, color=colour, label=f"{axis}")
        ax.fill_between(
            t, value[:, i] - sigma[:, i], value[:, i] + sigma[:, i], color=colour, alpha=0.15, lw=0
        )
        name = cols.truth.format(axis)
        if truth is not None and name in truth:
            ax.plot(t, np.interp(t, truth["t_s"], truth[name]) * cols.scale, "--", lw=0.9, color=colour)
    ax.plot([], [], "--", color="0.3", label="truth" if truth is not None else "truth (not known)")
    ax.set_ylabel(UNIT_LABELS.get(cols.shown_in, cols.shown_in))
    ax.set_title(f"{STATE_TITLES.get(state, state)}: estimate ± 1-σ", **TITLE)
    ax.legend(fontsize=8, loc="upper right", ncol=4)


def _mode_panel(ax, t_s: np.ndarray, mode: np.ndarray) -> None:
    from matplotlib.patches import Patch

    spans = mode_spans(t_s, mode)
    for s in spans:
        ax.axvspan(s.start_s, s.end_s, color=MODE_COLOURS.get(s.mode, "black"), lw=0)
    shown = {s.name: MODE_COLOURS.get(s.mode, "black") for s in spans}
    handles = [Patch(color=colour, label=name) for name, colour in shown.items()]
    ax.set_yticks([])
    ax.set_ylabel("mode", rotation=0, ha="right", va="center")
    ax.legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.3), frameon=False)


def write_summary_png(
    path: Path, rows: np.ndarray, truth: dict[str, np.ndarray] | None = None, title: str = ""
) -> None:
    """:func:`summary_figure` written to ``path`` as a PNG."""
    with open_output(path, "wb") as f:
        summary_figure(rows, truth, title).savefig(f, dpi=90, format="png")
