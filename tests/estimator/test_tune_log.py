"""The tuner's evaluations log (estimator.tune_log) and the search resumed from it: each
evaluation a line that reads back to the bit, a line a kill cut left out and written over, a
log of another run refused, and a search given the first k evaluations of an uninterrupted one
walking its very path, making only the rest."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from estimator import tune as t
from estimator import tune_eval as te
from estimator.tune_log import (
    EvaluationLog,
    evaluation_from_record,
    evaluation_record,
    identity_mismatch,
    read_log,
)
from estimator.tune_params import parse_params, values_of
from hil.config.filter import load_filter
from hil.errors import HilError

CFG = load_filter()
PARAMS = parse_params("qq,qw", CFG)
IDENTITY = {
    "captures": [{"path": "a.log", "sha256": "aa"}, {"path": "b.log", "sha256": "bb"}],
    "filter": {"path": "seed.toml", "sha256": "ff"},
    "params": ["qq", "qw"],
    "burn_in_s": 100.0,
    "objective": "nll",
    "search": {
        "methods": ["nelder-mead"],
        "grid_points": 9,
        "max_evals": 15,
        "design_points": 32,
        "design": "sobol",
    },
}


def evaluation(point, nll=-16.25, armse=math.nan, updates=3999) -> te.Evaluation:
    point = tuple(float(v) for v in point)
    return te.Evaluation(
        point, values_of(PARAMS, point), armse, armse, nll, 3.0 + nll / 1e3, updates, math.nan
    )


def bowl(points) -> list[te.Evaluation]:
    """A smooth objective of the point (its minimum at Qq = 1e-11, Qω = 1e-12), as NLL."""
    return [
        evaluation(p, nll=(p[0] + 11.0) ** 2 + 2.0 * (p[1] + 12.0) ** 2 + 0.3 * p[0] * p[1]) for p in points
    ]


@pytest.mark.parametrize(
    "ev",
    [
        evaluation((-9.123456789, -10.000000001), nll=-16.259623790543561, armse=0.0100888767443712),
        evaluation((-2.0, -4.0), nll=math.inf, updates=0),  # a filter given up on: NLL inf, no NIS
    ],
    ids=["finite", "diverged"],
)
def test_an_evaluation_reads_back_from_its_line_to_the_bit(ev):
    line = json.dumps(evaluation_record(ev), allow_nan=False)  # strict JSON: no NaN, no Infinity
    back = evaluation_from_record(json.loads(line), PARAMS)
    assert repr(back) == repr(ev)
    assert json.loads(line)["values"] == {
        "noise.q_att_per_s": 10 ** ev.point[0],
        "noise.q_rate_per_s": 10 ** ev.point[1],
    }


def test_a_line_a_kill_cut_is_left_out_and_written_over(tmp_path):
    path = tmp_path / "evaluations.jsonl"
    evs = bowl([(-9.0, -10.0), (-10.0, -10.0), (-10.0, -9.0)])
    with EvaluationLog(path, IDENTITY) as log:
        for ev in evs:
            log.write(ev)
    whole = path.read_bytes()
    path.write_bytes(whole + b'{"point": [-8.5, -1')  # SIGKILL in the middle of a line
    logged = read_log(path, IDENTITY, PARAMS)
    assert logged.lines == 4 and logged.end_bytes == len(whole)
    assert [repr(logged.evaluations[t.Objective.key(e.point)]) for e in evs] == list(map(repr, evs))
    more = bowl([(-8.5, -12.0)])[0]
    with EvaluationLog(path, IDENTITY, resume_at=logged) as log:
        assert log.written == 3
        log.write(more)
    again = read_log(path, IDENTITY, PARAMS)
    assert again.lines == 5 and repr(again.evaluations[more.point]) == repr(more)
    assert path.read_bytes().startswith(whole) and path.read_bytes().count(b"\n") == 5


def test_a_log_only_begins_with_the_first_evaluation(tmp_path):
    """A run that ends before its first evaluation (a mistake in what was given) leaves no log."""
    with EvaluationLog(tmp_path / "evaluations.jsonl", IDENTITY):
        pass
    assert not (tmp_path / "evaluations.jsonl").exists()


@pytest.mark.parametrize(
    ("line", "said"),
    [
        (
            '{"point": [-9.0], "updates": 1}',
            "line 3: not an evaluation of this run (its point is not 2 numbers)",
        ),
        (
            '{"point": [-9.0, "x"], "updates": 1}',
            "line 3: not an evaluation of this run ('x' is not a figure)",
        ),
        ('{"point": [-9.0, -9.0], "updates": -1}', "line 3: not an evaluation of this run (its updates"),
        ("[1, 2", "line 3: not an evaluation of this run (Expecting"),
        ("\xff", "line 3: not an evaluation of this run ("),
    ],
    ids=["short point", "a word", "negative count", "cut JSON", "not UTF-8"],
)
def test_a_broken_line_inside_the_log_is_one_line_naming_it(tmp_path, line, said):
    path = tmp_path / "evaluations.jsonl"
    with EvaluationLog(path, IDENTITY) as log:
        log.write(bowl([(-9.0, -10.0)])[0])
    with path.open("ab") as f:
        f.write(line.encode("latin-1") + b"\n")
        f.write(json.dumps(evaluation_record(bowl([(-9.5, -10.0)])[0])).encode() + b"\n")
    with pytest.raises(HilError) as err:
        read_log(path, IDENTITY, PARAMS)
    assert str(err.value).startswith(f"{path}, {said}"), err.value


def test_a_file_that_is_not_a_log_is_refused(tmp_path):
    path = tmp_path / "evaluations.jsonl"
    path.write_text('{"format": "something else"}\n')
    with pytest.raises(HilError, match=r"line 1: not the header of a hil tune log"):
        read_log(path, IDENTITY, PARAMS)
    path.write_text("")
    with pytest.raises(HilError, match=r"no header line"):
        read_log(path, IDENTITY, PARAMS)


def _changed(key: str, value: object) -> dict:
    changed = json.loads(json.dumps(IDENTITY))
    if key.startswith("search."):
        changed["search"][key.split(".")[1]] = value
    elif key == "capture":
        changed["captures"][1] = {"path": "c.log", "sha256": "cc"}
    elif key == "filter":
        changed["filter"] = {"path": "flight.toml", "sha256": "ee"}
    else:
        changed[key] = value
    return changed


@pytest.mark.parametrize(
    ("key", "value", "said"),
    [
        ("capture", None, "its capture b.log is not c.log (their frames or truth differ)"),
        ("captures", [{"path": "a.log", "sha256": "aa"}], "it tuned over 2 capture(s), this run over 1"),
        ("filter", None, "its filter seed.toml is not flight.toml (their values differ)"),
        ("params", ["qq", "r_gyro"], "it had --params qq,qw, this run qq,r_gyro"),
        ("burn_in_s", 0.0, "it had --burn-in 100.0, this run 0.0"),
        ("objective", "armse", "it had --objective nll, this run armse"),
        ("search.max_evals", 30, "it had --max-evals 15, this run 30"),
        (
            "search.methods",
            ["grid", "nelder-mead", "manual"],
            "it had --method nelder-mead, this run grid,nelder-mead,manual",
        ),
    ],
)
def test_a_log_of_another_run_is_told_by_its_first_difference(tmp_path, key, value, said):
    now = _changed(key, value)
    assert identity_mismatch(IDENTITY, now) == said
    assert identity_mismatch(now, now) is None
    path = tmp_path / "evaluations.jsonl"
    with EvaluationLog(path, IDENTITY) as log:
        log.write(bowl([(-9.0, -10.0)])[0])
    with pytest.raises(HilError) as err:
        read_log(path, now, PARAMS)
    assert str(err.value) == (
        f"{path}: the log is of another tuning: {said}; resume only the run it logs, or start again with --force"
    )


def test_a_hand_edited_header_is_a_difference_not_a_traceback():
    assert (
        identity_mismatch({"captures": "?", "filter": 3}, IDENTITY)
        == "it tuned over 0 capture(s), this run over 2"
    )
    assert identity_mismatch(None, IDENTITY) is not None


def search(known=None, calls=None):
    """Nelder–Mead from the manual point over :func:`bowl`, as hil tune runs it."""
    setup = te.Setup((), CFG, None, PARAMS, 100.0)  # type: ignore[arg-type]  # bowl needs no model

    def batch_map(points):
        if calls is not None:
            calls.extend(points)
        return bowl(points)

    objective = t.Objective(setup, "nll", batch_map=batch_map, known=known)
    return objective, t.tune_sequence(objective, ("nelder-mead", "manual"), max_evals=40)


@pytest.mark.parametrize("share", [0.0, 0.3, 0.7, 1.0])
def test_a_search_given_the_first_evaluations_of_a_run_walks_its_path_and_makes_only_the_rest(share):
    whole, results = search()
    k = int(share * len(whole.evaluations))
    # an interrupted run's log: its first k evaluations, in the order they ended (any)
    logged = {t.Objective.key(e.point): e for e in reversed(whole.evaluations[:k])}
    calls: list = []
    resumed, again = search(logged, calls)
    assert [repr(r.best) for r in again] == [repr(r.best) for r in results]
    assert [r.path for r in again] == [r.path for r in results]
    assert (resumed.rounds, len(resumed.evaluations)) == (whole.rounds, len(whole.evaluations))
    assert resumed.reused == k and len(calls) == len(whole.evaluations) - k
    assert not {t.Objective.key(p) for p in calls} & set(logged)  # none of the log made again
    assert len(whole.evaluations) > 10 and np.isfinite(results[0].best.nll)
