"""The compiled engine's layouts against themselves and the code that reads them: offsets,
the arrays they lay out, and the row writer column by column."""

from __future__ import annotations

import cantools
import numpy as np
import pytest

from estimator import clock, engine, outputs
from estimator.layout import (
    CLOCK,
    CLOCK_HEADER,
    N_STATE,
    SETTINGS,
    STATE,
    X,
    state_layout,
    x_covariance,
    x_vector,
)
from estimator.node import CsvSink
from estimator.rows import (
    GYRO_BIAS,
    MAG_OFFSET,
    N_ROW,
    ROW,
    ROW_FIELDS,
    SIGMA_GYRO_BIAS,
    SIGMA_MAG_OFFSET,
    csv_columns,
    csv_header,
    empty_rows,
    read_estimates,
)
from hil.icd.records import Flags, Kind, Mode
from hil.offsets import flat_array, offsets
from hil.resources import DEFAULT_DBC


def test_offsets_are_consecutive_and_sized():
    layout, total = offsets("L", a=1, b=3, c=2)
    assert tuple(layout) == (0, 1, 4) and total == 6
    assert flat_array(layout, a=1.0, b=(2.0, 3.0, 4.0), c=(5.0, 6.0)).tolist() == [1, 2, 3, 4, 5, 6]
    with pytest.raises(TypeError, match="not \\['c'\\]"):
        flat_array(layout, a=1.0, b=(2.0, 3.0, 4.0))
    with pytest.raises(ValueError, match="b has 2 values"):
        flat_array(layout, a=1.0, b=(2.0, 3.0), c=(5.0, 6.0))


def test_the_engine_arrays_are_as_long_as_their_layouts():
    assert engine.new_state().shape == (N_STATE,)
    assert STATE.held_stamp_s + 1 == N_STATE  # the last field
    assert clock.new_clock(8).shape == (CLOCK_HEADER + 2 * 8,)
    assert max(CLOCK) < CLOCK_HEADER
    assert len(SETTINGS) == len(set(SETTINGS)) and X.rate == 3


def test_rows_name_each_column_once_and_the_csv_header_is_their_names():
    assert sorted(ROW) == list(range(N_ROW)) and len(set(ROW_FIELDS)) == N_ROW
    assert (
        csv_header(csv_columns("gyro_bias", "mag_offset")) == ",".join(ROW_FIELDS) + ",mode_name,flag_names\n"
    )
    assert ROW_FIELDS[ROW.nis] == "nis"
    # The study's filter writes the study's columns only, the flight filter its states' too.
    study = csv_header(csv_columns()).strip().split(",")
    assert study[-3:] == ["hypotheses", "mode_name", "flag_names"] and not any(
        "bias" in c or "offset" in c for c in study
    )
    study, mag_only = study[:-2], csv_header(csv_columns("mag_offset")).strip().split(",")[:-2]
    assert mag_only[len(study) : len(study) + 3] == ["p_q1q2", "p_q1q3", "p_q2q3"]
    assert mag_only[len(study) + 3 :] == [ROW_FIELDS[i] for i in range(N_ROW)[MAG_OFFSET]] + [
        ROW_FIELDS[i] for i in range(N_ROW)[SIGMA_MAG_OFFSET]
    ]


def test_state_layouts_place_each_augmented_state_after_the_study_s():
    assert state_layout() == (6, -1, -1)
    assert state_layout(mag_offset=True) == (9, -1, 6)
    both = state_layout(True, True)
    assert both == (12, 6, 9) and both.part("rate") == slice(3, 6)
    x = x_vector(both, rate=[1.0, 2.0, 3.0], mag_offset=[4.0, 5.0, 6.0])
    assert x.tolist() == [0, 0, 0, 1, 2, 3, 0, 0, 0, 4, 5, 6]
    p = x_covariance(both, att=1.0, rate=2.0, gyro_bias=3.0, mag_offset=4.0)
    assert np.diag(p).tolist() == [1.0] * 3 + [2.0] * 3 + [3.0] * 3 + [4.0] * 3
    with pytest.raises(TypeError, match="gyro_bias"):
        x_covariance(both, att=1.0, rate=2.0, mag_offset=4.0)


