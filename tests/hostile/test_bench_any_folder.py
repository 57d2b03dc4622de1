"""``hil bench`` runs in any folder any number of times (issue 27, item 10): its start-up
and demo rows ran ``hil demo -o`` twice into one folder, the second was refused (the output
policy), and the bench ended in a CalledProcessError traceback. Interpreted (HIL_NO_JIT): the
pattern is the same, in seconds rather than minutes of compiling."""

from __future__ import annotations

import sys

import pytest
from helpers import run_hil

from hil.app.bench import bench_demo, run_child
from hil.errors import HilError


@pytest.fixture(autouse=True)
def interpreted(monkeypatch):
    monkeypatch.setenv("HIL_NO_JIT", "1")  # inherited by every child run of the bench


def test_the_start_up_bench_runs_twice_in_a_new_folder(tmp_path):
    for n in (1, 2):
        run = run_hil(
            "bench", "--only", "startup", "--quick", "-o", f"b{n}.json", cwd=tmp_path, timeout_s=120
        )
        assert run.rc == 0 and "Traceback" not in run.err, run
        assert "demo -d 5" in run.out and (tmp_path / f"b{n}.json").is_file()
    assert not (tmp_path / ".cache").exists()  # its demos' folders were temporary, and are gone


def test_the_demo_bench_runs_twice_into_the_same_folder(tmp_path):
    for _ in range(2):
        row = bench_demo(tmp_path / "bench", repeat=1, duration_s=5.0)
        assert row["frames_on_the_bus"] > 0 and row["demo_one_orbit_wall_s"]["n"] == 1
    assert list((tmp_path / "bench").iterdir()) == []  # the runs' folders removed after


def test_a_failed_child_run_is_one_line_naming_it():
    with pytest.raises(HilError) as raised:
        run_child(
            [sys.executable, "-c", "import sys; print('x', file=sys.stderr); sys.exit('it broke')"], "a child"
        )
    assert str(raised.value) == "bench: a child failed (exit status 1): it broke"
    with pytest.raises(HilError, match=r"killed by SIGKILL"):
        run_child(
            [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGKILL)"], "a child"
        )
