"""The report of a tuning run: a Markdown page and its figures (PNG, drawn with matplotlib),
with what the tuner could not tell the user by numbers alone said in words: a result on the
edge of where its method searched, and a filter whose mean NIS lies outside its 95 % band."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy import stats

from estimator.metrics import errors_against_truth
from estimator.rows import NU, ROW
from estimator.tune import MethodResult, Objective
from estimator.tune_eval import scored
from estimator.tune_params import Parameter
from hil.io.folders import open_output, write_output

# MODEL.md, "Tuning Q in the study".
STUDY = (
    ("Nelder–Mead", 3.788e-11, 1.169e-12, 500.0, 2.209e-2),
    ("graphical", 9.735e-11, 2.395e-10, 950.0, 6.093e-2),
    ("manual", 1.000e-10, 1.000e-10, 1000.0, 1.108),
)
# A result this close to a bound, in decades, is on it: Nelder–Mead stops within its xatol
# (0.02 decades) of where it would go, and 0.05 decades is 12 % in Q.
BOUND_TOLERANCE_DECADES = 0.05


def bound_flags(
    result: MethodResult, params: tuple[Parameter, ...], tolerance_decades: float = BOUND_TOLERANCE_DECADES
) -> list[str]:
    """A sentence for each tuned parameter of ``result`` that lies on (within
    ``tolerance_decades`` of) a bound of where its method searched (the grid its axes, a
    design and Nelder–Mead the box; the manual choice does not search): the data did not pin
    that parameter down, the bound did."""
    if result.searched is None:
        return []
    flags = []
    for p, (lo, hi), log_v in zip(params, result.searched, result.best.point, strict=True):
        v = 10.0**log_v
        for side, bound in (("lower", lo), ("upper", hi)):
            if abs(log_v - bound) > tolerance_decades:
                continue
            where = f"on the {side} bound of {p.symbol} ({p.key} = {v:.3g} {p.unit}"
            if result.method == "grid":
                box = p.box_log10
                flags.append(
                    f"grid: {where}; the grid spans 1e{lo:+.0f}…1e{hi:+.0f}): the minimum may lie beyond "
                    f"it, where Nelder–Mead searches (1e{box[0]:+.0f}…1e{box[1]:+.0f}; --method all)"
                )
            else:
                noise = "measurement noise" if p.section in ("gyro", "mag") else "process noise"
                why = (
                    f"less {noise} than the box allows: the filter's model is as good as the data can tell"
                    if side == "lower"
                    else f"more {noise} than the box allows: look for an unmodelled effect"
                )
                flags.append(
                    f"{result.method}: {where}; the search box spans 1e{lo:+.0f}…1e{hi:+.0f}, fixed in "
                    f"estimator.tune_params.PARAMETERS): the data ask for {why}"
                )
    return flags


def nis_consistency(rows: np.ndarray | Sequence[np.ndarray], burn_in_s: float) -> dict[str, float]:
    """Mean NIS of the scored updates (after ``burn_in_s`` of each recording, once the bank has
    chosen; pooled over the recordings when given several row arrays) against the two-sided
    95 % band of χ²(3N)/N."""
    parts = [rows] if isinstance(rows, np.ndarray) else list(rows)
    nis = np.concatenate([np.empty(0)] + [r[scored(r, burn_in_s), ROW.nis] for r in parts])
    n = len(nis)
    lo, hi = (stats.chi2.ppf([0.025, 0.975], 3 * n) / n) if n else (math.nan, math.nan)
    return {
        "updates": n,
        "nis_mean": float(np.mean(nis)) if n else math.nan,
        "band_lo": float(lo),
        "band_hi": float(hi),
    }


def nis_flag(c: dict[str, float]) -> str | None:
    """A sentence when the mean NIS of :func:`nis_consistency` lies outside its 95 % band (or
    no update was scored); None inside it."""
    if not c["updates"]:
        return "no update scored after the burn-in: the NIS is not known (a shorter --burn-in?)"
    mean, lo, hi = c["nis_mean"], c["band_lo"], c["band_hi"]
    band = f"its 95 % band [{lo:.3f}, {hi:.3f}] over {c['updates']} updates"
    if mean > hi:
        return f"mean NIS {mean:.3f} above {band}: the filter is overconfident (its S too small)"
    if mean < lo:
        return f"mean NIS {mean:.3f} below {band}: the filter is underconfident (its S too large)"
    return None


def method_flags(
    result: MethodResult, params: tuple[Parameter, ...], rows: Sequence[np.ndarray], burn_in_s: float
) -> list[str]:
    """What the report flags of one method's result: bounds reached and an inconsistent NIS
    (``rows``: its best point's, one array per recording)."""
    nis = nis_flag(nis_consistency(rows, burn_in_s))
    return bound_flags(result, params) + ([f"{result.method}: {nis}"] if nis else [])


def figure(value: float | None, fmt: str, missing: str) -> str:
    """``value`` formatted, or the words ``missing`` where it is not known (NaN, None, inf)."""
    return missing if value is None or not math.isfinite(value) else format(value, fmt)


def innovation_autocorrelation(rows: np.ndarray, burn_in_s: float, kind: int, lags: int = 20) -> np.ndarray:
    """Normalised autocorrelation of each innovation axis of one sensor (rows: lag 1…lags)."""
    sel = scored(rows, burn_in_s) & (rows[:, ROW.kind] == kind)
    nu = rows[sel][:, NU]
    if not len(nu):  # none scored: nothing to draw
        return np.full((lags, 3), np.nan)
    nu = nu - nu.mean(axis=0)
    var = np.sum(nu**2, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):  # an axis that never varied: NaN, not drawn
        return np.array([np.sum(nu[k:] * nu[:-k], axis=0) / var for k in range(1, lags + 1)])


def _plt():
    # In-function, for start-up time: only a report draws, and matplotlib takes ~0.5 s.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def grid_excess(values: np.ndarray, objective: str) -> tuple[np.ndarray, str]:
    """The objective over the grid above its minimum, what the heat map colours, and its label:
    ARMSE in per cent of the minimum (ARMSE is nearly flat in Q), NLL in nats per update (it
    can be negative). NaN where the objective has no value (1e300, a diverged filter)."""
    v = np.where(values < 1e299, values, np.nan)
    if not np.isfinite(v).any():
        return v, "no value"
    best = np.nanmin(v)
    if objective == "armse":
        return 100.0 * (v / best - 1.0), "ARMSE above the grid's minimum, % (log scale)"
    return v - best, "NLL above the grid's minimum, per update (log scale)"


def nelder_mead_track(nm: MethodResult, results: list[MethodResult]) -> np.ndarray:
    """Nelder–Mead's points in order, one row of log10 values each, from its start: after the
    grid it starts from the grid's best point (estimator.tune.tune_sequence), evaluated
    already and so not in its path."""
    path = np.array([point for point, _ in nm.path]).reshape(len(nm.path), -1)
    grid = next((r for r in results if r.method == "grid"), None)
    if grid is None:
        return path
    return np.concatenate([np.array([grid.best.point]), path])


def draw_heatmap(plt, grid: MethodResult, results: list[MethodResult], objective: str, params):
    """The objective over the grid (above its minimum, log colour scale), the grid's minimum,
    each method's result and the Nelder–Mead path, in axes that hold all of them."""
    from matplotlib.colors import LogNorm
    from matplotlib.ticker import FuncFormatter

    assert grid.grid is not None and grid.grid_axes is not None
    log_qq, log_qw = grid.grid_axes
    excess, label = grid_excess(grid.grid, objective)
    fig, ax = plt.subplots(figsize=(7.2, 6.4))
    ax.set_facecolor("0.92")
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.55")
    positive = excess[np.isfinite(excess) & (excess > 0)]
    if len(positive):
        vmax = float(positive.max())
        # Half the runner-up's excess at the foot of the scale, so that the minimum's own cell
        # (excess 0, clipped to it) is darker than every other; at most four decades shown.
        vmin = max(float(positive.min()) / 2, vmax * 1e-4)
        shown = np.where(np.isfinite(excess), np.maximum(excess, vmin), np.nan)
        mesh = ax.pcolormesh(log_qw, log_qq, shown, shading="nearest", cmap=cmap, norm=LogNorm(vmin, vmax))
        bar = fig.colorbar(mesh, ax=ax, label=label, shrink=0.85)
        if vmax / vmin < 30:  # too few decades for labelled powers of ten: plain numbers
            bar.ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))
            bar.ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:.2g}"))
    else:  # flat, or nothing finite: one colour
        ax.pcolormesh(
            log_qw, log_qq, np.where(np.isfinite(excess), 0.0, np.nan), shading="nearest", cmap=cmap
        )
    (lo_q, hi_q), (lo_w, hi_w) = params[0].box_log10, params[1].box_log10
    ax.add_patch(
        plt.Rectangle(
            (lo_w, lo_q),
            hi_w - lo_w,
            hi_q - lo_q,
            fill=False,
            ls="--",
            lw=1.0,
            ec="0.25",
            label="search box (Nelder–Mead's bounds)",
        )
    )
    points = [(x, y) for x in (log_qw[0], log_qw[-1]) for y in (log_qq[0], log_qq[-1])]
    marker = {
        "grid": ("*", 16, "grid minimum"),
        "nelder-mead": ("s", 9, "Nelder–Mead end"),
        "manual": ("D", 8, "manual"),
    }
    for r in results:
        if r.method == "nelder-mead" and r.path:
            path, nm_path = nelder_mead_track(r, results), r.path
            ax.plot(
                path[:, 1],
                path[:, 0],
                "-o",
                color="tab:red",
                lw=1.2,
                ms=4,
                mec="white",
                mew=0.6,
                label=f"Nelder–Mead path ({len(nm_path)} evaluations)",
                zorder=3,
            )
            ax.plot(
                path[0, 1],
                path[0, 0],
                "^",
                color="tab:red",
                ms=8,
                mec="white",
                mew=1.0,
                zorder=6,
                label="Nelder–Mead start",
            )
            ax.annotate(
                "start",
                (path[0, 1], path[0, 0]),
                xytext=(8, 8),
                textcoords="offset points",
                color="tab:red",
                fontweight="bold",
            )
            points += [(float(x), float(y)) for y, x in path[:, :2]]
        y, x = r.best.point
        shape, size, name = marker.get(r.method, ("o", 8, r.method))
        face = "tab:red" if r.method == "nelder-mead" else "white"
        ax.plot(x, y, shape, ms=size, mfc=face, mec="black", mew=1.0, label=name, zorder=5)
        if r.method == "nelder-mead":
            ax.annotate(
                "end", (x, y), xytext=(8, -14), textcoords="offset points", color="tab:red", fontweight="bold"
            )
        points.append((x, y))
    xs, ys = zip(*points, strict=True)
    half_w = (log_qw[1] - log_qw[0]) / 2 if len(log_qw) > 1 else 0.5
    half_q = (log_qq[1] - log_qq[0]) / 2 if len(log_qq) > 1 else 0.5
    ax.set_xlim(min(xs) - half_w - 0.3, max(xs) + half_w + 0.3)
    ax.set_ylim(min(ys) - half_q - 0.3, max(ys) + half_q + 0.3)
    ax.set_xlabel(f"log10 {params[1].symbol} ({params[1].key}, {params[1].unit})")
    ax.set_ylabel(f"log10 {params[0].symbol} ({params[0].key}, {params[0].unit})")
    no_value = " (grey: no value)" if np.isnan(excess).any() else ""
    ax.set_title(f"{objective} over the {len(log_qq)} × {len(log_qw)} grid{no_value}")
    fig.legend(loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.09, 1, 1))
    return fig


