"""Item 9 of issue 27 end to end: valid MAG_FIELD frames of 40-95 µT turning at 100 deg/s while
the gyro reads about zero. Each frame passes every check on its own (CRC, SEQ, range); only the
gyro against the field (estimator.consistency) shows they cannot both be true. `hil replay`
with its default filter must say so: never TRACKING once the check has acted, every estimate
flagged MEAS_IMPLAUSIBLE, and a verdict that is not HEALTHY, naming the disagreement."""

from __future__ import annotations

import json

import numpy as np
from helpers import emulate_to_capture, run_hil
from profile_reencode import MAG_FIELD, rewrite_readings, turning_field

from estimator.rows import ROW, read_rows
from hil.config.scenario import with_overrides
from hil.icd.records import Flags, Mode

DURATION_S = 240.0
ACTS_BY_S = 60.0  # the check's first six intervals of 10 s (tests/hil/app/test_gyro_field.py)


def test_a_field_turning_at_100_deg_s_under_a_still_gyro_never_tracks(seed, codec, tmp_path):
    sc = with_overrides(
        seed, simulation={"duration_s": DURATION_S}, initial={"omega_b_rad_s": (0.0, 0.0, 0.0)}
    )
    _, still, _ = emulate_to_capture(sc, codec, tmp_path, "still")
    turning = tmp_path / "turning.log"
    assert rewrite_readings(still, turning, MAG_FIELD, turning_field) > 0.9 * 10 * DURATION_S
    done = run_hil("replay", turning, "-o", tmp_path / "o", "--rerun", "none", timeout_s=300)
    assert done.rc in (0, 1), done.err  # SUSPECT (a run this short) or FAILED, not a refusal
    assert "Traceback" not in done.err
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["verdict"]["verdict"] != "HEALTHY", summary["verdict"]
    assert any("gyro" in r and "field" in r for r in summary["verdict"]["reasons"]), summary["verdict"]
    rows = read_rows(tmp_path / "o" / "estimates.csv")
    after = rows[:, ROW.t_s] > ACTS_BY_S
    assert after.sum() > 0.5 * 20 * (DURATION_S - ACTS_BY_S)  # it estimates all along, flagged
    assert not np.any(rows[after, ROW.mode] == Mode.TRACKING)
    assert np.all(rows[after, ROW.flags].astype(int) & Flags.MEAS_IMPLAUSIBLE)
