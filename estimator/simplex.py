"""Nelder–Mead as ``scipy.optimize.minimize(method="Nelder-Mead")`` runs it, with the points an
iteration may need sent to the objective together, so that a caller can spread them over cores.

The result is scipy's to the bit (x, fun, nfev, nit, and the sequence of simplices), for the case
the tuner uses: an ``initial_simplex``, a finite ``maxfev``, no ``maxiter``, no bounds, not
adaptive. The loop below is scipy 1.17's ``_minimize_neldermead`` line for line; only where a
value comes from differs: from a batch already evaluated, or from a batch of one.

At the budget's edge scipy checks the count *before* each evaluation: the point that would be
evaluation maxfev + 1 is not evaluated and the iteration stops where it is. Nothing of that
iteration is kept (a reflection better than the best, its expansion refused, is dropped), except
in a shrink: the vertices before the refused one are shrunk and evaluated, and the refused one is
moved but keeps its old value. The simplex is then sorted and x is its first vertex, fun the
least of its values.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

# scipy's non-adaptive coefficients, with its types: the ints keep 2*xbar - x exactly as scipy has it.
RHO, CHI, PSI, SIGMA = 1, 2, 0.5, 0.5

SUCCESS = "Optimization terminated successfully."
MAXFEV = "Maximum number of function evaluations has been exceeded."

# How many points the first round of an iteration sends: the reflection and the expansion, or
# those and both contractions. On c cores a round of m points costs ceil(m / c) evaluation times.
# With 2 it costs 1 time when scipy takes the reflection or the expansion, 2 when it contracts
# (a second round of the one contraction then needed); with 4 it costs 1 time on 4 cores but 2 on
# 2 cores, every iteration. So 2 on 2 or 3 cores (never slower there), 4 on 4 cores or more.
BATCH_SIZES = (2, 4)


class _BudgetSpent(Exception):
    """scipy's _MaxFuncCallError: the next evaluation would exceed maxfev."""


@dataclass(frozen=True)
class SimplexResult:
    x: np.ndarray  # as scipy's res.x
    fun: float  # as scipy's res.fun
    nfev: int  # the evaluations scipy's algorithm would have made (as res.nfev)
    nit: int  # as res.nit
    evaluated: int  # points actually sent to f_batch, speculative ones included
    rounds: int  # calls of f_batch (each one a parallel round)
    message: str


class _Objective:
    """f_batch behind scipy's counting wrapper: ``charge`` is scipy's count of an evaluation its
    logic uses, ``round`` the points actually sent, used or not."""

    def __init__(self, f_batch: Callable[[np.ndarray], np.ndarray], maxfev: int, dtype) -> None:
        self.f_batch, self.maxfev, self.dtype = f_batch, maxfev, dtype
        self.nfev = self.evaluated = self.rounds = 0

    @property
    def remaining(self) -> int:
        return max(self.maxfev - self.nfev, 0)

    def round(self, points: Sequence[np.ndarray]) -> list[float | None]:
        """The values of ``points``, in one call of f_batch (none for no points)."""
        if not points:
            return []
        # A fresh array, as scipy hands f a copy: f_batch may not alter the simplex.
        batch = np.array(points, dtype=self.dtype)
        values = np.asarray(self.f_batch(batch), dtype=float)
        if values.shape != (len(points),):
            raise ValueError(f"f_batch returned shape {values.shape} for {len(points)} points")
        self.rounds += 1
        self.evaluated += len(points)
        return [values[i] for i in range(len(points))]

    def charge(self) -> None:
        if self.nfev >= self.maxfev:
            raise _BudgetSpent
        self.nfev += 1

    def value(self, point: np.ndarray, known: float | None):
        """f(point) as scipy's logic asks for it: counted first (so refused past the budget), then
        taken from a round already made, or evaluated alone."""
        self.charge()
        return self.round([point])[0] if known is None else known


def _padded(values: list[float | None], n: int) -> list[float | None]:
    """The values of a round that sent the first len(values) of n points; None for the rest."""
    return values + [None] * (n - len(values))


def _in_one_round(objective: _Objective, points: np.ndarray, speculate: bool) -> list[float | None]:
    """Values for points scipy evaluates in turn whatever they give (the initial simplex's, a
    shrink's): those within the budget in one round, or none yet when not speculating."""
    return _padded(objective.round(list(points[: objective.remaining]) if speculate else []), len(points))


