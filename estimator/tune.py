"""Tuning the filter's noise from recorded frames, as the study did and as a lab without
truth must: any of Q's densities and R's σ's (estimator.tune_params), searched in log10 space.

Objectives (smaller is better), each scored after a burn-in and only once the start-up bank
has chosen, so that every candidate is judged on the same updates:

- ``armse``: MODEL.md's ARMSE against the truth over the six state components. The study's
  own definition runs over the whole run (``--burn-in 0``); a cold start's first minutes
  dominate it and leave it nearly flat in Q, so the burn-in form is the default;
- ``nll``: the mean negative log-likelihood of the innovations, νᵀS⁻¹ν + log det S per
  update, needing no truth;
- ``nis``: the consistency of the innovations with their own S, |log(mean NIS / 3)|
  (Chen et al. 2018, "Weak in the NEES?", J_NIS), needing no truth.

Methods: a log grid (two parameters at most: the study's "graphical" method), a
quasi-random design (Sobol or Latin hypercube, scipy.stats.qmc) for more, Nelder–Mead from
the best of either, and the manual choice.

Each capture is decoded once; an evaluation is one pass of the compiled estimator over its
frames. Candidates go to ``batch_map`` in batches (a grid, a design, a Nelder–Mead round),
which may spread them over processes or a cluster (hil.app.workers): every evaluation is
a pure function of its point, so the result does not depend on where it ran.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import qmc

from estimator.rows import N_ROW
from estimator.simplex import nelder_mead_batched
from estimator.tune_eval import (
    Evaluation,
    Setup,
    evaluate_point,
    rows_at,
)
from estimator.tune_params import (
    DESIGNS,
    METHODS,
    OBJECTIVES,
    Parameter,
    design_ranges,
    grid_ranges,
    inside_box,
    manual_point,
    start_point,
)
from hil.errors import HilError

DESIGN_SEED = 0  # the design is the same for the same parameters: a tuning repeats
POINT_DECIMALS = 9  # points this close are one evaluation
OUTSIDE = 1e300  # the objective outside the box, or of a filter that diverged
NM_XATOL_DECADES = 0.02
SPECULATE_UP_TO_PARAMS = 2
DESIGN_STEP_DECADES = 1.0  # Nelder–Mead's first step from a design's best point


BatchMap = Callable[[list[tuple[float, ...]]], list[Evaluation]]


class Objective:
    """The objective over a point of log10 values, with every evaluation kept (for the
    report) and each point evaluated once. ``batch_map`` evaluates a list of points (default:
    one after the other, here). ``known``: evaluations made before (an interrupted run's log,
    keyed by :meth:`key`), taken instead of evaluating their points again: every evaluation
    is a pure function of its point, and the searches deterministic, so a resumed search
    walks the same path and counts the same evaluations and rounds."""

    def __init__(
        self,
        setup: Setup,
        name: str,
        *,
        batch_map: BatchMap | None = None,
        on_eval: Callable[[Evaluation], None] | None = None,
        known: Mapping[tuple[float, ...], Evaluation] | None = None,
    ) -> None:
        if name not in OBJECTIVES:
            raise HilError(f"--objective {name!r}: expected one of {', '.join(OBJECTIVES)}")
        if name == "armse" and any(r.truth is None for r in setup.recordings):
            missing = next(r.path for r in setup.recordings if r.truth is None)
            raise HilError(
                f"{missing}: --objective armse needs the truth (give --truth, or use --objective nll)"
            )
        self.setup, self.name = setup, name
        self.evaluations: list[Evaluation] = []
        self.rounds = 0  # batches of new points, whether sent or all known
        self.reused = 0  # evaluations taken from ``known``
        self._cache: dict[tuple[float, ...], Evaluation] = {}
        self._known = dict(known or {})
        self._batch_map = batch_map or (lambda points: [evaluate_point(setup, p) for p in points])
        self._on_eval = on_eval

    @property
    def params(self) -> tuple[Parameter, ...]:
        return self.setup.params

    @staticmethod
    def key(point: Sequence[float]) -> tuple[float, ...]:
        return tuple(round(float(v), POINT_DECIMALS) for v in point)

    def evaluate_many(self, points: Sequence[Sequence[float]]) -> list[Evaluation]:
        """Each point's evaluation; those not made yet go out in one batch."""
        keys = [self.key(p) for p in points]
        new = list(dict.fromkeys(k for k in keys if k not in self._cache))
        if new:
            self.rounds += 1
            todo = [k for k in new if k not in self._known]
            made = dict(zip(todo, self._batch_map(todo), strict=True)) if todo else {}
            for k in new:  # in the points' order, known or not: the path of an uninterrupted run
                ev = made[k] if k in made else self._known.pop(k)
                self.reused += k not in made
                self._cache[k] = ev
                self.evaluations.append(ev)
                if self._on_eval is not None:
                    self._on_eval(ev)
        return [self._cache[k] for k in keys]

    def evaluation(self, point: Sequence[float]) -> Evaluation:
        return self.evaluate_many([point])[0]

    def value(self, ev: Evaluation) -> float:
        v = ev.objective(self.name)
        return v if math.isfinite(v) else OUTSIDE

    def values(self, points: np.ndarray) -> np.ndarray:
        """The objective at each row of ``points`` (Nelder–Mead's batch): OUTSIDE the box
        without evaluating, so that Nelder–Mead contracts back into it."""
        inside = [inside_box(self.params, p) for p in points]
        evs = iter(self.evaluate_many([p for p, ok in zip(points, inside, strict=True) if ok]))
        return np.array([self.value(next(evs)) if ok else OUTSIDE for ok in inside])

    def rows(self, ev: Evaluation) -> list[np.ndarray]:
        """The rows of an evaluation's point (for the report: an empty array where the filter
        diverged)."""
        return [np.empty((0, N_ROW)) if r is None else r for r in rows_at(self.setup, ev.point)]


