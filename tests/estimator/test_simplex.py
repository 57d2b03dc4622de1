"""The batched Nelder–Mead against scipy's own: the same x, fun, nfev and nit to the bit, at every
budget, and with fewer rounds of evaluation when it speculates."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize, rosen

from estimator.simplex import MAXFEV, nelder_mead_batched

# (speculate, batch_size): scipy's sequence, the 2-core policy, the 4-core one.
POLICIES = [(False, 2), (True, 2), (True, 4)]

H = np.array([[3.0, 1.0, 0.0], [1.0, 2.0, 0.5], [0.0, 0.5, 1.0]])


def bowl(x):
    d = x - np.linspace(0.3, -0.4, len(x))
    return float(d @ H[: len(x), : len(x)] @ d)


def steps(x):
    """Terraces of width 1/8 and a flat floor: ties in every sort, and shrinks on the floor."""
    return float(np.floor(8 * np.sum((x - 0.3) ** 2)) / 8)


def boxed(x):
    """Rosenbrock inside |x| <= 1.5 and 1e300 outside, as the tuner's objective is."""
    return 1e300 if np.any(np.abs(x) > 1.5) else float(rosen(x))


def holed(x):
    """Rosenbrock inside |x| <= 1.5 and NaN outside: every comparison with NaN is false."""
    return np.nan if np.any(np.abs(x) > 1.5) else float(rosen(x))


def batched(f, seen=None):
    """f over a round of points, recording the rounds in ``seen`` if given."""

    def f_batch(points):
        if seen is not None:
            seen.append(points.copy())
        return np.array([f(p) for p in points])

    return f_batch


def scipy_nm(f, simplex, maxfev, xatol, fatol, calls=None):
    def f_one(x):
        if calls is not None:
            calls.append(x.copy())
        return f(x)

    options = {"initial_simplex": simplex, "maxfev": maxfev, "xatol": xatol, "fatol": fatol}
    return minimize(f_one, simplex[0], method="Nelder-Mead", options=options)


def assert_same(f, simplex, maxfev, xatol, fatol, policies=POLICIES):
    """Each policy's result is scipy's, to the bit; returns them, and scipy's."""
    expected = scipy_nm(f, simplex, maxfev, xatol, fatol)
    results, tolerances = [], {"xatol": xatol, "fatol": fatol}
    for speculate, batch_size in policies:
        got = nelder_mead_batched(
            batched(f), simplex, maxfev=maxfev, **tolerances, speculate=speculate, batch_size=batch_size
        )
        where = (maxfev, speculate, batch_size)
        assert np.array_equal(got.x, expected.x), (where, got.x, expected.x)
        assert got.fun == expected.fun or (np.isnan(got.fun) and np.isnan(expected.fun)), where
        assert (got.nfev, got.nit, got.message) == (expected.nfev, expected.nit, expected.message), where
        assert got.evaluated >= got.nfev
        results.append(got)
    return results, expected


def budgets(nfev, dense=60, stride=5):
    """Every budget up to ``dense``, then one in ``stride``, then each about ``nfev`` (the budget
    the run converges within): the stops before, within and after the last iteration."""
    return sorted({*range(min(dense, nfev)), *range(dense, nfev, stride), *range(max(nfev - 3, 0), nfev + 3)})


TRIANGLE = np.array([[-1.2, 1.0], [-0.7, 1.0], [-1.2, 1.5]])
CASES_2D = {
    "rosenbrock": (rosen, TRIANGLE),
    "bowl": (bowl, np.array([[2.0, 2.0], [2.5, 2.0], [2.0, 2.5]])),
    "steps": (steps, np.array([[1.0, -0.5], [1.3, -0.5], [1.0, -0.2]])),
    "boxed": (boxed, np.array([[1.2, -1.2], [1.45, -1.2], [1.2, -0.95]])),
    "holed": (holed, np.array([[1.2, -1.2], [1.45, -1.2], [1.2, -0.95]])),
}


@pytest.mark.parametrize("tolerances", [(1e-4, 1e-4), (0.02, 0.0)])  # scipy's defaults; the tuner's
@pytest.mark.parametrize("case", CASES_2D)
def test_budgets_in_2d_give_scipys_result(case, tolerances):
    """Stops at the initial simplex, a reflection, an expansion, a contraction and within shrinks
    ("steps" shrinks from its 13th evaluation), and then on xatol/fatol. With fatol = 0 the bowl
    never converges: its simplex collapses to a point it shrinks about for ever."""
    f, simplex = CASES_2D[case]
    full = scipy_nm(f, simplex, 350, *tolerances)
    assert full.success or case == "bowl"
    for maxfev in budgets(full.nfev):
        assert_same(f, simplex, maxfev, *tolerances)


