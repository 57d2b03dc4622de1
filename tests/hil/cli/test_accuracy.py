"""``hil accuracy --scheduler``: a scheduler that is not there is one line naming it, exit 2."""

from __future__ import annotations

from helpers import run_hil


def test_a_scheduler_that_is_not_there_is_one_line_and_exit_status_2(tmp_path):
    run = run_hil(
        "accuracy",
        "--scheduler",
        "tcp://127.0.0.1:1",
        "-n",
        "1",
        "-d",
        "1",
        "-r",
        "warm",
        "-o",
        tmp_path / "acc",
        timeout_s=60,
    )
    line = run.one_line_error("accuracy", "tcp://127.0.0.1:1: cannot connect to the Dask scheduler (")
    assert "refused" in line.lower()
