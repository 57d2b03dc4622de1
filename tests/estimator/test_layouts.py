"""The compiled engine's layouts against themselves and the code that reads them: offsets,
the arrays they lay out, and the row writer column by column."""

from __future__ import annotations

import numpy as np
import pytest

from estimator import engine
from estimator.layout import CLOCK, CLOCK_HEADER, N_STATE, SETTINGS, STATE, X
from estimator.rows import CSV_HEADER, N_ROW, ROW, ROW_FIELDS
from hil.icd.records import Flags, Kind, Mode
from hil.offsets import flat_array, offsets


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
    assert STATE.z_mag + 4 == N_STATE  # the last field, 4 long
    assert engine.new_clock(8).shape == (CLOCK_HEADER + 2 * 8,)
    assert max(CLOCK) < CLOCK_HEADER
    assert len(SETTINGS) == len(set(SETTINGS)) and X.rate == 3


def test_rows_name_each_column_once_and_the_csv_header_is_their_names():
    assert sorted(ROW) == list(range(N_ROW)) and len(set(ROW_FIELDS)) == N_ROW
    assert ",".join(ROW_FIELDS) + "\n" == CSV_HEADER
    assert ROW_FIELDS[ROW.nis] == "nis"


def test_the_engine_writes_each_row_column_where_the_schema_says():
    """One gyro step through the engine's row writer, checked column by column."""
    out = np.full(N_ROW, np.nan)
    x = np.array([0.0, 0.0, 0.0, 0.1, 0.2, 0.3])
    p = np.diag([1e-4, 2e-4, 3e-4, 4e-6, 5e-6, 6e-6])
    q_ref = np.array([0.0, 1.0, 0.0, 0.0])  # 180° about x; the row's q0 ≥ 0 stays 0 here
    engine.write_row(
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
    )
    assert out[ROW.t_s] == 12.5 and out[ROW.kind] == 1
    np.testing.assert_allclose(out[[ROW.q0, ROW.q1, ROW.q2, ROW.q3]], [0.0, 1.0, 0.0, 0.0], atol=1e-12)
    assert out[[ROW.omega_x_rad_s, ROW.omega_y_rad_s, ROW.omega_z_rad_s]].tolist() == [0.1, 0.2, 0.3]
    assert out[[ROW.p_q1, ROW.p_wz]].tolist() == [1e-4, 6e-6]
    assert out[[ROW.nu_x, ROW.nu_z, ROW.nis, ROW.logdet_s]].tolist() == [1.0, 3.0, 4.0, 5.0]
    assert out[[ROW.mode, ROW.flags, ROW.hypotheses]].tolist() == [2, 8, 1]
    assert not np.isnan(out).any()
