"""noobc-600.log (tests/data/foreign/, a copy of ../shared/foreign/'s), from an independent
simulator: a bench with the two boards and no flight computer, so no OBC_TIME frames. Mission
time comes from the frames' bus stamps (ICD, Time), the first sensor frame at the mission
start given (default 0)."""

from __future__ import annotations

import dataclasses
import json

import pytest
from helpers import FOREIGN, assert_gyro_and_field_agree, foreign_filter, foreign_truth

from estimator.metrics import CONVERGED_DEG, errors_against_truth
from estimator.rows import ROW, read_rows
from hil.app.replay import replay_capture
from hil.errors import HilError


def _replay(out, cfg):
    said: list[str] = []
    replay_capture(FOREIGN / "noobc-600.log", cfg, out=out, rerun_target=None, on_clock=said.append)
    summary = json.loads((out / "summary.json").read_text())
    return read_rows(out / "estimates.csv"), summary, said


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    return _replay(tmp_path_factory.mktemp("noobc"), foreign_filter("noobc-600"))


def test_the_bus_stamps_give_mission_time_and_the_estimate_is_below_2_deg_by_the_end(replayed):
    rows, _, _ = replayed
    err = errors_against_truth(rows, foreign_truth("noobc-600"))
    last_minute = err.t_s > err.t_s[-1] - 60.0
    assert err.t_s[-1] > 590.0
    assert err.attitude_deg[last_minute].max() < CONVERGED_DEG, err.attitude_deg[last_minute].max()


def test_the_run_says_once_which_clock_it_used(replayed):
    _, summary, said = replayed
    assert summary["bus"]["clock"] == {"source": "bus", "mission_start_s": 0.0, "first_sensor_stamp_s": 0.0}
    assert len(said) == 1 and "bus timestamps" in said[0], said
    assert summary["bus"]["estimator"].get("obc_time_ignored", 0) == 0


def test_the_gyro_and_the_field_agree_throughout(replayed):
    rows, summary, _ = replayed
    assert_gyro_and_field_agree(rows, summary["bus"]["estimator"])


def test_the_mission_start_moves_the_first_sensor_frame(tmp_path, replayed):
    cfg = foreign_filter("noobc-600")
    cfg = dataclasses.replace(cfg, service=dataclasses.replace(cfg.service, mission_start_s=250.0))
    rows, summary, _ = _replay(tmp_path, cfg)
    base_rows = replayed[0]
    assert summary["bus"]["clock"]["mission_start_s"] == 250.0
    # the same frames, each 250 s later in mission time
    assert rows[0, ROW.t_s] == pytest.approx(base_rows[0, ROW.t_s] + 250.0, abs=1e-9)


def test_an_obc_clock_only_filter_waits_for_ever(tmp_path):
    cfg = foreign_filter("noobc-600")
    cfg = dataclasses.replace(cfg, service=dataclasses.replace(cfg.service, clock="obc"))
    with pytest.raises(
        HilError,
        match=r"no estimate at all: every MAG_FIELD reading refused: \d+ readings waiting for a clock",
    ):
        _replay(tmp_path, cfg)  # exit status 2 (docs/cli.md, exit statuses), summary.json written first
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(read_rows(tmp_path / "estimates.csv")) == 0 and "no estimate at all" in summary["error"]
    assert summary["bus"]["clock"] == {"source": "none"}
    assert summary["bus"]["estimator"]["awaiting_clock"] > 10_000


def test_a_filter_that_is_not_these_boards_is_said_to_be(tmp_path):
    """The default flight filter has the study's orbit and boards, not this capture's."""
    from hil.config.filter import load_filter
    from hil.resources import FLIGHT_FILTER

    done = replay_capture(
        FOREIGN / "noobc-600.log", load_filter(FLIGHT_FILTER), out=tmp_path, rerun_target=None
    )
    assert any("never reached TRACKING" in note for note in done.notes), done.notes
    # and the capture's own filter is not
    good = replay_capture(
        FOREIGN / "noobc-600.log", foreign_filter("noobc-600"), out=tmp_path / "g", rerun_target=None
    )
    assert not good.notes, good.notes
