"""Scenario files: the seed loads as the study specifies; bad files get one clear line."""

import re
import tomllib

import pytest

from hil.cli import main
from hil.config.scenario import load_scenario
from hil.errors import ScenarioError
from hil.resources import SEED_SCENARIO


def test_seed_scenario_has_the_study_s_orbit_and_noise(seed):
    o = seed.orbit
    assert (o.semi_major_axis_km, o.eccentricity, o.inclination_deg) == (6771.0, 0.004, 51.64)
    assert (o.arg_perigee_deg, o.true_anomaly_deg, o.raan_deg) == (75.14, 115.95, 10.75)
    assert seed.mag.noise_ut == 0.88
    assert seed.gyro.noise_rad_s == 1.85e-3
    assert seed.simulation.duration_s == pytest.approx(seed.orbit.period_s, abs=1.0)


def test_every_value_in_the_seed_file_has_its_source_in_a_comment():
    """A value is documented by a comment on its line, on its section's header, or in a
    comment block above it in the same paragraph (no blank line between)."""
    section_commented = paragraph_commented = False
    for line in SEED_SCENARIO.read_text().splitlines():
        stripped = line.strip()
        if not stripped:
            paragraph_commented = False
        elif re.match(r"\[[a-z_]+\]", stripped):
            section_commented, paragraph_commented = "#" in line, False
        elif stripped.startswith("#"):
            paragraph_commented = True
        elif "=" in line:
            key = line.split("=")[0].strip()
            assert "#" in line or section_commented or paragraph_commented, (
                f"seed.toml: {key} has no comment giving its source"
            )


def _write(tmp_path, text):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return path


def _seed_with(tmp_path, old, new):
    text = SEED_SCENARIO.read_text()
    assert old in text
    return _write(tmp_path, text.replace(old, new, 1))


@pytest.mark.parametrize(
    ("old", "new", "field", "expected"),
    [
        (
            "rate_hz = 10.0             # ICD default\nphase_s = 0.0",
            "rate_hz = 500.0\nphase_s = 0.0",
            "gyro.rate_hz",
            "a number in [1, 200]",
        ),
        ("eccentricity = 0.004", 'eccentricity = "small"', "orbit.eccentricity", "a number in [0, 0.9]"),
        ("offset_ut = [3.2, -1.8, 2.5]", "offset_ut = [3.2, -1.8]", "mag.offset_ut", "shape 3"),
        ("seed = 1", "seed = 1.5", "simulation.seed", "an integer"),
        ('model = "axial"', 'model = "wmm"', "field.model", "one of 'axial', 'tilted', 'igrf'"),
        ("j2 = false", "j2 = 0", "orbit.j2", "true or false"),
        ("noise_ut = 0.88", "noise_ut = 0.88\nnoise_uT = 1", "mag.noise_uT", "unknown field"),
        ("[0.0, 0.0, 0.0067]]", "[0.0, 0.0, 0.5]]", "spacecraft.inertia_kg_m2", "triangle inequality"),
        ("q_orb2b = [0.93969262,", "q_orb2b = [0.5,", "initial.q_orb2b", "unit quaternion"),
    ],
)
def test_a_bad_field_is_named_with_what_was_expected(tmp_path, old, new, field, expected):
    path = _seed_with(tmp_path, old, new)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    message = str(err.value)
    assert message.startswith(f"{path}: {field}: ")
    assert expected in message
    assert "\n" not in message


def test_a_missing_field_and_a_missing_section_are_named(tmp_path):
    data = tomllib.loads(SEED_SCENARIO.read_text())
    with pytest.raises(ScenarioError, match=r"gyro\.noise_rad_s: missing \(expected a number"):
        load_scenario(_seed_with(tmp_path, "noise_rad_s = 1.85e-3", ""))
    text = SEED_SCENARIO.read_text()
    start = text.index("[aero]")
    end = text.index("[initial]")
    assert "aero" in data
    with pytest.raises(ScenarioError, match=r": aero: missing \(expected a table \[aero\]\)"):
        load_scenario(_write(tmp_path, text[:start] + text[end:]))


def test_invalid_toml_names_the_line(tmp_path):
    with pytest.raises(ScenarioError, match=r"bad\.toml: invalid TOML: .*line 2"):
        load_scenario(_write(tmp_path, "[orbit]\nsemi_major_axis_km = = 3\n"))


def test_the_cli_prints_one_line_and_no_traceback(tmp_path, capsys):
    path = _seed_with(tmp_path, "inclination_deg = 51.64", "inclination_deg = 200")
    status = main(["emulate", "--interface", "virtual", "--scenario", str(path), "--duration", "1"])
    err = capsys.readouterr().err.strip()
    assert status == 2
    assert re.fullmatch(
        r"hil emulate: error: .*bad\.toml: orbit\.inclination_deg: expected a number in \[0, 180\], got 200",
        err,
    )
