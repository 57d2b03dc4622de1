"""`hil filter new`: a filter file from a board-calibration file, and filter files that need
only what the filter uses, every problem said at once."""

from __future__ import annotations

import dataclasses
import json

import pytest
from helpers import FOREIGN, foreign_filter, run_hil

from hil.config.filter import filter_from_dict, load_filter
from hil.config.schema import read_toml
from hil.errors import ScenarioError
from hil.resources import DEFAULT_FILTER


def without_rates(cfg):
    return dataclasses.replace(
        cfg, gyro=dataclasses.replace(cfg.gyro, rate_hz=0.0), mag=dataclasses.replace(cfg.mag, rate_hz=0.0)
    )


def test_the_filter_written_for_a_tle_calibration_is_the_one_the_foreign_tests_use(tmp_path):
    out = tmp_path / "sky.toml"
    run = run_hil("filter", "new", FOREIGN / "sky-1200.json", "-o", out, cwd=tmp_path)
    assert run.rc == 0, run.err
    written = load_filter(out)
    assert without_rates(written) == dataclasses.replace(
        without_rates(foreign_filter("sky-1200")), source=written.source
    )
    spec = json.loads((FOREIGN / "sky-1200.json").read_text())
    assert (written.gyro.rate_hz, written.mag.rate_hz) == (
        spec["scenario"]["gyro_hz"],
        spec["scenario"]["mag_hz"],
    )
    assert "igrf_date" in run.err  # a key no filter uses is said, not an error
    assert out.read_text().count("#") > 20  # commented: a line a key, near enough


def test_rates_from_a_capture_are_its_frames_and_agree_with_the_calibration(tmp_path):
    cal = json.loads((FOREIGN / "bias-1200.json").read_text())
    del cal["scenario"]["gyro_hz"], cal["scenario"]["mag_hz"]
    (tmp_path / "cal.json").write_text(json.dumps(cal))
    out = tmp_path / "f.toml"
    run = run_hil(
        "filter", "new", tmp_path / "cal.json", "-o", out, "--from-capture", FOREIGN / "bias-1200.log",
        "--states", "gyro_bias", "--base", DEFAULT_FILTER,
    )  # fmt: skip
    assert run.rc == 0, run.err
    cfg = load_filter(out)
    assert (cfg.gyro.rate_hz, cfg.mag.rate_hz) == (20.0, 5.0)  # the simulator's JSON said 20 and 5
    assert cfg.estimate.augmented == ("gyro_bias",)
    assert cfg.noise == load_filter(DEFAULT_FILTER).noise


def test_every_problem_of_a_calibration_is_said_at_once_and_nothing_is_written(tmp_path):
    cal = json.loads((FOREIGN / "bias-1200.json").read_text())
    cal["A"] = [[1, 0], [0, 1]]
    del cal["x0"]
    cal["scenario"]["sg"] = "small"
    (tmp_path / "cal.json").write_text(json.dumps(cal))
    run = run_hil("filter", "new", tmp_path / "cal.json", "-o", tmp_path / "f.toml")
    assert run.rc == 2
    lines = run.err.strip().splitlines()
    assert [line.split(": ")[3] for line in lines] == ["A", "x0", "sg"], lines
    assert all(line.startswith("hil filter new: error: ") for line in lines)
    assert not (tmp_path / "f.toml").exists()


def test_a_calibration_the_filter_cannot_use_is_refused_before_writing(tmp_path):
    cal = json.loads((FOREIGN / "bias-1200.json").read_text())
    cal["A"] = [[1, 0, 0], [0, 1, 0], [1, 0, 0]]  # singular: the filter needs A⁻¹
    (tmp_path / "cal.json").write_text(json.dumps(cal))
    run = run_hil("filter", "new", tmp_path / "cal.json", "-o", tmp_path / "f.toml")
    assert run.rc == 2
    assert "gyro.misalignment: expected an invertible" in run.err
    assert not (tmp_path / "f.toml").exists()


def test_an_existing_file_or_an_input_is_never_replaced_without_force(tmp_path):
    cal = tmp_path / "cal.json"
    cal.write_bytes((FOREIGN / "noobc-600.json").read_bytes())
    out = tmp_path / "f.toml"
    out.write_text("# mine\n")
    assert run_hil("filter", "new", cal, "-o", out).rc == 2
    assert out.read_text() == "# mine\n"
    assert run_hil("filter", "new", cal, "-o", cal, "--force").rc == 2
    assert cal.read_bytes() == (FOREIGN / "noobc-600.json").read_bytes()
    assert run_hil("filter", "new", cal, "-o", out, "--force").rc == 0
    assert load_filter(out).orbit.semi_major_axis_km == pytest.approx(6921.0)


def test_a_filter_file_says_all_its_problems_at_once(tmp_path):
    data = read_toml(DEFAULT_FILTER)
    data["model"]["scenario"] = str(DEFAULT_FILTER.parent / data["model"]["scenario"])
    data["noise"] = {"q_att_per_s": -1.0}  # out of range, and q_rate_per_s missing
    data["service"] = {**data["service"], "gate_nis": "wide", "colour": "red"}
    with pytest.raises(ScenarioError) as err:
        filter_from_dict(data, "f.toml")
    keys = [line.split(": ")[1] for line in str(err.value).splitlines()]
    assert sorted(keys) == ["noise.q_att_per_s", "noise.q_rate_per_s", "service.colour", "service.gate_nis"]


def test_a_filter_without_drag_needs_no_aero_section(tmp_path):
    cfg = foreign_filter("noobc-600")
    assert cfg.aero is None and not cfg.torques.aerodynamic
    data = {
        f.name: dataclasses.asdict(getattr(cfg, f.name))
        for f in dataclasses.fields(cfg)
        if f.name not in ("source", "aero")
    }
    data["torques"]["aerodynamic"] = True
    with pytest.raises(ScenarioError, match=r"aero: missing \(torques.aerodynamic is on"):
        filter_from_dict(data, "f.toml")