def test_the_engine_writes_each_row_column_where_the_schema_says():
    """One gyro step through the engine's row writer, checked column by column."""
    out = np.full(N_ROW, np.nan)
    x = np.array([0.0, 0.0, 0.0, 0.1, 0.2, 0.3])
    p = np.diag([1e-4, 2e-4, 3e-4, 4e-6, 5e-6, 6e-6])
    q_ref = np.array([0.0, 1.0, 0.0, 0.0])  # 180° about x; the row's q0 ≥ 0 stays 0 here
    outputs.write_row(
        out,
        12.5,
        Kind.MAG_FIELD,
        x,
        p,
        q_ref,
        np.array([1.0, 2.0, 3.0]),
        np.array([4.0, 5.0]),
        Mode.TRACKING.value,
        Flags.RESET.value,
        1,
        -1,
        -1,
    )
    assert out[ROW.t_s] == 12.5 and out[ROW.kind] == 1
    np.testing.assert_allclose(out[[ROW.q0, ROW.q1, ROW.q2, ROW.q3]], [0.0, 1.0, 0.0, 0.0], atol=1e-12)
    assert out[[ROW.omega_x_rad_s, ROW.omega_y_rad_s, ROW.omega_z_rad_s]].tolist() == [0.1, 0.2, 0.3]
    assert out[[ROW.p_q1, ROW.p_wz]].tolist() == [1e-4, 6e-6]
    assert out[[ROW.nu_x, ROW.nu_z, ROW.nis, ROW.logdet_s]].tolist() == [1.0, 3.0, 4.0, 5.0]
    assert out[[ROW.mode, ROW.flags, ROW.hypotheses]].tolist() == [2, 8, 1]
    study = csv_columns()
    assert not np.isnan(out[study]).any() and out[[ROW.p_q1q2, ROW.p_q1q3, ROW.p_q2q3]].tolist() == [0, 0, 0]
    for part in (GYRO_BIAS, SIGMA_GYRO_BIAS, MAG_OFFSET, SIGMA_MAG_OFFSET):  # the study's filter has none
        assert np.isnan(out[part]).all()


def test_the_row_writer_puts_the_augmented_states_in_their_columns():
    out = np.full(N_ROW, np.nan)
    x = np.arange(12.0) / 100
    p = np.diag(np.arange(1.0, 13.0) ** 2)
    nu, nis = np.zeros(3), np.zeros(2)
    outputs.write_row(out, 1.0, Kind.GYRO_RATE, x, p, np.array([1.0, 0, 0, 0]), nu, nis, 0, 0, 1, 6, 9)
    assert out[GYRO_BIAS].tolist() == x[6:9].tolist() and out[MAG_OFFSET].tolist() == x[9:12].tolist()
    assert out[SIGMA_GYRO_BIAS].tolist() == [7.0, 8.0, 9.0] and out[SIGMA_MAG_OFFSET].tolist() == [
        10.0,
        11.0,
        12.0,
    ]


def test_estimates_csv_names_mode_and_flags_as_the_dbc_does(tmp_path):
    rows = np.zeros((3, empty_rows().shape[1]))
    rows[:, ROW.mode] = [0, 2, 3]
    rows[:, ROW.flags] = [0x08, 0, 0x01 | 0x02]
    with CsvSink(tmp_path / "e.csv") as sink:
        sink(rows)
    lines = (tmp_path / "e.csv").read_text().splitlines()
    named = [line.split(",")[-2:] for line in lines[1:]]
    db = cantools.database.load_file(DEFAULT_DBC)
    choices = {
        int(k): str(v)
        for k, v in db.get_message_by_name("ATT_STATUS").get_signal_by_name("MODE").choices.items()
    }
    assert [m for m, _ in named] == [choices[0], choices[2], choices[3]]
    assert [f for _, f in named] == ["RESET", "", "GYRO_STALE|MAG_STALE"]
    back = read_estimates(tmp_path / "e.csv")  # the text columns do not get in the numbers' way
    assert back["mode"].tolist() == [0, 2, 3] and back["flags"].tolist() == [8, 0, 3]
