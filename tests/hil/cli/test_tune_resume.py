"""``hil tune`` interrupted keeps every evaluation it made (evaluations.jsonl) and ``--resume``
continues from them to the uninterrupted run's result, making only the rest (before: Ctrl-C
gave exit 130 and an empty folder). A log of another run is refused in one line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import REPO

from hil.cli import main
from hil.io import jsonout

# Nelder–Mead over Qq, Qω by NLL: 18 evaluations, a third of a second each on 300 s of frames.
TUNE = ("--params", "qq,qw", "--method", "nelder-mead", "--objective", "nll", "--burn-in", "100")
TUNE += ("--max-evals", "15", "--no-progress", "--workers", "2")
WAIT_S = 600.0  # for a run's first lines: loading numba's kernels, compiling them if stale


@pytest.fixture(scope="module")
def capture(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("resume") / "run.log"
    assert main(["emulate", "-i", "virtual", "-d", "300", "--record", str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def uninterrupted(capture) -> Path:
    out = capture.parent / "whole"
    assert main(["tune", str(capture), *TUNE, "-o", str(out)]) == 0
    return out


def lines(log: Path) -> int:
    try:
        return log.read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def interrupted(capture: Path, out: Path, sig: signal.Signals, after_lines: int, *extra: str):
    """``hil tune`` in a process group of its own (as a terminal's), sent ``sig`` once its log
    has ``after_lines`` lines: its exit status, stderr and the log's lines then."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil", "tune", str(capture), *TUNE, "-o", str(out), *extra],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    deadline = time.monotonic() + WAIT_S
    try:
        while lines(out / "evaluations.jsonl") < after_lines and proc.poll() is None:
            assert time.monotonic() < deadline, "no evaluations logged"
            time.sleep(0.02)
        os.killpg(proc.pid, sig)  # the whole group, as Ctrl-C is: the workers too
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, err, lines(out / "evaluations.jsonl")


def test_an_interrupted_tuning_resumed_ends_where_the_uninterrupted_one_does(
    capture, uninterrupted, tmp_path
):
    out = tmp_path / "part"
    rc, err, logged = interrupted(capture, out, signal.SIGTERM, 4)
    saved = logged - 1  # the header
    assert rc == 143 and "Traceback" not in err and len(err.splitlines()) == 1, (rc, err)
    assert err == (
        f"hil tune: interrupted by SIGTERM; {saved} evaluations saved in {out / 'evaluations.jsonl'}: "
        f"run the same command with --resume -o {out} to go on from them\n"
    )
    # resumed, and interrupted again, by Ctrl-C this time
    rc, err, logged_again = interrupted(capture, out, signal.SIGINT, logged + 3, "--resume")
    assert rc == 130 and "Traceback" not in err and "interrupted by SIGINT" in err, (rc, err)
    assert logged_again > logged

    assert main(["tune", str(capture), *TUNE, "-o", str(out), "--resume"]) == 0
    whole = json.loads((uninterrupted / "tune.json").read_text())
    resumed = json.loads((out / "tune.json").read_text())
    assert jsonout.dumps(resumed["methods"]) == jsonout.dumps(whole["methods"])  # to the last digit
    assert resumed["best"] == whole["best"] and resumed["evaluations"] == whole["evaluations"]
    assert resumed["evaluations_reused"] == logged_again - 1 and resumed["evaluations_reused"] > 0
    assert resumed["evaluations"] - resumed["evaluations_reused"] < whole["evaluations"]  # fewer made
    assert (out / "filter.toml").read_text() == (uninterrupted / "filter.toml").read_text()
    # every evaluation once, each as the uninterrupted run made it (in the order they ended)
    ours, theirs = ((f / "evaluations.jsonl").read_text().splitlines() for f in (out, uninterrupted))
    assert ours[0] == theirs[0] and sorted(ours[1:]) == sorted(theirs[1:])


def test_a_finished_tuning_resumed_makes_no_evaluation_and_writes_the_same(uninterrupted, capture, capsys):
    before = (uninterrupted / "filter.toml").read_text()
    assert main(["tune", str(capture), *TUNE, "-o", str(uninterrupted), "--resume"]) == 0
    summary = json.loads((uninterrupted / "tune.json").read_text())
    assert summary["evaluations_reused"] == summary["evaluations"]
    assert f"{summary['evaluations']} evaluations taken from it, 0 made" in capsys.readouterr().err
    assert (uninterrupted / "filter.toml").read_text() == before


@pytest.mark.parametrize(
    ("change", "said"),
    [
        (("--params", "qq,r_gyro"), "it had --params qq,qw, this run qq,r_gyro"),
        (("--max-evals", "30"), "it had --max-evals 15, this run 30"),
        (("-f", str(REPO / "filters" / "flight.toml")), "flight.toml (their values differ)"),
    ],
    ids=["params", "budget", "filter"],
)
def test_resuming_from_a_log_of_another_run_is_one_line(uninterrupted, capture, capsys, change, said):
    before = (uninterrupted / "evaluations.jsonl").read_bytes()
    assert main(["tune", str(capture), *TUNE, *change, "-o", str(uninterrupted), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    log = uninterrupted / "evaluations.jsonl"
    assert len(err) == 1 and err[0].startswith(f"hil tune: error: {log}: the log is of another tuning: "), err
    assert said in err[0]
    assert (uninterrupted / "evaluations.jsonl").read_bytes() == before and (
        uninterrupted / "tune.json"
    ).is_file()


def test_resuming_over_another_capture_is_one_line(uninterrupted, capture, tmp_path, capsys):
    other = tmp_path / "cut.log"
    other.write_text("".join(capture.read_text().splitlines(keepends=True)[:-500]))  # fewer frames
    assert main(["tune", str(other), *TUNE, "-o", str(uninterrupted), "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert f"its capture {capture} is not {other} (their frames or truth differ)" in err and "\n" not in err


def test_a_folder_holding_a_log_is_resumed_or_forced_and_resume_needs_one(
    uninterrupted, capture, tmp_path, capsys
):
    assert main(["tune", str(capture), *TUNE, "-o", str(uninterrupted)]) == 2
    assert "give --resume to continue it, or --force to start again" in capsys.readouterr().err
    assert main(["tune", str(capture), *TUNE, "-o", str(tmp_path / "none"), "--resume"]) == 2
    assert "none/evaluations.jsonl: no evaluations log to resume from" in capsys.readouterr().err
    assert main(["tune", str(capture), *TUNE, "--resume"]) == 2
    assert "--resume continues the tuning whose folder -o names: give -o DIR" in capsys.readouterr().err