def _sorted(sim: np.ndarray, fsim: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # np.argsort's default kind, as scipy: not stable (numpy's SIMD sort sorts [1, 1, 0, 0] as
    # [3, 2, 1, 0]), so ties break as scipy's only if sorted exactly so, and as often.
    ind = np.argsort(fsim)
    return np.take(sim, ind, 0), np.take(fsim, ind, 0)


def _converged(sim: np.ndarray, fsim: np.ndarray, xatol: float, fatol: float) -> bool:
    return bool(
        np.max(np.ravel(np.abs(sim[1:] - sim[0]))) <= xatol and np.max(np.abs(fsim[0] - fsim[1:])) <= fatol
    )


def _candidates(sim: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Reflection, expansion, outside and inside contraction: scipy's expressions, so its bits."""
    n = sim.shape[1]
    xbar = np.add.reduce(sim[:-1], 0) / n
    xr = (1 + RHO) * xbar - RHO * sim[-1]
    xe = (1 + RHO * CHI) * xbar - RHO * CHI * sim[-1]
    xc = (1 + PSI * RHO) * xbar - PSI * RHO * sim[-1]
    xcc = (1 - PSI) * xbar + PSI * sim[-1]
    return xr, xe, xc, xcc


def _shrunk(sim: np.ndarray) -> np.ndarray:
    """Vertices 1..N moved halfway to vertex 0; scipy's row-by-row expression, vectorised (the
    same elementwise operations, and sim[0] does not move during a shrink)."""
    return sim[0] + SIGMA * (sim[1:] - sim[0])


def _first_round(candidates: tuple, remaining: int, speculate: bool, batch_size: int) -> list[np.ndarray]:
    """What an iteration sends before knowing its branch. With one evaluation left scipy can only
    reflect, so nothing else is worth sending; with two or more, any of the others may follow."""
    if not speculate:
        return []
    return list(candidates[: 1 if remaining < 2 else batch_size])


def _iterate(sim: np.ndarray, fsim: np.ndarray, objective: _Objective, speculate: bool, batch_size: int):
    """One iteration of scipy's loop body, in place on (sim, fsim) as scipy's; raises _BudgetSpent
    where scipy's would, leaving (sim, fsim) as scipy's are then."""
    xr, xe, xc, xcc = candidates = _candidates(sim)
    ahead = _padded(objective.round(_first_round(candidates, objective.remaining, speculate, batch_size)), 4)
    fxr = objective.value(xr, ahead[0])
    doshrink = 0
    if fxr < fsim[0]:
        fxe = objective.value(xe, ahead[1])
        if fxe < fxr:
            sim[-1], fsim[-1] = xe, fxe
        else:
            sim[-1], fsim[-1] = xr, fxr
    elif fxr < fsim[-2]:
        sim[-1], fsim[-1] = xr, fxr
    else:
        if fxr < fsim[-1]:
            fxc = objective.value(xc, ahead[2])
            if fxc <= fxr:
                sim[-1], fsim[-1] = xc, fxc
            else:
                doshrink = 1
        else:
            fxcc = objective.value(xcc, ahead[3])
            if fxcc < fsim[-1]:
                sim[-1], fsim[-1] = xcc, fxcc
            else:
                doshrink = 1
        if doshrink:
            _shrink(sim, fsim, objective, speculate)


def _shrink(sim: np.ndarray, fsim: np.ndarray, objective: _Objective, speculate: bool) -> None:
    """scipy's shrink: each vertex is moved, then evaluated, so the one the budget refuses is moved
    but keeps its old value. Only points scipy evaluates are sent: none is speculative."""
    shrunk = _shrunk(sim)
    ahead = _in_one_round(objective, shrunk, speculate)
    for j in range(1, len(sim)):
        sim[j] = shrunk[j - 1]
        fsim[j] = objective.value(sim[j], ahead[j - 1])


def _initial(sim: np.ndarray, objective: _Objective, speculate: bool) -> tuple[np.ndarray, np.ndarray]:
    """The vertices' values (inf for those past the budget), sorted twice as scipy does."""
    fsim = np.full((len(sim),), np.inf, dtype=float)
    ahead = _in_one_round(objective, sim, speculate)
    try:
        for k in range(len(sim)):
            fsim[k] = objective.value(sim[k], ahead[k])
    except _BudgetSpent:
        pass
    return _sorted(*_sorted(sim, fsim))


def _simplex(initial_simplex) -> np.ndarray:
    """scipy's copy of the initial simplex: its dtype if floating, else float64."""
    sim = np.atleast_2d(initial_simplex).copy()
    sim = np.asarray(sim, dtype=sim.dtype if np.issubdtype(sim.dtype, np.inexact) else np.float64)
    if sim.ndim != 2 or sim.shape[0] != sim.shape[1] + 1:
        raise ValueError("`initial_simplex` should be an array of shape (N+1,N)")
    return sim


def nelder_mead_batched(
    f_batch: Callable[[np.ndarray], np.ndarray],
    initial_simplex,
    *,
    maxfev: int,
    xatol: float = 1e-4,
    fatol: float = 1e-4,
    speculate: bool = True,
    batch_size: int = 2,
) -> SimplexResult:
    """scipy's Nelder–Mead from ``initial_simplex`` with ``maxfev``, ``xatol``, ``fatol``, where
    ``f_batch(points (m, n)) -> (m,)`` evaluates a round of points. With ``speculate`` each
    iteration first sends ``batch_size`` candidates (see BATCH_SIZES), a shrink its N points, the
    initial simplex its N + 1; without, one point per call, exactly scipy's sequence."""
    if not math.isfinite(maxfev):
        raise ValueError("maxfev must be finite (scipy then also bounds the iterations)")
    if batch_size not in BATCH_SIZES:
        raise ValueError(f"batch_size must be one of {BATCH_SIZES}, not {batch_size}")
    sim = _simplex(initial_simplex)
    objective = _Objective(f_batch, maxfev, sim.dtype)
    sim, fsim = _initial(sim, objective, speculate)
    iterations = 1
    while objective.nfev < maxfev:  # scipy's maxiter is inf when maxfev is given
        try:
            if _converged(sim, fsim, xatol, fatol):
                break
            _iterate(sim, fsim, objective, speculate, batch_size)
            iterations += 1
        except _BudgetSpent:
            pass
        sim, fsim = _sorted(sim, fsim)
    return SimplexResult(
        x=sim[0].copy(),
        fun=float(np.min(fsim)),
        nfev=objective.nfev,
        nit=iterations,
        evaluated=objective.evaluated,
        rounds=objective.rounds,
        message=MAXFEV if objective.nfev >= maxfev else SUCCESS,
    )