def test_the_steps_function_has_ties():
    """The tie-breaking is exercised: values repeat within the simplex, so the sort's order of
    equals decides which vertex is worst."""
    f, simplex = CASES_2D["steps"]
    values = scipy_nm(f, simplex, 10_000, 1e-4, 1e-4).final_simplex[1]
    assert len(set(values)) < len(values)


def simplex_6d(corner, step):
    return np.vstack([np.full(6, corner), corner + step * np.eye(6)])


CASES_6D = {
    "rosenbrock": (rosen, simplex_6d(0.5, 0.4)),
    "boxed": (boxed, simplex_6d(1.2, 0.25)),  # reflections leave the box: 11 points at 1e300
    "steps": (steps, simplex_6d(0.8, 0.4)),  # shrinks of 6 points from the 50th evaluation
}


@pytest.mark.parametrize("case", CASES_6D)
def test_budgets_in_6d_give_scipys_result(case):
    """As in 2-D; here the sort's ties matter too: numpy's argsort of 7 values is not stable where
    that of 3 is, and a stable sort fails the steps and boxed cases."""
    f, simplex = CASES_6D[case]
    full = scipy_nm(f, simplex, 20_000, 1e-4, 1e-4)
    assert full.success
    for maxfev in budgets(full.nfev, dense=60, stride=29):
        assert_same(f, simplex, maxfev, 1e-4, 1e-4)
    # The tuner's tolerances: fatol = 0 runs Rosenbrock to the budget, shrinking from the 1407th.
    assert_same(f, simplex, 2500, 0.02, 0.0)


@settings(max_examples=100, deadline=None)
@given(
    case=st.sampled_from(sorted(CASES_2D)),
    vertices=st.lists(st.floats(-2.0, 2.0), min_size=6, max_size=6),
    maxfev=st.integers(0, 300),
    tolerances=st.sampled_from([(1e-4, 1e-4), (0.02, 0.0), (1e-3, 0.0)]),
)
def test_random_simplices_and_budgets_give_scipys_result(case, vertices, maxfev, tolerances):
    f, _ = CASES_2D[case]
    assert_same(f, np.array(vertices).reshape(3, 2), maxfev, *tolerances)


def test_a_budget_that_refuses_the_expansion_drops_the_better_reflection():
    """scipy counts before evaluating: the expansion past the budget is never evaluated, the
    iteration is abandoned, and the reflection, though better than the best, is not kept."""

    def f(x):
        return float(-(x[0] + 2 * x[1]))

    simplex = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])  # f: 0, -1, -2; reflection (1, 1): -3
    expected = scipy_nm(f, simplex, 4, 1e-4, 1e-4)
    assert (list(expected.x), expected.fun, expected.nfev, expected.nit) == ([0.0, 1.0], -2.0, 4, 1)
    (_, got, _), _ = assert_same(f, simplex, 4, 1e-4, 1e-4)
    # One evaluation left: only the reflection was sent, the expansion could not have been used.
    assert (got.evaluated, got.rounds, got.message) == (4, 2, MAXFEV)


def test_a_budget_within_a_shrink_leaves_scipys_half_shrunk_simplex():
    """The refused vertex is moved but keeps its old value; x and fun are those of the sorted
    simplex then. Reflection (1, -1) and inside contraction (0.25, 0.5) both fail: a shrink."""
    at_vertices = {(0.0, 0.0): 0.0, (1.0, 0.0): 1.0, (0.0, 1.0): 2.0}

    def f(x):
        return at_vertices.get(tuple(x), 3.0 + x[0] + x[1])

    simplex = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    expected = scipy_nm(f, simplex, 6, 1e-4, 1e-4)  # 3 vertices, reflection, contraction, 1 of 2
    sim, fsim = expected.final_simplex
    assert np.array_equal(sim, [[0.0, 0.0], [0.0, 0.5], [0.5, 0.0]]) and list(fsim) == [0.0, 2.0, 3.5]
    (_, got, _), _ = assert_same(f, simplex, 6, 1e-4, 1e-4)
    # Rounds: the vertices, reflection and expansion (unused), contraction, the one shrunk vertex
    # the budget allows: a shrink sends only what scipy evaluates.
    assert (got.evaluated, got.rounds) == (7, 4)


