"""Issue 27, item 11: the small lies and slips of the argument and file checks. An open lower
bound was shown closed ("in [0, …], got 0.0" where 0 is refused); ``emulate --speed 0`` and
``--speed inf`` ran as ``max`` while 1e307 was refused; a ``[[faults]]`` window that ends
before it starts was taken (and injected nothing); ``--rerun save:PATH`` made the missing
folders of a typo'd PATH."""

from __future__ import annotations

import re

import pytest
from helpers import REPO, run_hil

from estimator.rerun_log import RerunLog
from hil.config.filter import load_filter
from hil.config.scenario import load_scenario
from hil.errors import HilError, ScenarioError

SEED = (REPO / "scenarios" / "seed.toml").read_text(encoding="utf-8")
FILTER = (REPO / "filters" / "seed.toml").read_text(encoding="utf-8")
CAPTURE = "(1.000000) vcan0 010#0000000000000000\n(2.000000) vcan0 010#0000000000000001\n"


def _scenario(tmp_path, old, new, extra=""):
    assert re.search(old, SEED, re.M), old
    path = tmp_path / "s.toml"
    path.write_text(re.sub(old, new, SEED, count=1, flags=re.M) + extra, encoding="utf-8")
    return path


# ----------------------------------------------------------------------------- open bounds


def test_an_open_lower_bound_is_shown_open(tmp_path):
    path = _scenario(tmp_path, r"^duration_s *=.*$", "duration_s = 0.0")
    with pytest.raises(
        ScenarioError, match=r"simulation\.duration_s: expected a number in \(0, [^]]+\], got 0\.0"
    ):
        load_scenario(path)
    run = run_hil("emulate", "-i", "virtual", "-s", path, cwd=tmp_path, timeout_s=60)
    assert "in (0, " in run.one_line_error("emulate", "simulation.duration_s")


def test_a_filter_field_that_refuses_0_says_so(tmp_path):
    text = FILTER.replace('"../scenarios/seed.toml"', f'"{REPO / "scenarios" / "seed.toml"}"')
    path = tmp_path / "f.toml"
    path.write_text(text.replace("sigma_rate_rad_s = 0.005", "sigma_rate_rad_s = 0.0"), encoding="utf-8")
    with pytest.raises(
        ScenarioError, match=r"init\.sigma_rate_rad_s: expected a number in \(0, 10\], got 0\.0"
    ):
        load_filter(path)


def test_a_closed_lower_bound_stays_closed(tmp_path):
    path = _scenario(tmp_path, r"^eccentricity *=.*$", "eccentricity = -0.1")
    with pytest.raises(
        ScenarioError, match=r"orbit\.eccentricity: expected a number in \[0, 0\.9\], got -0\.1"
    ):
        load_scenario(path)


# ----------------------------------------------------------------------------- --speed


@pytest.mark.parametrize("speed", ["0", "inf", "INF", "-inf", "1e307", "nan", "0.0"])
def test_emulate_refuses_a_speed_outside_its_range_0_and_inf_included(tmp_path, speed):
    run = run_hil("emulate", "-i", "virtual", "-d", "1", f"--speed={speed}", cwd=tmp_path, timeout_s=60)
    line = run.one_line_error("emulate", "argument --speed: ")
    assert "[0.001, 1000000] times real time, or 'max'" in line and repr(speed) in line


def test_emulate_speed_max_still_runs_as_fast_as_possible(tmp_path, monkeypatch):
    monkeypatch.setenv("HIL_NO_JIT", "1")  # a second of mission time: interpreted is quick
    run = run_hil("emulate", "-i", "virtual", "-d", "1", "--speed", "max", cwd=tmp_path, timeout_s=120)
    assert run.rc == 0 and "Traceback" not in run.err, run


# ----------------------------------------------------------------------------- [[faults]] windows

FAULT = '\n[[faults]]\nkind = "spike"\nsensor = "gyro"\nstart_s = {start}\nend_s = {end}\nmagnitude = 0.5\n'


@pytest.mark.parametrize(("start", "end"), [(600.0, 300.0), (600.0, 600.0)])
def test_a_faults_window_that_ends_before_it_starts_is_refused_naming_the_key(tmp_path, start, end):
    extra = FAULT.format(start=0.0, end=10.0) + FAULT.format(start=start, end=end)
    path = _scenario(tmp_path, r"^duration_s *=.*$", "duration_s = 5.0", extra)
    with pytest.raises(ScenarioError) as raised:
        load_scenario(path)
    assert (
        str(raised.value) == f"{path}: faults[1].end_s: expected more than start_s ({start:g}), got {end:g}"
    )
    run = run_hil("emulate", "-i", "virtual", "-s", path, cwd=tmp_path, timeout_s=60)
    run.one_line_error("emulate", "faults[1].end_s: expected more than start_s")


def test_a_faults_window_in_order_is_taken(tmp_path):
    path = _scenario(tmp_path, r"^duration_s *=.*$", "duration_s = 5.0", FAULT.format(start=1.0, end=2.0))
    (fault,) = load_scenario(path).faults
    assert (fault.start_s, fault.end_s) == (1.0, 2.0)


def test_a_fault_option_that_ends_before_it_starts_is_refused(tmp_path):
    run = run_hil(
        "emulate",
        "-i",
        "virtual",
        "-d",
        "5",
        "--fault",
        "spike:start_s=5,end_s=2",
        cwd=tmp_path,
        timeout_s=60,
    )
    line = run.one_line_error("emulate", "--fault spike:start_s=5,end_s=2")
    assert line.endswith("fault.end_s: expected more than start_s (5), got 2")


# ----------------------------------------------------------------------------- --rerun save: folders


@pytest.mark.parametrize("command", ["replay", "estimate"])
def test_rerun_save_into_a_missing_folder_is_refused_and_nothing_made(tmp_path, command):
    (tmp_path / "c.log").write_text(CAPTURE)
    args = ("replay", "c.log") if command == "replay" else ("estimate", "-i", "virtual", "-d", "1")
    run = run_hil(*args, "--rerun", "save:typo/deep/run.rrd", cwd=tmp_path, timeout_s=60)
    line = run.one_line_error(command, "argument --rerun: typo/deep/run.rrd: no folder typo/deep")
    assert "never made" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.log"]  # no folder, no run folder


def test_rerun_save_under_a_file_is_refused(tmp_path):
    (tmp_path / "c.log").write_text(CAPTURE)
    run = run_hil("replay", "c.log", "--rerun", "save:c.log/run.rrd", cwd=tmp_path, timeout_s=60)
    run.one_line_error("replay", "c.log/run.rrd: c.log is not a folder")
    assert (tmp_path / "c.log").read_text() == CAPTURE


def test_rerun_save_with_no_path_is_refused(tmp_path):
    run = run_hil("replay", "c.log", "--rerun", "save:", cwd=tmp_path, timeout_s=60)
    run.one_line_error("replay", "expected save:PATH")


def test_a_rerun_log_opened_into_a_missing_folder_makes_none(tmp_path):
    with pytest.raises(HilError, match="no folder"):
        RerunLog(f"save:{tmp_path / 'typo' / 'run.rrd'}")
    assert not (tmp_path / "typo").exists()
