"""A vendor's bus through a profile (tests/data/profiles/vendor.toml): 29-bit identifiers, a
big-endian gyro in deg/s and a little-endian magnetometer in mG in other axes, temperatures in
K and °C in one message, 4-bit counters, no CRC and no mission-time message. Its frames are
packed by cantools' own encoder (tests/profile_reencode.py) from the foreign captures, so the
profile path is checked against an encoder that is not the project's."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import FOREIGN, foreign_filter, foreign_truth
from profile_reencode import icd_to_vendor, strip_obc

from estimator.metrics import convergence_time_s, errors_against_truth
from estimator.rows import Q, ROW, read_rows
from hil.app.bus_profile import profile_for
from hil.app.replay import replay_capture
from hil.physics.quaternion import attitude_error_deg

VENDOR = FOREIGN.parent / "profiles" / "vendor.toml"


def _replay(capture, cfg, out, profile=None):
    replay_capture(capture, cfg, out=out, rerun_target=None, profile=profile_for(profile, cfg))
    return read_rows(out / "estimates.csv")


def _after_convergence_rms_deg(rows, truth) -> tuple[float, float]:
    err = errors_against_truth(rows, truth)
    t_conv = convergence_time_s(err.t_s, err.attitude_deg)
    after = err.t_s > t_conv
    return t_conv, float(np.sqrt(np.mean(err.attitude_deg[after] ** 2)))


@pytest.fixture(scope="module")
def noobc(tmp_path_factory):
    """noobc-600 as the ICD's frames and as the vendor's, both without a mission clock."""
    d = tmp_path_factory.mktemp("vendor")
    strip_obc(FOREIGN / "noobc-600.log", d / "icd.log")
    icd_to_vendor(FOREIGN / "noobc-600.log", d / "vendor.log")
    cfg = foreign_filter("noobc-600")
    return _replay(d / "icd.log", cfg, d / "icd"), _replay(d / "vendor.log", cfg, d / "vendor", VENDOR)


def test_the_vendor_frames_give_the_icd_frames_attitude_within_the_quantisation(noobc):
    icd, vendor = noobc
    assert len(vendor) == len(icd)
    np.testing.assert_allclose(vendor[:, ROW.t_s], icd[:, ROW.t_s], atol=1e-9)  # one clock: the bus stamps
    truth = foreign_truth("noobc-600")
    err = errors_against_truth(icd, truth)
    t_conv = convergence_time_s(err.t_s, err.attitude_deg)
    after = icd[:, ROW.t_s] > t_conv
    between_deg = attitude_error_deg(icd[after][:, Q], vendor[after][:, Q])
    assert np.sqrt(np.mean(between_deg**2)) <= 0.05, np.sqrt(np.mean(between_deg**2))
    assert between_deg.max() > 0.0  # the gyro's steps differ (0.002 deg/s against 2^-14 rad/s)


@pytest.mark.parametrize("name", ["bias-1200", "noobc-600"])
def test_foreign_captures_in_the_vendor_dialect_keep_their_accuracy(tmp_path, name):
    cfg = foreign_filter(name)
    truth = foreign_truth(name)
    _, icd_rms = _after_convergence_rms_deg(_replay(FOREIGN / f"{name}.log", cfg, tmp_path / "icd"), truth)
    icd_to_vendor(FOREIGN / f"{name}.log", tmp_path / "vendor.log")
    t_conv, vendor_rms = _after_convergence_rms_deg(
        _replay(tmp_path / "vendor.log", cfg, tmp_path / "vendor", VENDOR), truth
    )
    assert t_conv < 600.0
    assert vendor_rms <= 1.2 * icd_rms, (vendor_rms, icd_rms)