@pytest.mark.parametrize("maxfev", [0, 1, 2])
def test_a_budget_within_the_initial_simplex(maxfev):
    """Vertices past the budget keep scipy's inf; x is the best of those evaluated (or vertex 0)."""
    (_, got, _), _ = assert_same(rosen, TRIANGLE, maxfev, 1e-4, 1e-4)
    assert (got.nfev, got.nit, got.rounds) == (maxfev, 1, min(maxfev, 1))
    assert got.fun == (np.inf if maxfev == 0 else min(rosen(v) for v in TRIANGLE[:maxfev]))


def test_a_nan_vertex_makes_fun_nan_while_x_is_the_best_other():
    """scipy's fun is np.min of the values, NaN if one is; x is the first after argsort, which
    puts NaN last."""
    simplex = np.array([[0.0, 0.0], [2.0, 0.0], [0.5, 0.5]])
    (got, *_), expected = assert_same(holed, simplex, 3, 1e-4, 1e-4)
    assert np.isnan(expected.fun) and np.array_equal(got.x, [0.0, 0.0])  # f: 1, NaN, 6.5


def test_without_speculation_f_sees_scipys_sequence_one_point_a_call():
    calls, seen = [], []
    expected = scipy_nm(rosen, TRIANGLE, 1000, 1e-4, 1e-4, calls)
    got = nelder_mead_batched(batched(rosen, seen), TRIANGLE, maxfev=1000, speculate=False)
    assert [len(r) for r in seen] == [1] * len(calls)
    assert np.array_equal(np.vstack(seen), np.array(calls))
    assert got.rounds == got.evaluated == got.nfev == expected.nfev


@pytest.mark.parametrize("batch_size", [2, 4])
@pytest.mark.parametrize("n", [2, 6])
def test_speculation_sends_finite_points_scipys_among_them_in_order(n, batch_size):
    simplex = TRIANGLE if n == 2 else simplex_6d(0.5, 0.4)
    calls, seen = [], []
    expected = scipy_nm(rosen, simplex, 5000, 1e-4, 1e-4, calls)
    got = nelder_mead_batched(batched(rosen, seen), simplex, maxfev=5000, batch_size=batch_size)
    sent = np.vstack(seen)
    assert np.all(np.isfinite(sent))
    assert got.evaluated == len(sent) >= got.nfev == expected.nfev
    assert got.rounds == len(seen)
    assert max(len(r) for r in seen[1:]) <= max(batch_size, n)  # a round or a shrink
    # scipy's points are a subsequence of those sent: speculation adds points, never reorders.
    rest = iter(map(tuple, sent))
    assert all(any(p == q for q in rest) for p in map(tuple, calls))


def test_speculation_takes_fewer_rounds_than_scipy_evaluations():
    """Rosenbrock 2-D from TRIANGLE: 156 evaluations for scipy; 128 rounds (0.82) sending 2 a
    round, 84 (0.54) sending 4. The gain is limited by contractions, a second round each. (6-D
    from simplex_6d(0.5, 0.4): 745 evaluations, 631 rounds (0.85) and 487 (0.65).)"""
    sequential = nelder_mead_batched(batched(rosen), TRIANGLE, maxfev=1000, speculate=False)
    two = nelder_mead_batched(batched(rosen), TRIANGLE, maxfev=1000, batch_size=2)
    four = nelder_mead_batched(batched(rosen), TRIANGLE, maxfev=1000, batch_size=4)
    assert sequential.rounds == sequential.nfev == two.nfev == four.nfev
    assert four.rounds < two.rounds < 0.9 * two.nfev
    assert four.rounds == four.nit  # 1 initial round, then 1 per iteration: no shrink here


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="batch_size"):
        nelder_mead_batched(batched(rosen), TRIANGLE, maxfev=10, batch_size=3)
    with pytest.raises(ValueError, match="finite"):
        nelder_mead_batched(batched(rosen), TRIANGLE, maxfev=np.inf)
    with pytest.raises(ValueError, match="shape"):
        nelder_mead_batched(lambda p: np.zeros(len(p) + 1), TRIANGLE, maxfev=10)
