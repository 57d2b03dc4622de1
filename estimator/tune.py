"""Tuning the process noise Q = diag(Qq, Qq, Qq, Qω, Qω, Qω) (densities per second) from
recorded frames, as the study did and as a lab without truth must.

Objectives (smaller is better):

- ``armse``: MODEL.md's ARMSE against the truth, over the six state components and the
  whole run, the study's criterion;
- ``nll``: the mean negative log-likelihood of the innovations, (νᵀS⁻¹ν + log det S) per
  update, needing no truth. It is taken after a burn-in and only once the start-up bank
  has chosen, so that every Q is judged on the same updates.

Methods, all in log10 space so that Q stays positive by construction: Nelder–Mead
(scipy.optimize) from a simplex of three (Qq, Qω) points, a log grid (the study's
"graphical" method: the minimum of the grid), and the manual choice.

Each capture is read and decoded once; an evaluation is then one pass of the compiled
estimator over the decoded frames (a fraction of a second per orbit).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from estimator.core import Estimator
from estimator.evaluate import evaluate
from estimator.model import FilterModel
from estimator.rows import ROW
from hil.config.filter import FilterConfig
from hil.errors import HilError
from hil.icd.codec import Codec
from hil.icd.receiver import Receiver
from hil.io.capture import read_blocks
from hil.io.truth_file import read_truth

OBJECTIVES = ("armse", "nll")
METHODS = ("nelder-mead", "grid", "manual")
# The study's manual choice ("by the orders of magnitude of the sensor noise"), MODEL.md.
MANUAL_Q = (1e-10, 1e-10)
# Nelder–Mead's start: the manual point and a step of two decades in each direction.
START_SIMPLEX_LOG10 = ((-10.0, -10.0), (-8.0, -10.0), (-10.0, -8.0))
GRID_LOG10 = ((-14.0, -6.0), (-14.0, -6.0))  # Qq, Qω ranges of the grid: the manual point at its centre
# Where any method may look: two decades beyond the grid. With a filter whose model equals
# the truth's, both objectives fall on towards Q = 0 (nothing is left for Q to cover), and
# a filter that trusts its model that blindly is no filter to fly.
SEARCH_BOX_LOG10 = ((-16.0, -4.0), (-16.0, -4.0))


@dataclass(frozen=True)
class Recording:
    """A capture decoded once: the accepted frames as the estimator takes them."""

    path: Path
    kinds: np.ndarray
    stamps_s: np.ndarray
    values: np.ndarray
    truth: dict[str, np.ndarray] | None


def load_recording(capture: str | Path, truth: str | Path | None = None) -> Recording:
    codec = Codec.load()
    rx = Receiver(codec)
    parts = [rx.accept_block(block) for block in read_blocks(capture)]
    if not parts:
        raise HilError(f"{capture}: the capture holds no frames")
    kinds = np.concatenate([p.kind for p in parts])
    used = kinds >= 0
    return Recording(
        Path(capture),
        np.ascontiguousarray(kinds[used]),
        np.ascontiguousarray(np.concatenate([p.timestamp_s for p in parts])[used]),
        np.ascontiguousarray(np.concatenate([p.values for p in parts])[used]),
        read_truth(truth) if truth is not None else None,
    )


@dataclass(frozen=True)
class Evaluation:
    """One Q over every recording."""

    q_att_per_s: float
    q_rate_per_s: float
    armse: float  # NaN without truth
    nll: float  # mean over the updates scored
    convergence_time_s: float  # the first recording's (NaN without truth)
    rows: tuple[np.ndarray, ...] = field(repr=False, compare=False)

    def objective(self, name: str) -> float:
        return self.armse if name == "armse" else self.nll


def run_rows(rec: Recording, cfg: FilterConfig, model: FilterModel) -> np.ndarray:
    """The estimate rows of one pass of the estimator over a recording."""
    return Estimator(cfg, model).process_block(rec.kinds, rec.stamps_s, rec.values).rows


def nll_terms(rows: np.ndarray, burn_in_s: float) -> np.ndarray:
    """νᵀS⁻¹ν + log det S of each update after the burn-in, once the bank has chosen."""
    if not len(rows):
        return np.empty(0)
    t = rows[:, ROW.t_s]
    scored = (t >= t[0] + burn_in_s) & (rows[:, ROW.hypotheses] == 1)
    return rows[scored, ROW.nis] + rows[scored, ROW.logdet_s]


def evaluate_q(
    recordings: list[Recording],
    cfg: FilterConfig,
    model: FilterModel,
    q_att: float,
    q_rate: float,
    burn_in_s: float,
) -> Evaluation:
    m = model.with_noise(q_att, q_rate)
    all_rows, sq, n_sq, terms, t_conv = [], 0.0, 0, [], math.nan
    for k, rec in enumerate(recordings):
        rows = run_rows(rec, cfg, m)
        all_rows.append(rows)
        terms.append(nll_terms(rows, burn_in_s))
        if rec.truth is not None and len(rows):
            acc = evaluate(rows, rec.truth)
            sq += acc.armse**2 * acc.samples  # ARMSE² · T: the sum of squared errors
            n_sq += acc.samples
            if k == 0:
                t_conv = acc.convergence_time_s
    scored = np.concatenate(terms)
    nll = float(np.mean(scored)) if len(scored) else math.inf
    armse = math.sqrt(sq / n_sq) if n_sq else math.nan
    return Evaluation(q_att, q_rate, armse, nll if np.isfinite(nll) else math.inf, t_conv, tuple(all_rows))


class Objective:
    """The objective over log10(Qq), log10(Qω), with every evaluation kept (for the report)."""

    def __init__(
        self,
        recordings: list[Recording],
        cfg: FilterConfig,
        name: str,
        burn_in_s: float = 300.0,
        on_eval: Callable[[Evaluation], None] | None = None,
    ) -> None:
        if name not in OBJECTIVES:
            raise HilError(f"--objective {name!r}: expected one of {', '.join(OBJECTIVES)}")
        if name == "armse" and any(r.truth is None for r in recordings):
            missing = next(r.path for r in recordings if r.truth is None)
            raise HilError(
                f"{missing}: --objective armse needs the truth (give --truth, or use --objective nll)"
            )
        self.recordings, self.cfg, self.name, self.burn_in_s = recordings, cfg, name, burn_in_s
        self.model = FilterModel.from_config(cfg)
        self.evaluations: list[Evaluation] = []
        self._cache: dict[tuple[float, float], Evaluation] = {}
        self._on_eval = on_eval

    def evaluation(self, log_q: tuple[float, float]) -> Evaluation:
        key = (round(float(log_q[0]), 9), round(float(log_q[1]), 9))
        if key not in self._cache:
            ev = evaluate_q(
                self.recordings, self.cfg, self.model, 10.0 ** key[0], 10.0 ** key[1], self.burn_in_s
            )
            self._cache[key] = ev
            self.evaluations.append(ev)
            if self._on_eval is not None:
                self._on_eval(ev)
        return self._cache[key]

    def __call__(self, log_q: np.ndarray) -> float:
        (lo_q, hi_q), (lo_w, hi_w) = SEARCH_BOX_LOG10
        if not (lo_q <= log_q[0] <= hi_q and lo_w <= log_q[1] <= hi_w):
            return 1e300  # outside the box: Nelder–Mead contracts back into it
        value = self.evaluation((log_q[0], log_q[1])).objective(self.name)
        return value if np.isfinite(value) else 1e300


@dataclass(frozen=True)
class MethodResult:
    method: str
    best: Evaluation
    path: list[tuple[float, float, float]]  # (log10 Qq, log10 Qω, objective) in the order evaluated
    grid: np.ndarray | None = None  # objective over the grid (rows Qq, columns Qω)
    grid_axes: tuple[np.ndarray, np.ndarray] | None = None


def _path_since(objective: Objective, start: int) -> list[tuple[float, float, float]]:
    return [
        (math.log10(e.q_att_per_s), math.log10(e.q_rate_per_s), e.objective(objective.name))
        for e in objective.evaluations[start:]
    ]


def simplex_around(log_q: tuple[float, float], step: float) -> tuple[tuple[float, float], ...]:
    """A start for Nelder–Mead: a point (the grid's best, say) and a step along each axis."""
    return (log_q, (log_q[0] + step, log_q[1]), (log_q[0], log_q[1] + step))


def nelder_mead(objective: Objective, max_evals: int = 60, simplex=START_SIMPLEX_LOG10) -> MethodResult:
    """Nelder–Mead from ``simplex``; the result is never worse than its best vertex."""
    start = len(objective.evaluations)
    simplex = np.asarray(simplex, dtype=float)
    res = minimize(
        objective,
        simplex[0],
        method="Nelder-Mead",
        options={"initial_simplex": simplex, "maxfev": max_evals, "xatol": 0.02, "fatol": 0.0},
    )
    best = objective.evaluation((res.x[0], res.x[1]))
    return MethodResult("nelder-mead", best, _path_since(objective, start))


def refine_from_grid(objective: Objective, grid_result: MethodResult, max_evals: int = 60) -> MethodResult:
    """Nelder–Mead from the grid's best point with a one-cell step along each axis: the
    study's graphical choice refined, so never worse than it."""
    assert grid_result.grid_axes is not None
    step = float(grid_result.grid_axes[0][1] - grid_result.grid_axes[0][0])
    start = (math.log10(grid_result.best.q_att_per_s), math.log10(grid_result.best.q_rate_per_s))
    return nelder_mead(objective, max_evals, simplex_around(start, step))


def grid(objective: Objective, n: int = 9, ranges=GRID_LOG10) -> MethodResult:
    start = len(objective.evaluations)
    axes = (np.linspace(*ranges[0], n), np.linspace(*ranges[1], n))
    values = np.array([[objective((a, b)) for b in axes[1]] for a in axes[0]])
    i, j = np.unravel_index(int(np.argmin(values)), values.shape)
    best = objective.evaluation((axes[0][i], axes[1][j]))
    return MethodResult("grid", best, _path_since(objective, start), values, axes)


def manual(objective: Objective, q: tuple[float, float] = MANUAL_Q) -> MethodResult:
    start = len(objective.evaluations)
    best = objective.evaluation((math.log10(q[0]), math.log10(q[1])))
    return MethodResult("manual", best, _path_since(objective, start))


# The grid first, so that Nelder–Mead can start from its best point (the study's
# "graphical" choice) and refine it: then Nelder–Mead ≤ grid ≤ manual, the manual point
# being on the grid.
SEQUENCE = ("grid", "nelder-mead", "manual")


def evaluation_budget(methods: tuple[str, ...], grid_points: int = 9, max_evals: int = 60) -> int:
    """The most evaluations :func:`tune_sequence` makes of ``methods`` (fewer if Nelder–Mead
    converges first or revisits a point)."""
    return sum({"nelder-mead": max_evals, "grid": grid_points**2, "manual": 1}[m] for m in methods)


def tune_sequence(
    objective: Objective, methods: tuple[str, ...] = SEQUENCE, grid_points: int = 9, max_evals: int = 60
) -> list[MethodResult]:
    """Each of ``methods`` in turn, one result each in that order. Nelder–Mead after the grid
    refines the grid's best point (:func:`refine_from_grid`); without the grid it starts from
    :data:`START_SIMPLEX_LOG10`."""
    results: list[MethodResult] = []
    for method in methods:
        if method == "nelder-mead":
            on_grid = next((r for r in results if r.method == "grid"), None)
            results.append(
                refine_from_grid(objective, on_grid, max_evals)
                if on_grid is not None
                else nelder_mead(objective, max_evals)
            )
        elif method == "grid":
            results.append(grid(objective, grid_points))
        elif method == "manual":
            results.append(manual(objective))
        else:
            raise ValueError(f"tuning method {method!r}: expected one of {', '.join(METHODS)}")
    return results


# ----------------------------------------------------------------------------- output


def _not_given(v: object) -> bool:
    """The values a section's dataclass holds for "not given" (a Kepler element with a TLE)."""
    return (isinstance(v, float) and math.isnan(v)) or v == ()


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def filter_toml(base: dict[str, object], base_dir: Path, q_att: float, q_rate: float, comment: str) -> str:
    """A filter file: ``base`` (a filter file as read) with the tuned Qq and Qω in its [noise]
    (the rest of it, the augmented states' densities, kept), its scenario path made absolute
    so the file can live anywhere."""
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    model = data.setdefault("model", {})
    assert isinstance(model, dict)
    if model.get("scenario"):
        model["scenario"] = str((base_dir / str(model["scenario"])).resolve())
    noise = data.get("noise", {})
    data["noise"] = {
        **(noise if isinstance(noise, dict) else {}),
        "q_att_per_s": q_att,
        "q_rate_per_s": q_rate,
    }
    return "\n".join([f"# {line}" for line in comment.splitlines()] + toml_sections(data)) + "\n"


def toml_sections(data: dict[str, object]) -> list[str]:
    """The lines of a TOML file of sections of values (a filter file, a scenario)."""
    lines: list[str] = []
    for section, body in data.items():
        if isinstance(body, dict):
            given = {k: v for k, v in body.items() if not _not_given(v)}
            lines += ["", f"[{section}]"] + [f"{k} = {_toml_value(v)}" for k, v in given.items()]
    return lines
