"""The gyro against the field (estimator.consistency; docs/reliability.md, defences). Captures of
the seed scenario at body rates of 1.7 and 2.9 deg/s, their frames rewritten as a board (or a
table reading it) gone wrong would send them, valid frames with SEQ and CRC right
(tests/profile_reencode.py), each replayed from a cold start: a gyro table in deg/s read as
rad/s, two gyro axes swapped, and a field of 40-95 µT turning at 100 deg/s while the gyro reads
about zero (issue 27's frames). Each is caught within the first intervals: from then on every
estimate is DEGRADED (never TRACKING) with MEAS_IMPLAUSIBLE. The same captures unchanged never
disagree and reach TRACKING; with the check off the broken ones reach TRACKING too."""

from __future__ import annotations

import dataclasses
import math

import can
import pytest
from profile_reencode import GYRO_RATE, MAG_FIELD, rewrite_readings, turning_field

from estimator.rows import ROW, read_rows
from hil.app.replay import replay_capture
from hil.config.filter import FilterConfig, load_filter
from hil.config.scenario import with_overrides
from hil.icd.profile import icd_codec
from hil.icd.records import Flags, Mode
from hil.resources import FLIGHT_FILTER
from sim_bus.emulator import Emulator

DURATION_S = 300.0
RATES = {"1.7 deg/s": (0.03, 0.0, 0.0), "2.9 deg/s": (0.035, -0.03, 0.015)}  # rad/s, body axes
ACTS_BY_S = 60.0  # the check's first six intervals of 10 s: it needs 2 of 4 in disagreement
FILTERS = {"seed": load_filter, "flight": lambda: load_filter(FLIGHT_FILTER)}


def write_capture(sc, path):
    with can.Logger(path) as log:
        for _, frames in Emulator(sc, icd_codec()).frames(sc.simulation.duration_s):
            for msg in frames:
                log.on_message_received(msg)
    return path


@pytest.fixture(scope="module")
def captures(seed, tmp_path_factory):
    """The unchanged captures at each rate, and at rest (the gyro reads about zero)."""
    folder = tmp_path_factory.mktemp("gyro-field")
    out = {}
    for name, omega in {**RATES, "rest": (0.0, 0.0, 0.0)}.items():
        sc = with_overrides(seed, simulation={"duration_s": DURATION_S}, initial={"omega_b_rad_s": omega})
        out[name] = write_capture(sc, folder / f"{name.split()[0]}.log")
    return out


def rewritten(captures, name, frame_id, reading, tag):
    src = captures[name]
    dst = src.with_name(f"{src.stem}-{tag}.log")
    if not dst.exists():
        assert rewrite_readings(src, dst, frame_id, reading) > 0.9 * 10 * DURATION_S
    return dst


def replay(capture, cfg: FilterConfig, tmp_path):
    done = replay_capture(capture, cfg, out=tmp_path / "out", rerun_target=None)
    return read_rows(tmp_path / "out" / "estimates.csv"), done.summary["bus"]["estimator"], done.notes


def without_the_check(cfg: FilterConfig) -> FilterConfig:
    return dataclasses.replace(cfg, service=dataclasses.replace(cfg.service, gyro_field_interval_s=0.0))


def assert_caught(rows, counts):
    t, mode, flags = rows[:, ROW.t_s], rows[:, ROW.mode].astype(int), rows[:, ROW.flags].astype(int)
    after = t > ACTS_BY_S
    assert after.sum() > 0.5 * 20 * (DURATION_S - ACTS_BY_S)  # estimates all along
    assert counts["gyro_field_disagreements"] >= 10, counts
    assert not (mode[after] == Mode.TRACKING).any(), t[after][mode[after] == Mode.TRACKING][:5]
    assert (mode[after] == Mode.DEGRADED).all()
    assert (flags[after] & Flags.MEAS_IMPLAUSIBLE).all()


@pytest.mark.parametrize("name", RATES)
def test_a_working_gyro_agrees_with_the_field_at_these_rates(captures, name, tmp_path):
    rows, counts, notes = replay(captures[name], load_filter(), tmp_path)
    assert counts.get("gyro_field_disagreements", 0) == 0, counts
    assert (rows[:, ROW.mode] == Mode.TRACKING).mean() > 0.5
    assert not (rows[:, ROW.flags].astype(int) & Flags.MEAS_IMPLAUSIBLE).any()
    assert not notes, notes


def test_a_gyro_table_in_deg_s_read_as_rad_s_is_caught(captures, tmp_path):
    """At 1.7 deg/s about x the readings are 1.7 rad/s, within the frame's ±2 rad/s (faster,
    they saturate: refused, the gyro goes stale, DEGRADED anyway)."""
    deg = rewritten(captures, "1.7 deg/s", GYRO_RATE, lambda _, w: w * math.degrees(1.0), "deg")
    rows, counts, notes = replay(deg, load_filter(), tmp_path)
    assert_caught(rows, counts)
    assert any("gyro and the field disagreed" in n for n in notes), notes


@pytest.mark.parametrize("filter_name", FILTERS)
@pytest.mark.parametrize("name", RATES)
def test_two_swapped_gyro_axes_are_caught(captures, name, filter_name, tmp_path):
    """x and y swapped. The flight filter's gyro bias would take a steady rate's error up (a
    swap at a constant body rate is a bias of 2.4 deg/s), so the check does not take its b_g off."""
    swapped = rewritten(captures, name, GYRO_RATE, lambda _, w: w[[1, 0, 2]], "swap")
    rows, counts, _ = replay(swapped, FILTERS[filter_name](), tmp_path)
    assert_caught(rows, counts)


@pytest.mark.parametrize("filter_name", FILTERS)
def test_a_field_turning_fast_under_a_still_gyro_is_caught(captures, filter_name, tmp_path):
    turning = rewritten(captures, "rest", MAG_FIELD, turning_field, "turning")
    rows, counts, _ = replay(turning, FILTERS[filter_name](), tmp_path)
    assert_caught(rows, counts)


def test_without_the_check_the_same_frames_reach_tracking(captures, tmp_path):
    """The control: the check off, a steady swap under the flight filter and the turning field
    under the seed filter both reach TRACKING (the filter alone does not see them)."""
    swapped = rewritten(captures, "1.7 deg/s", GYRO_RATE, lambda _, w: w[[1, 0, 2]], "swap")
    turning = rewritten(captures, "rest", MAG_FIELD, turning_field, "turning")
    for i, (capture, cfg) in enumerate(((swapped, load_filter(FLIGHT_FILTER)), (turning, load_filter()))):
        (tmp_path / str(i)).mkdir()
        rows, counts, _ = replay(capture, without_the_check(cfg), tmp_path / str(i))
        assert counts.get("gyro_field_disagreements", 0) == 0
        assert (rows[rows[:, ROW.t_s] > ACTS_BY_S, ROW.mode] == Mode.TRACKING).any()