@dataclass(frozen=True)
class MethodResult:
    method: str
    best: Evaluation
    path: list[tuple[tuple[float, ...], float]]  # (point, objective) in the order evaluated
    grid: np.ndarray | None = None  # objective over a two-parameter grid
    grid_axes: tuple[np.ndarray, ...] | None = None
    rounds: int = 0  # batches it sent
    searched: tuple[tuple[float, float], ...] | None = field(default=None)  # its bounds, log10


def _since(objective: Objective, start: int) -> list[tuple[tuple[float, ...], float]]:
    return [(e.point, objective.value(e)) for e in objective.evaluations[start:]]


def _best(objective: Objective, evs: Sequence[Evaluation]) -> Evaluation:
    """The lowest objective; the first of equals (the order of the points given)."""
    return min(evs, key=objective.value)


def grid(
    objective: Objective, n: int = 9, ranges: tuple[tuple[float, float], ...] | None = None
) -> MethodResult:
    """The best of an n-point log grid on each axis (one or two parameters): the study's
    "graphical" method."""
    if len(objective.params) > 2:
        raise HilError(
            f"--method grid: {len(objective.params)} parameters ({n}^{len(objective.params)} points); "
            "the grid searches one or two (--params), a design more (--method design)"
        )
    start, rounds = len(objective.evaluations), objective.rounds
    ranges = ranges or grid_ranges(objective.setup.cfg, objective.params)
    axes = tuple(np.linspace(lo, hi, n) for lo, hi in ranges)
    points = [tuple(p) for p in np.array(np.meshgrid(*axes, indexing="ij")).reshape(len(axes), -1).T]
    evs = objective.evaluate_many(points)
    values = np.array([objective.value(e) for e in evs]).reshape((n,) * len(axes))
    return MethodResult(
        "grid",
        _best(objective, evs),
        _since(objective, start),
        values,
        axes,
        objective.rounds - rounds,
        ranges,
    )


def design_points(ranges: tuple[tuple[float, float], ...], n: int, kind: str = "sobol") -> np.ndarray:
    """A scrambled quasi-random design of ``n`` points in ``ranges`` (log10, one per
    parameter), the same every time (DESIGN_SEED). Sobol wants a power of two, which ``n`` is
    rounded up to."""
    d = len(ranges)
    if kind == "sobol":
        unit = qmc.Sobol(d, scramble=True, rng=DESIGN_SEED).random_base2(max(0, math.ceil(math.log2(n))))
    elif kind == "lhs":
        unit = qmc.LatinHypercube(d, rng=DESIGN_SEED).random(n)
    else:
        raise HilError(f"--design {kind!r}: expected one of {', '.join(DESIGNS)}")
    lo, hi = np.array(ranges).T
    return qmc.scale(unit, lo, hi)


def design(objective: Objective, n: int = 32, kind: str = "sobol") -> MethodResult:
    """The best of a quasi-random design about the filter's own values
    (estimator.tune_params.design_ranges), with the manual point and the filter's own among
    its points: so the design is never worse than either."""
    start, rounds = len(objective.evaluations), objective.rounds
    cfg, params = objective.setup.cfg, objective.params
    ranges = design_ranges(cfg, params)
    points = [
        manual_point(cfg, params),
        start_point(cfg, params),
        *(tuple(p) for p in design_points(ranges, n, kind)),
    ]
    evs = objective.evaluate_many(points)
    box = ranges
    return MethodResult(
        "design",
        _best(objective, evs),
        _since(objective, start),
        rounds=objective.rounds - rounds,
        searched=box,
    )