def method_table(params: tuple[Parameter, ...], results: list[MethodResult], rows_of, burn_in_s: float):
    """The report's table: each method's best point and every objective there."""
    lines = [
        "| method | "
        + " | ".join(f"{p.symbol}, {p.unit}" for p in params)
        + " | convergence time, s | ARMSE | ARMSE, whole run | NLL per update | J_NIS | mean NIS (95 % band) |",
        "|---|" + "---|" * (len(params) + 6),
    ]
    for r in results:
        b = r.best
        c = nis_consistency(rows_of[r.method], burn_in_s)
        never = "no truth" if not math.isfinite(b.armse_whole_run) else "never"
        nis = (
            f"{c['nis_mean']:.3f} ({c['band_lo']:.3f}…{c['band_hi']:.3f})" if c["updates"] else "none scored"
        )
        lines.append(
            f"| {r.method} | " + " | ".join(f"{10.0**v:.3e}" for v in b.point) + " | "
            f"{figure(b.convergence_time_s, '.1f', never)} | {figure(b.armse, '.4g', 'no truth')} | "
            f"{figure(b.armse_whole_run, '.4g', 'no truth')} | {figure(b.nll, '.4g', 'none scored')} | "
            f"{figure(b.nis_cost, '.4f', 'none scored')} | {nis} |"
        )
    return lines


