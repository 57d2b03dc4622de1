"""sky-1200.log (tests/data/foreign/, a copy of ../shared/foreign/'s), from an independent
simulator: the orbit from a TLE by SGP4, the field IGRF-14 to degree 13 in the Earth-fixed frame
turned by GMST from the UTC epoch (its JSON gives the TLE and the epoch). The filter built from
them alone (helpers.foreign_filter) must follow it; with the field the IGRF's dipole part, it
cannot do as well (the README: 1.1° mean, 3.0° max between the two along this orbit)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import FOREIGN, assert_gyro_and_field_agree, foreign_filter, foreign_truth

from estimator.metrics import CONVERGED_DEG, errors_against_truth
from estimator.rows import read_rows
from hil.app.replay import replay_capture

CONVERGED_BY_S = 600.0  # the bound for real-sky captures: below 2° within 600 s and to the end


def replay(out, cfg):
    """The estimate rows and the estimator's counts."""
    done = replay_capture(FOREIGN / "sky-1200.log", cfg, out=out, rerun_target=None)
    return read_rows(out / "estimates.csv"), done.summary["bus"]["estimator"]


def errors(replayed):
    return errors_against_truth(replayed[0], foreign_truth("sky-1200"))


@pytest.fixture(scope="module")
def igrf(tmp_path_factory):
    return replay(tmp_path_factory.mktemp("sky-igrf"), foreign_filter("sky-1200"))


@pytest.fixture(scope="module")
def dipole(tmp_path_factory):
    """The same filter with the IGRF's tilted dipole at the epoch (the capture's JSON gives it)."""
    g10, g11, h11 = json.loads((FOREIGN / "sky-1200.json").read_text())["dipole_g10_g11_h11_nT"]
    field = {"model": "tilted", "g10_nt": g10, "g11_nt": g11, "h11_nt": h11}
    return replay(tmp_path_factory.mktemp("sky-dipole"), foreign_filter("sky-1200", field=field))


def test_the_igrf_filter_is_below_2_deg_within_600_s_and_to_the_end(igrf):
    err = errors(igrf)
    after = err.t_s >= CONVERGED_BY_S
    assert err.t_s[-1] > 1190.0
    assert err.attitude_deg[after].max() < CONVERGED_DEG, err.attitude_deg[after].max()


def test_the_igrf_filter_is_at_most_half_the_dipole_filter_s_error_after_convergence(igrf, dipole):
    rms = [
        float(np.sqrt(np.mean(e.attitude_deg[e.t_s >= CONVERGED_BY_S] ** 2)))
        for e in map(errors, (igrf, dipole))
    ]
    assert rms[0] <= 0.5 and rms[0] <= 0.5 * rms[1], rms


def test_the_gyro_and_the_field_agree_throughout_with_either_field_model(igrf, dipole):
    """The field's own turn the check allows for is the filter model's: the dipole's (up to 3°
    off the IGRF's direction along this orbit) turns near enough the same over an interval."""
    assert_gyro_and_field_agree(*igrf)
    assert_gyro_and_field_agree(*dipole)
