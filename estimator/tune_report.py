"""The report of a tuning run: a Markdown page and its figures (PNG, drawn with matplotlib)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy import stats

from estimator.metrics import errors_against_truth
from estimator.rows import NU, ROW
from estimator.tune import MethodResult, Objective

# MODEL.md, "Tuning Q in the study".
STUDY = (
    ("Nelder–Mead", 3.788e-11, 1.169e-12, 500.0, 2.209e-2),
    ("graphical", 9.735e-11, 2.395e-10, 950.0, 6.093e-2),
    ("manual", 1.000e-10, 1.000e-10, 1000.0, 1.108),
)


def nis_consistency(rows: np.ndarray, burn_in_s: float) -> dict[str, float]:
    """Mean NIS of the scored updates against the two-sided 95 % band of χ²(3N)/N."""
    t = rows[:, ROW.t_s]
    scored = (t >= t[0] + burn_in_s) & (rows[:, ROW.hypotheses] == 1)
    nis = rows[scored, ROW.nis]
    n = len(nis)
    lo, hi = (stats.chi2.ppf([0.025, 0.975], 3 * n) / n) if n else (math.nan, math.nan)
    return {
        "updates": n,
        "nis_mean": float(np.mean(nis)) if n else math.nan,
        "band_lo": float(lo),
        "band_hi": float(hi),
    }


def innovation_autocorrelation(rows: np.ndarray, burn_in_s: float, kind: int, lags: int = 20) -> np.ndarray:
    """Normalised autocorrelation of each innovation axis of one sensor (rows: lag 1…lags)."""
    t = rows[:, ROW.t_s]
    sel = (t >= t[0] + burn_in_s) & (rows[:, ROW.hypotheses] == 1) & (rows[:, ROW.kind] == kind)
    nu = rows[sel][:, NU]
    nu = nu - nu.mean(axis=0)
    var = np.sum(nu**2, axis=0)
    return np.array([np.sum(nu[k:] * nu[:-k], axis=0) / var for k in range(1, lags + 1)])


def _plt():
    # In-function, for start-up time: only a report draws, and matplotlib takes ~0.5 s.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_report(out: Path, objective: Objective, results: list[MethodResult], summary: dict) -> None:
    plt = _plt()
    name = objective.name
    lines = [
        f"# Tuning Q: {name}",
        "",
        f"Captures: {', '.join(summary['captures'])}. Filter: {summary['filter']}. "
        f"{summary['evaluations']} evaluations in {summary['wall_time_s']:.1f} s.",
        "",
        "| method | Qq | Qω | convergence time, s | ARMSE | NLL per update |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        b = r.best
        lines.append(
            f"| {r.method} | {b.q_att_per_s:.3e} | {b.q_rate_per_s:.3e} | {b.convergence_time_s:.1f} | "
            f"{b.armse:.4g} | {b.nll:.4g} |"
        )
    lines += [
        "",
        "The study's own (MODEL.md; its scenario and filter, not this run's):",
        "",
        "| method | Qq | Qω | convergence time, s | ARMSE |",
        "|---|---|---|---|---|",
    ]
    lines += [f"| {m} | {q:.3e} | {w:.3e} | {c:.0f} | {a:.4g} |" for m, q, w, c, a in STUDY]
    grid = next((r for r in results if r.grid is not None), None)
    if grid is not None and grid.grid_axes is not None:
        fig, ax = plt.subplots(figsize=(6.4, 5.2))
        a, b = grid.grid_axes
        values = np.log10(np.maximum(grid.grid, 1e-300)) if name == "armse" else grid.grid
        mesh = ax.pcolormesh(b, a, values, shading="nearest", cmap="viridis")
        fig.colorbar(mesh, ax=ax, label="log10 ARMSE" if name == "armse" else "NLL per update")
        for r in results:
            if r.method == "nelder-mead":
                path = np.array(r.path)
                ax.plot(path[:, 1], path[:, 0], "w.-", lw=0.8, ms=3, label="Nelder–Mead path")
            ax.plot(
                math.log10(r.best.q_rate_per_s),
                math.log10(r.best.q_att_per_s),
                "o",
                ms=8,
                label=f"{r.method}",
            )
        ax.set_xlabel("log10 Qω (rad²/s³)")
        ax.set_ylabel("log10 Qq (1/s)")
        ax.set_title(f"{name} over the grid")
        ax.legend(fontsize=8, loc="upper left")
        fig.tight_layout()
        fig.savefig(out / "heatmap.png", dpi=110)
        plt.close(fig)
        lines += ["", f"![{name} over the grid, with the Nelder–Mead path](heatmap.png)"]
    truth = objective.recordings[0].truth
    if truth is not None:
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for r in results:
            err = errors_against_truth(r.best.rows[0], truth)
            rate_err_deg_s = np.degrees(np.linalg.norm(err.omega_est_rad_s - err.omega_true_rad_s, axis=1))
            ax1.semilogy(err.t_s, np.maximum(err.attitude_deg, 1e-4), lw=0.7, label=r.method)
            ax2.semilogy(err.t_s, np.maximum(rate_err_deg_s, 1e-6), lw=0.7)
        ax1.set_ylabel("attitude error, deg")
        ax2.set_ylabel("rate error, deg/s")
        ax2.set_xlabel("mission time, s")
        ax1.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "errors.png", dpi=110)
        plt.close(fig)
        lines += ["", "![attitude and rate error against time, each method's Q](errors.png)"]
    if name == "nll":
        best = min(results, key=lambda r: r.best.nll)
        rows = best.best.rows[0]
        c = nis_consistency(rows, objective.burn_in_s)
        lines += [
            "",
            f"Consistency of the {best.method} result: mean NIS {c['nis_mean']:.3f} over {c['updates']} "
            f"updates (3 per update expected; the 95 % band of χ²(3N)/N is [{c['band_lo']:.3f}, {c['band_hi']:.3f}]).",
        ]
        fig, ax = plt.subplots(figsize=(7, 3.6))
        for kind, label in ((0, "gyro"), (1, "magnetometer")):
            ac = innovation_autocorrelation(rows, objective.burn_in_s, kind)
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
        fig.savefig(out / "autocorrelation.png", dpi=110)
        plt.close(fig)
        lines += ["", "![innovation autocorrelation](autocorrelation.png)"]
    (out / "report.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
