"""``hil demo -s scenarios/leo-igrf.toml -f filters/flight.toml``: a 3U in a sun-synchronous
orbit from a TLE, the IGRF-14 to degree 13, boards with calibration residuals, from a cold
start: the flight filter, whose field comes from its scenario, is below 2° within 600 s and
stays there; the same filter given the IGRF's tilted dipole instead does not get there."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from estimator.metrics import CONVERGED_DEG, convergence_time_s, errors_against_truth
from hil.app.field_budget import field_models
from hil.app.pipeline import run_in_process
from hil.config.filter import load_filter
from hil.config.scenario import load_scenario, with_overrides
from hil.resources import FLIGHT_FILTER, LEO_IGRF_SCENARIO

DURATION_S = 1500.0


@pytest.fixture(scope="module")
def sky():
    sc = with_overrides(load_scenario(LEO_IGRF_SCENARIO), simulation={"duration_s": DURATION_S})
    return sc, load_filter(FLIGHT_FILTER, scenario=LEO_IGRF_SCENARIO)


def errors(sc, cfg, folder):
    result = run_in_process(sc, cfg, folder, rerun_target=None)
    return errors_against_truth(result.rows, result.truth)


def test_the_flight_filter_on_the_igrf_scenario_runs_igrf_and_converges_within_600_s(sky, tmp_path):
    sc, cfg = sky
    assert cfg.field.model == "igrf" and cfg.field.degree == 13 and cfg.orbit.tle == sc.orbit.tle
    err = errors(sc, cfg, tmp_path)
    assert convergence_time_s(err.t_s, err.attitude_deg) < 600.0
    assert err.attitude_deg[err.t_s > 600.0].max() < CONVERGED_DEG


def test_the_tilted_dipole_filter_is_several_times_worse_on_the_same_sky(sky, tmp_path):
    sc, cfg = sky
    dipole = dataclasses.replace(cfg, field=field_models(sc)["tilted dipole"])
    err_igrf = errors(sc, cfg, tmp_path / "igrf")
    err_dipole = errors(sc, dipole, tmp_path / "dipole")

    def rms_after(e):
        return float(np.sqrt(np.mean(e.attitude_deg[e.t_s > 600.0] ** 2)))

    assert rms_after(err_igrf) <= 0.5 and rms_after(err_igrf) <= 0.5 * rms_after(err_dipole), (
        rms_after(err_igrf),
        rms_after(err_dipole),
    )