def simplex_around(
    point: Sequence[float], steps: Sequence[float], params: tuple[Parameter, ...]
) -> np.ndarray:
    """A start for Nelder–Mead: the point and a step along each axis, turned back inward
    where it would leave the box."""
    simplex = [np.asarray(point, float)]
    for i, (p, step) in enumerate(zip(params, steps, strict=True)):
        v = np.asarray(point, float).copy()
        v[i] = v[i] + step if v[i] + step <= p.box_log10[1] else v[i] - step
        simplex.append(v)
    return np.array(simplex)


def nelder_mead(objective: Objective, simplex: np.ndarray, max_evals: int = 60) -> MethodResult:
    """Nelder–Mead (scipy's algorithm, evaluated a round of candidates at a time for up to
    SPECULATE_UP_TO_PARAMS parameters: estimator.simplex) from ``simplex``; the result is
    never worse than its best vertex."""
    start, rounds = len(objective.evaluations), objective.rounds
    # Speculation (the reflection and the expansion in one round) pays in two dimensions; in six
    # it doubled the evaluations without fewer rounds (hil bench, 2026-12-18): off there.
    speculate = len(objective.params) <= SPECULATE_UP_TO_PARAMS
    res = nelder_mead_batched(
        objective.values, simplex, maxfev=max_evals, xatol=NM_XATOL_DECADES, fatol=0.0, speculate=speculate
    )
    best = objective.evaluation(tuple(res.x))
    box = tuple(p.box_log10 for p in objective.params)
    return MethodResult(
        "nelder-mead", best, _since(objective, start), rounds=objective.rounds - rounds, searched=box
    )


def manual(objective: Objective) -> MethodResult:
    """The study's manual Qq, Qω (the grid's centre) and the filter's own values of the rest."""
    start = len(objective.evaluations)
    best = objective.evaluation(manual_point(objective.setup.cfg, objective.params))
    return MethodResult("manual", best, _since(objective, start))


def sequence_for(params: tuple[Parameter, ...]) -> tuple[str, ...]:
    """``--method all``: the study's comparison (grid, Nelder–Mead from its best, manual)
    for up to two parameters; for more, a design in the grid's place."""
    return ("grid" if len(params) <= 2 else "design", "nelder-mead", "manual")


def default_max_evals(params: tuple[Parameter, ...]) -> int:
    """Nelder–Mead's default budget: the study's 60 for two parameters, 30 a parameter above
    (with a design of 32, six parameters stay within 300 evaluations, speculative ones too)."""
    return 60 if len(params) <= 2 else 30 * len(params)


def evaluation_budget(
    methods: tuple[str, ...], n_params: int, grid_points: int, max_evals: int, design_size: int
) -> int:
    """The most evaluations scipy's sequential algorithms would make of ``methods`` (the
    batched Nelder–Mead may evaluate a few more, speculatively)."""
    per = {"nelder-mead": max_evals, "grid": grid_points**n_params, "design": design_size + 2, "manual": 1}
    return sum(per[m] for m in methods)


def tune_sequence(
    objective: Objective,
    methods: tuple[str, ...],
    *,
    grid_points: int = 9,
    max_evals: int = 60,
    design_size: int = 32,
    design_kind: str = "sobol",
) -> list[MethodResult]:
    """Each of ``methods`` in turn, one result each in that order. Nelder–Mead after the grid
    or a design starts from its best point (one grid cell, or DESIGN_STEP_DECADES, along
    each axis), so it refines it and is never worse; alone, from the manual point."""
    results: list[MethodResult] = []
    params = objective.params
    for method in methods:
        if method == "nelder-mead":
            before = next((r for r in results if r.method in ("grid", "design")), None)
            if before is not None and before.grid_axes is not None:
                steps = [float(a[1] - a[0]) if len(a) > 1 else 1.0 for a in before.grid_axes]
                at = before.best.point
            else:
                steps = [DESIGN_STEP_DECADES] * len(params)
                at = before.best.point if before else manual_point(objective.setup.cfg, params)
            results.append(nelder_mead(objective, simplex_around(at, steps, params), max_evals))
        elif method == "grid":
            results.append(grid(objective, grid_points))
        elif method == "design":
            results.append(design(objective, design_size, design_kind))
        elif method == "manual":
            results.append(manual(objective))
        else:
            raise HilError(f"tuning method {method!r}: expected one of {', '.join(METHODS)}")
    return results
