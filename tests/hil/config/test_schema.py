"""The TOML loader under hostile files: every number and array bounded, with the bound's reason
beside its field; a value no float holds, a nesting deeper than the parser's recursion and a
non-string model.scenario are one line each, never a traceback."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import REPO, run_hil

from hil.config.filter import load_filter
from hil.config.scenario import load_scenario
from hil.errors import ScenarioError
from hil.resources import SEED_SCENARIO

SEED_FILTER = REPO / "filters" / "seed.toml"


def _replaced(source: Path, tmp_path: Path, old: str, new: str) -> Path:
    text = source.read_text()
    assert old in text, old
    path = tmp_path / f"bad-{source.name}"
    path.write_text(text.replace(old, new, 1))
    return path


# (the seed scenario's text, the absurd one, the field named). Before, each loaded: an ω of
# 1e300, an inertia of 1e-300 or a centre of pressure 1e300 m off made a NaN truth with exit
# status 0; an integer of 400 digits was an OverflowError traceback.
SCENARIO_CASES = [
    ("duration_s = 5545.0", "duration_s = 1e300", "simulation.duration_s"),
    ("duration_s = 5545.0", "duration_s = " + "9" * 400, "simulation.duration_s"),
    ("seed = 1 ", "seed = " + "9" * 400 + " ", "simulation.seed"),
    ("omega_b_rad_s = [0.010,", "omega_b_rad_s = [1e300,", "initial.omega_b_rad_s"),
    ("omega_b_rad_s = [0.010,", f"omega_b_rad_s = [{'9' * 400},", "initial.omega_b_rad_s"),
    ("cop_offset_b_m = [0.002,", "cop_offset_b_m = [1e300,", "aero.cop_offset_b_m"),
    ("[[0.0419, 0.0, 0.0],", "[[1e300, 0.0, 0.0],", "spacecraft.inertia_kg_m2"),
    (
        "inertia_kg_m2 = [[0.0419, 0.0, 0.0],\n                 [0.0, 0.0411, 0.0],\n                 [0.0, 0.0, 0.0067]]",
        "inertia_kg_m2 = [[1e-300, 0.0, 0.0], [0.0, 1e-300, 0.0], [0.0, 0.0, 1e-300]]",
        "spacecraft.inertia_kg_m2",
    ),
    ("offset_ut = [3.2, -1.8, 2.5]", "offset_ut = [1e300, -1.8, 2.5]", "mag.offset_ut"),
    ("period_s = 0.0 ", "period_s = 1e-300 ", "thermal.period_s"),
    ("[thermal]", "[residuals]\ngyro_bias_rad_s = [1e300, 0, 0]\n\n[thermal]", "residuals.gyro_bias_rad_s"),
    ("range_rad_s = 2.0 ", "range_rad_s = 1e300 ", "gyro.range_rad_s"),
    ("range_ut = 163.84 ", "range_ut = 1e300 ", "mag.range_ut"),
]


@pytest.mark.parametrize(("old", "new", "field"), SCENARIO_CASES, ids=[c[1][:40] for c in SCENARIO_CASES])
def test_an_absurd_magnitude_in_a_scenario_is_refused_naming_the_field(tmp_path, old, new, field):
    path = _replaced(SEED_SCENARIO, tmp_path, old, new)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    message = str(exc.value)
    assert message.startswith(f"{path}: {field}: expected ") and "\n" not in message and len(message) < 400


FILTER_CASES = [
    ("gate_nis = 16.27", "gate_nis = 1e300", "service.gate_nis"),
    ("track_sigma_deg = 1.0", "track_sigma_deg = 1e300", "service.track_sigma_deg"),
    ("max_gap_s = 60.0", "max_gap_s = 1e300", "service.max_gap_s"),
    ("reset_after_gated = 20", "reset_after_gated = 10000000000000000000000", "service.reset_after_gated"),
    ("stuck_after = 20", "stuck_after = 10000000000000000000", "service.stuck_after"),
    ("select_by_s = 900.0", "select_by_s = 1e300", "init.select_by_s"),
    ("prune_margin = 100.0", "prune_margin = 1e300", "init.prune_margin"),
    ("[init]", "[gyro]\nalpha_coeffs_rad_s = [[1e300, 0, 0]]\n\n[init]", "gyro.alpha_coeffs_rad_s"),
]


@pytest.mark.parametrize(("old", "new", "field"), FILTER_CASES, ids=[c[1][:40] for c in FILTER_CASES])
def test_an_absurd_magnitude_in_a_filter_file_is_refused_naming_the_field(tmp_path, old, new, field):
    path = _replaced(SEED_FILTER, tmp_path, old, new)
    path.write_text(path.read_text().replace("../scenarios/seed.toml", str(SEED_SCENARIO)))
    with pytest.raises(ScenarioError) as exc:
        load_filter(path)
    assert str(exc.value).startswith(f"{path}: {field}: expected "), exc.value


def test_an_array_of_thousands_of_rows_is_refused_in_a_line_of_its_own_length(tmp_path):
    rows = ", ".join(["[0.0, 0.0, 0.0]"] * 10_000)
    path = _replaced(SEED_FILTER, tmp_path, "[init]", f"[gyro]\nalpha_coeffs_rad_s = [{rows}]\n\n[init]")
    path.write_text(path.read_text().replace("../scenarios/seed.toml", str(SEED_SCENARIO)))
    with pytest.raises(ScenarioError, match=r"gyro\.alpha_coeffs_rad_s: expected a list of 1 to 16") as exc:
        load_filter(path)
    assert len(str(exc.value)) < 400


@pytest.mark.parametrize(
    "nested", ["a = " + "[" * 3000 + "]" * 3000, "a = " + "{b = " * 3000 + "1" + "}" * 3000]
)
def test_toml_nested_deeper_than_the_parser_recurses_is_one_line(tmp_path, nested):
    """Before: tomllib's RecursionError, a traceback of 3,002 lines."""
    path = tmp_path / "deep.toml"
    path.write_text(nested + "\n")
    run = run_hil("emulate", "-i", "virtual", "-d", "5", "-s", path, timeout_s=60)
    assert "nested too deeply" in run.one_line_error("emulate", path)


@pytest.mark.parametrize("value", ["42", "[1]", "{a = 1}"])
def test_a_model_scenario_that_is_not_a_path_is_one_line(tmp_path, value):
    """Before: ``scenario = 42`` was a TypeError traceback."""
    path = _replaced(SEED_FILTER, tmp_path, 'scenario = "../scenarios/seed.toml"', f"scenario = {value}")
    run = run_hil("replay", "x.log", "-f", path, cwd=tmp_path, timeout_s=60)
    assert "model.scenario: expected a scenario file's path" in run.one_line_error("replay", path)


def test_a_missing_model_scenario_names_both_files(tmp_path):
    path = _replaced(SEED_FILTER, tmp_path, "../scenarios/seed.toml", "no-such.toml")
    with pytest.raises(ScenarioError) as exc:
        load_filter(path)
    assert str(exc.value).startswith(f"{path}: model.scenario: {tmp_path / 'no-such.toml'}: cannot read")
