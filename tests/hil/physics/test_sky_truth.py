"""The emulator's truth and the filter's model on the real sky (scenarios/leo-igrf.toml: a TLE
by SGP4, the IGRF-14 at a UTC epoch), each against an independent implementation: the
``sgp4`` package for the orbit, ``ppigrf`` for the field, with MODEL.md's frames (ORB from
r, v) and GMST (IAU-82) turning TEME into the Earth-fixed frame."""

from __future__ import annotations

import dataclasses
from datetime import timedelta

import numpy as np
import ppigrf
import pytest

from estimator.layout import ENV
from estimator.model import FilterModel
from hil.config.filter import load_filter
from hil.config.scenario import load_scenario
from hil.physics.dynamics import TRUTH_STATE
from hil.physics.epoch import gmst_rad, parse_epoch_utc
from hil.physics.orbit import dcm_eci2orb
from hil.physics.tle import parse_tle, propagate_teme
from hil.physics.truth import TruthPropagator
from hil.resources import FLIGHT_FILTER, LEO_IGRF_SCENARIO

LEO_IGRF = LEO_IGRF_SCENARIO


def ppigrf_teme_t(r_teme_m: np.ndarray, epoch, t_s: float) -> np.ndarray:
    """ppigrf's IGRF (geocentric) at a TEME position and mission time, back in TEME (T)."""
    theta = float(gmst_rad(epoch, t_s))
    c, s = np.cos(theta), np.sin(theta)
    x, y, z = c * r_teme_m[0] + s * r_teme_m[1], -s * r_teme_m[0] + c * r_teme_m[1], r_teme_m[2]
    r = np.sqrt(x * x + y * y + z * z)
    colat, lon = np.degrees(np.arccos(z / r)), np.degrees(np.arctan2(y, x))
    when = (epoch + timedelta(seconds=t_s)).replace(tzinfo=None)
    b_r, b_t, b_p = (float(np.ravel(b)[0]) for b in ppigrf.igrf_gc(r / 1e3, colat, lon, when))
    ct, st, cp, sp = (
        np.cos(np.radians(colat)),
        np.sin(np.radians(colat)),
        np.cos(np.radians(lon)),
        np.sin(np.radians(lon)),
    )
    b_ecef = (
        b_r * np.array([st * cp, st * sp, ct])
        + b_t * np.array([ct * cp, ct * sp, -st])
        + b_p * np.array([-sp, cp, 0.0])
    )
    return np.array([c * b_ecef[0] - s * b_ecef[1], s * b_ecef[0] + c * b_ecef[1], b_ecef[2]]) * 1e-9


@pytest.fixture(scope="module")
def sky():
    sc = load_scenario(LEO_IGRF)
    return sc, parse_tle(*sc.orbit.tle), parse_epoch_utc(sc.simulation.epoch_utc)


def test_the_filter_s_orbit_is_sgp4_s_to_a_metre_at_random_times_over_a_day(sky):
    _, sat, epoch = sky
    model = FilterModel.from_config(load_filter(FLIGHT_FILTER, scenario=LEO_IGRF))
    times = np.random.default_rng(17).uniform(0.0, 86400.0, 300)
    r_sgp4, v_sgp4 = propagate_teme(sat, epoch, times)
    env = np.array([model.environment(t) for t in times])
    dr = np.linalg.norm(env[:, ENV.r_eci_m : ENV.r_eci_m + 3] - r_sgp4, axis=1)
    dv = np.linalg.norm(env[:, ENV.v_eci_m_s : ENV.v_eci_m_s + 3] - v_sgp4, axis=1)
    assert dr.max() < 1.0 and dv.max() < 0.05, (dr.max(), dv.max())


def test_the_filter_s_field_is_ppigrf_s_in_the_orbital_frame(sky):
    _, sat, epoch = sky
    model = FilterModel.from_config(load_filter(FLIGHT_FILTER, scenario=LEO_IGRF))
    for t in np.random.default_rng(18).uniform(0.0, 6000.0, 20):
        r, v = propagate_teme(sat, epoch, t)
        want_ut = dcm_eci2orb(r, v) @ ppigrf_teme_t(r, epoch, t) * 1e6
        got_ut = model.field_orb_ut(t)
        # ppigrf interpolates its dates in seconds, the IGRF in decimal years: ≤ 0.3 nT apart
        assert np.abs(got_ut - want_ut).max() < 1e-3, (t, got_ut, want_ut)  # 1 nT


def test_the_truth_s_orbit_is_sgp4_s_and_its_field_ppigrf_s(sky):
    sc, sat, epoch = sky
    times = np.sort(np.random.default_rng(19).uniform(0.0, 3000.0, 40))
    states, b_eci, b_body = TruthPropagator(sc).advance_through(times)
    s = TRUTH_STATE
    r_sgp4, v_sgp4 = propagate_teme(sat, epoch, times)
    assert np.linalg.norm(states[:, s.r_eci_m : s.r_eci_m + 3] - r_sgp4, axis=1).max() < 1.0
    assert np.linalg.norm(states[:, s.v_eci_m_s : s.v_eci_m_s + 3] - v_sgp4, axis=1).max() < 0.05
    for k in range(0, len(times), 8):
        want = ppigrf_teme_t(states[k, s.r_eci_m : s.r_eci_m + 3], epoch, times[k])
        assert np.abs(b_eci[k] - want).max() < 1e-9, (times[k], b_eci[k], want)  # 1 nT (ppigrf: dates)
    # the body field has the ECI field's magnitude (a rotation of it)
    np.testing.assert_allclose(np.linalg.norm(b_body, axis=1), np.linalg.norm(b_eci, axis=1), rtol=1e-12)


def test_a_filter_s_own_epoch_maps_mission_time_onto_the_sky(sky):
    """A flight computer whose OBC_TIME counts from an epoch 1,000 s after the scenario's: at
    its mission time t the filter's orbit and field are the scenario's at t + 1,000 s."""
    _, _, epoch = sky
    own = (epoch + timedelta(seconds=1000.0)).isoformat().replace("+00:00", "Z")
    base = load_filter(FLIGHT_FILTER, scenario=LEO_IGRF)
    shifted = FilterModel.from_config(
        dataclasses.replace(base, model=dataclasses.replace(base.model, epoch_utc=own))
    )
    model = FilterModel.from_config(base)
    # the same instants, interpolated between other nodes of the 30 s tables (cm, cm/s apart)
    for t in (0.0, 250.0, 4000.0):
        a, b = shifted.environment(t), model.environment(t + 1000.0)
        for part, tol in (("r_eci_m", 0.1), ("v_eci_m_s", 0.05), ("b_orb_ut", 1e-4), ("omega_orb", 1e-8)):
            at = getattr(ENV, part)
            np.testing.assert_allclose(a[at : at + 3], b[at : at + 3], rtol=0, atol=tol, err_msg=part)
    # and not the same as without the shift (so the check can fail)
    assert abs(shifted.field_orb_ut(0.0) - model.field_orb_ut(0.0)).max() > 1.0
