"""The real sky's fields in scenario files (epoch_utc, orbit.tle, field igrf): each mistake one
line naming the file and the field; a TLE the run cannot use refused before the run starts."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from estimator.model import FilterModel
from estimator.tune_output import toml_sections
from hil.config.filter import load_filter
from hil.config.scenario import scenario_from_dict
from hil.errors import ScenarioError
from hil.resources import FLIGHT_FILTER, LEO_IGRF_SCENARIO

TEXT = LEO_IGRF_SCENARIO.read_text()
EPOCH = 'epoch_utc = "2026-03-20T12:00:00Z"'


def load(text: str):
    return scenario_from_dict(tomllib.loads(text), "x.toml")


@pytest.mark.parametrize(
    ("old", "new", "said"),
    [
        ("9992", "9993", "x.toml: orbit.tle: TLE line 1's checksum is 3"),
        (EPOCH, "", "x.toml: orbit.tle needs simulation.epoch_utc"),
        (
            EPOCH,
            'epoch_utc = "2026-03-20 12:00"',
            "x.toml: simulation.epoch_utc: epoch_utc '2026-03-20 12:00' has no time zone",
        ),
        (
            EPOCH,
            'epoch_utc = "1899-12-31T00:00:00Z"',
            "the IGRF-14 covers 1900–2030 (and a few years on its secular variation), not 1899",
        ),
        (
            "tle = [",
            "eccentricity = 0.001\ntle = [",
            "x.toml: orbit.eccentricity: give orbit.tle or the Kepler elements, not both",
        ),
        (
            'model = "igrf"',
            'model = "igrf"\ngmst0_deg = 10.0',
            "x.toml: field.gmst0_deg: not with simulation.epoch_utc",
        ),
        ("degree = 13", "degree = 0", "x.toml: field.degree: expected an integer in [1, 13], got 0"),
    ],
)
def test_a_mistake_in_the_sky_is_one_line_naming_the_field(old, new, said):
    assert old in TEXT
    with pytest.raises(ScenarioError) as err:
        load(TEXT.replace(old, new, 1))
    assert said in str(err.value) and "\n" not in str(err.value)


# An ISS-like TLE (high drag): SGP4 says it has decayed about 1,209 days after 2026-03-20.
ISS = [
    "1 25544U 98067A   26079.50000000  .00016717  00000-0  30270-3 0  9996",
    "2 25544  51.6416 247.4627 0006703 130.5360 325.0288 15.49812345 40005",
]


def iss_at(epoch: str) -> dict:
    doc = tomllib.loads(TEXT.replace(EPOCH, f'epoch_utc = "{epoch}"'))
    doc["orbit"]["tle"] = ISS
    return doc


def test_a_tle_sgp4_cannot_propagate_to_the_epoch_is_refused_in_one_line():
    with pytest.raises(
        ScenarioError, match=r"^x.toml: orbit.tle: SGP4 fails at mission time 0.000 s \(error \d"
    ):
        scenario_from_dict(iss_at("2033-03-20T12:00:00Z"), "x.toml")


def test_the_filter_s_table_ends_where_sgp4_fails_instead_of_refusing_the_filter(tmp_path):
    """Days before that decay the scenario is good, but the filter's 7-day table would cross
    it: the table stops before, and the filter is still built."""
    path = tmp_path / "iss.toml"
    path.write_text("\n".join(toml_sections(iss_at("2029-07-07T12:00:00Z"))) + "\n")
    model = FilterModel.from_config(load_filter(FLIGHT_FILTER, scenario=path))
    full = FilterModel.from_config(load_filter(FLIGHT_FILTER, scenario=LEO_IGRF_SCENARIO))
    assert 2 < len(model.orbit_table) < len(full.orbit_table)
    assert np.isfinite(model.environment(3600.0)).all()


def test_an_unquoted_toml_datetime_is_asked_for_as_a_string():
    with pytest.raises(
        ScenarioError, match=r"^x.toml: simulation.epoch_utc: expected a string, got datetime"
    ):
        load(TEXT.replace(EPOCH, "epoch_utc = 2026-03-20T12:00:00Z"))