def write_report(
    out: Path,
    objective: Objective,
    results: list[MethodResult],
    summary: dict,
    rows_of: dict[str, list[np.ndarray]],
) -> None:
    """report.md and its figures; ``rows_of``: each method's best point's rows, per recording."""
    plt = _plt()
    name, params, burn_in_s = objective.name, objective.params, objective.setup.burn_in_s
    lines = [
        f"# Tuning the filter's noise: {name}",
        "",
        f"Captures: {', '.join(summary['captures'])}. Filter: {summary['filter']}. "
        f"{summary['evaluations']} evaluations in {summary['rounds']} rounds, {summary['wall_time_s']:.1f} s "
        f"({summary['workers']}). Scored after a burn-in of {burn_in_s:g} s; ARMSE over the whole run is "
        "the study's definition.",
        "",
        *method_table(params, results, rows_of, burn_in_s),
    ]
    flags: list[str] = []
    for r in results:
        flags += method_flags(r, params, rows_of[r.method], burn_in_s)
    if flags:
        lines += ["", "**Flags:**", ""] + [f"- {f}" for f in flags]
    else:
        lines += ["", "No result on a search bound; every mean NIS inside its 95 % band."]
    lines += [
        "",
        "The study's own (MODEL.md; its scenario and filter, not this run's; ARMSE over the whole run):",
        "",
        "| method | Qq | Qω | convergence time, s | ARMSE |",
        "|---|---|---|---|---|",
    ]
    lines += [f"| {m} | {q:.3e} | {w:.3e} | {c:.0f} | {a:.4g} |" for m, q, w, c, a in STUDY]
    grid = next((r for r in results if r.grid is not None), None)
    if grid is not None and grid.grid_axes is not None and len(params) == 2:
        fig = draw_heatmap(plt, grid, results, name, params)
        with open_output(out / "heatmap.png", "wb") as f:
            fig.savefig(f, dpi=110, format="png")
        plt.close(fig)
        lines += ["", f"![{name} over the grid, with the Nelder–Mead path](heatmap.png)"]
    truth = objective.setup.recordings[0].truth
    if truth is not None:
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for r in results:
            err = errors_against_truth(rows_of[r.method][0], truth)
            rate_err_deg_s = np.degrees(np.linalg.norm(err.omega_est_rad_s - err.omega_true_rad_s, axis=1))
            ax1.semilogy(err.t_s, np.maximum(err.attitude_deg, 1e-4), lw=0.7, label=r.method)
            ax2.semilogy(err.t_s, np.maximum(rate_err_deg_s, 1e-6), lw=0.7)
        ax1.set_ylabel("attitude error, deg")
        ax2.set_ylabel("rate error, deg/s")
        ax2.set_xlabel("mission time, s")
        ax1.legend(fontsize=8)
        fig.tight_layout()
        with open_output(out / "errors.png", "wb") as f:
            fig.savefig(f, dpi=110, format="png")
        plt.close(fig)
        lines += ["", "![attitude and rate error against time, each method's Q](errors.png)"]
    if name in ("nll", "nis"):
        best = min(results, key=lambda r: objective.value(r.best))
        rows = rows_of[best.method][0]
        c = nis_consistency(rows_of[best.method], burn_in_s)
        verdict = nis_flag(c) or (
            f"mean NIS {c['nis_mean']:.3f} over {c['updates']} updates, inside its 95 % band "
            f"[{c['band_lo']:.3f}, {c['band_hi']:.3f}]"
        )
        lines += [
            "",
            f"Consistency of the {best.method} result (3 per update expected; the band that of "
            f"χ²(3N)/N): {verdict}.",
        ]
        fig, ax = plt.subplots(figsize=(7, 3.6))
        for kind, label in ((0, "gyro"), (1, "magnetometer")):
            ac = innovation_autocorrelation(rows, burn_in_s, kind)
            for i, axis in enumerate("xyz"):
                ax.plot(range(1, len(ac) + 1), ac[:, i], ".-", lw=0.7, label=f"{label} {axis}")
        n = c["updates"] / 2
        if n > 0:
            ax.axhspan(
                -1.96 / math.sqrt(n), 1.96 / math.sqrt(n), color="0.85", label="95 % band of white noise"
            )
        ax.set_xlabel("lag, updates of that sensor")
        ax.set_ylabel("autocorrelation")
        ax.legend(fontsize=7, ncol=3)
        fig.tight_layout()
        with open_output(out / "autocorrelation.png", "wb") as f:
            fig.savefig(f, dpi=110, format="png")
        plt.close(fig)
        lines += ["", "![innovation autocorrelation](autocorrelation.png)"]
    write_output(out / "report.md", "\n".join(lines) + "\n")
