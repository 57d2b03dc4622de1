"""Workers: the same tasks on this machine's processes and on a real Dask cluster (a scheduler
and two worker processes on 127.0.0.1) give the same results, in the items' order; a task's
HilError reaches the caller; a scheduler that is not there is one line naming it, at once;
and ``hil accuracy``'s figures are the same on the cluster as on the local cores."""

from __future__ import annotations

import math
import sys
import time
from multiprocessing import resource_tracker

import cloudpickle
import psutil
import pytest

from hil.app.accuracy import accuracy_runs
from hil.app.dask_cluster import local_dask_cluster
from hil.app.workers import Workers
from hil.config.scenario import with_overrides
from hil.errors import HilError
from hil.io import jsonout

# The cluster's workers cannot import a test module: its functions travel by value there.
cloudpickle.register_pickle_by_value(sys.modules[__name__])

ITEMS = list(range(8))


def scaled_late_first(shared: dict, item: int) -> tuple[int, int]:
    """(item, item × factor), the early items slowest: they end after the later ones."""
    time.sleep(0.02 * (len(ITEMS) - item))
    return item, item * shared["factor"]


def refuse_three(shared: object, item: int) -> int:
    if item == 3:
        raise HilError(f"item {item}: refused")
    return item


EXPECTED = [(i, 7 * i) for i in ITEMS]


@pytest.fixture(scope="module")
def cluster():
    """A real scheduler and two real worker processes, one thread each; no process left after."""
    resource_tracker.ensure_running()  # multiprocessing's helper, this process's for its life
    before = set(psutil.Process().children(recursive=True))
    with local_dask_cluster(2) as address:
        started = set(psutil.Process().children(recursive=True)) - before
        assert len(started) == 2
        yield address
    assert [p.pid for p in started if p.is_running() and p.status() != psutil.STATUS_ZOMBIE] == []


def test_local_workers_return_the_results_in_the_items_order_and_count_each_as_it_ends():
    told = []
    with Workers(shared={"factor": 7}, local_workers=2) as workers:
        assert workers.n_workers == 2 and workers.where == "2 local processes"
        results = workers.map(scaled_late_first, ITEMS, on_result=lambda n, total: told.append((n, total)))
    assert results == EXPECTED
    assert told == [(n, len(ITEMS)) for n in range(len(ITEMS) + 1)]


@pytest.mark.parametrize("where", ["local", "cluster"])
def test_a_task_s_hil_error_is_raised_in_the_caller_with_its_message(where, request):
    scheduler = request.getfixturevalue("cluster") if where == "cluster" else None
    with Workers(scheduler, local_workers=2) as workers, pytest.raises(HilError, match=r"^item 3: refused$"):
        workers.map(refuse_three, ITEMS)


def test_the_cluster_gives_the_local_results_and_reports_its_two_workers(cluster):
    told = []
    with Workers(cluster, shared={"factor": 7}) as workers:
        assert workers.n_workers == 2 and workers.where == f"{cluster}: 2 workers"
        results = workers.map(scaled_late_first, ITEMS, on_result=lambda n, total: told.append(n))
    assert results == EXPECTED
    assert told == list(range(len(ITEMS) + 1))


def test_a_scheduler_that_is_not_there_is_one_line_naming_it_at_once():
    started = time.monotonic()
    with pytest.raises(HilError) as refused:
        Workers("tcp://127.0.0.1:1")
    assert time.monotonic() - started < 2.0
    message = str(refused.value)
    assert (
        message.startswith("tcp://127.0.0.1:1: cannot connect to the Dask scheduler (")
        and "\n" not in message
    )


def figures(runs: list[dict]) -> str:
    """The runs' figures but their wall times, as JSON (NaN as null: a NaN equals itself)."""
    return jsonout.dumps([{k: v for k, v in r.items() if k != "wall_time_s"} for r in runs])


def test_accuracy_on_the_cluster_gives_the_local_figures(cluster, seed, tmp_path):
    sc = with_overrides(seed, simulation={"duration_s": 300.0})
    local = accuracy_runs(sc, None, seeds=2, jobs=2, out=tmp_path / "local", regimes=("warm",))
    remote = accuracy_runs(sc, None, seeds=2, scheduler=cluster, out=tmp_path / "cluster", regimes=("warm",))
    assert [(r["seed"], r["regime"]) for r in remote.runs] == [(1, "warm"), (2, "warm")]
    assert all(math.isfinite(r["convergence_time_s"]) for r in local.runs)  # figures worth comparing
    assert figures(remote.runs) == figures(local.runs)
    # a shared filesystem here: each run's folder beside accuracy.json, as locally
    assert (tmp_path / "cluster" / "warm-seed2" / "estimates.csv").is_file()


def test_tuning_on_the_cluster_finds_what_the_local_cores_find(cluster, tmp_path):
    """``hil tune --scheduler``: the capture goes to the workers once, the candidates as tasks;
    the search, its every evaluation and the filter file written are the local run's."""
    from hil.app.tuning import tune_captures
    from hil.cli import main
    from hil.resources import DEFAULT_FILTER

    capture = tmp_path / "run.log"
    assert main(["emulate", "-i", "virtual", "-d", "300", "--record", str(capture)]) == 0
    runs = {}
    for where, scheduler in (("local", None), ("cluster", cluster)):
        done = tune_captures(
            [capture],
            DEFAULT_FILTER,
            params="qq,qw,r_mag",
            method="all",
            design_size=4,
            max_evals=10,
            burn_in_s=100.0,
            out=tmp_path / where,
            scheduler=scheduler,
            local_workers=2,
        )
        runs[where] = done
    local, remote = (runs[w].summary for w in ("local", "cluster"))
    assert remote["workers"].endswith(": 2 workers") and local["workers"] == "2 local processes"
    # As JSON: every figure to its last digit, NaN (no truth) as null on both sides.
    same = {k: v for k, v in local.items() if k not in ("wall_time_s", "workers")}
    assert jsonout.dumps({k: remote[k] for k in same}) == jsonout.dumps(same)
    assert local["evaluations"] > 10
    text = {w: (runs[w].folder / "filter.toml").read_text() for w in runs}
    assert text["cluster"] == text["local"]
