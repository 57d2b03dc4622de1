"""The estimate-row schema: one row per filter step, in memory (n×N_ROW float arrays, written by
the compiled engine) and in ``estimates.csv`` (the same columns, the names as its header).

Every writer and reader of estimates takes its columns from here: :data:`COLUMNS` names each
with its unit and meaning, :data:`ROW` gives each column's index by name (``rows[:, ROW.t_s]``),
and the slices below pick the groups read together.
"""

from __future__ import annotations

import warnings
from collections import namedtuple
from enum import IntEnum
from pathlib import Path
from typing import NamedTuple

import numpy as np

from hil.icd.records import Flags, Mode


class Column(NamedTuple):
    name: str
    unit: str
    meaning: str


class Sensor(IntEnum):
    """A row's ``kind``: which measurement the filter step took."""

    GYRO = 0
    MAG = 1


COLUMNS: tuple[Column, ...] = (
    Column("t_s", "s", "mission time of the step (the measurement's sample time)"),
    Column("kind", "", "the measurement the step took: 0 gyro, 1 magnetometer"),
    Column("q0", "", "attitude quaternion ORB -> body, scalar part, q0 >= 0"),
    Column("q1", "", "attitude quaternion, vector part x"),
    Column("q2", "", "attitude quaternion, vector part y"),
    Column("q3", "", "attitude quaternion, vector part z"),
    Column("omega_x_rad_s", "rad/s", "absolute angular velocity in body axes, x"),
    Column("omega_y_rad_s", "rad/s", "absolute angular velocity in body axes, y"),
    Column("omega_z_rad_s", "rad/s", "absolute angular velocity in body axes, z"),
    Column("sigma_att_deg", "deg", "1-sigma attitude uncertainty, per-axis RMS (ATT_STATUS SIGMA_ATT)"),
    Column("sigma_rate_rad_s", "rad/s", "1-sigma rate uncertainty, per-axis RMS (ATT_STATUS SIGMA_RATE)"),
    Column(
        "p_q1",
        "1",
        "covariance diagonal: attitude error, quaternion vector part x (rad^2/4 for small angles)",
    ),
    Column("p_q2", "1", "covariance diagonal: attitude error, quaternion vector part y"),
    Column("p_q3", "1", "covariance diagonal: attitude error, quaternion vector part z"),
    Column("p_wx", "rad^2/s^2", "covariance diagonal: rate x"),
    Column("p_wy", "rad^2/s^2", "covariance diagonal: rate y"),
    Column("p_wz", "rad^2/s^2", "covariance diagonal: rate z"),
    Column(
        "nu_x", "rad/s or uT", "innovation z - h(x), x: rad/s on gyro rows (kind 0), uT on magnetometer rows"
    ),
    Column("nu_y", "rad/s or uT", "innovation, y"),
    Column("nu_z", "rad/s or uT", "innovation, z"),
    Column("nis", "1", "normalised innovation squared, nu' S^-1 nu (chi-square, 3 dof, if consistent)"),
    Column("logdet_s", "1", "log det S, the innovation covariance in the row's measurement units"),
    Column("mode", "", "ATT_STATUS MODE as its number (its DBC name in mode_name)"),
    Column("flags", "", "ATT_STATUS FLAGS as a number (its DBC bit names in flag_names)"),
    Column("hypotheses", "", "filters in the start-up bank (1 once the attitude is known)"),
)
# The augmented states' columns: in memory always (NaN when the filter does not estimate the
# state), in estimates.csv only for the states the filter estimates.
AUGMENTED_COLUMNS: dict[str, tuple[Column, ...]] = {
    "gyro_bias": tuple(
        Column(f"{pre}gyro_bias_{a}_rad_s", "rad/s", f"{what} gyro bias b_g, gyro axis {a}")
        for pre, what in (("", "estimated"), ("sigma_", "1-sigma of the"))
        for a in "xyz"
    ),
    "mag_offset": tuple(
        Column(f"{pre}mag_offset_{a}_ut", "uT", f"{what} hard-iron residual b_m, magnetometer axis {a}")
        for pre, what in (("", "estimated"), ("sigma_", "1-sigma of the"))
        for a in "xyz"
    ),
}
# The attitude covariance's off-diagonal (with p_q1..p_q3, the whole 3×3 the attitude NEES
# needs): in memory always, in estimates.csv with the augmented states' columns.
ATTITUDE_COVARIANCE_COLUMNS = (
    Column("p_q1q2", "", "covariance: attitude error x with y"),
    Column("p_q1q3", "", "covariance: attitude error x with z"),
    Column("p_q2q3", "", "covariance: attitude error y with z"),
)
N_STUDY_COLUMNS = len(COLUMNS)
COLUMNS += ATTITUDE_COVARIANCE_COLUMNS
COLUMNS += tuple(c for group in AUGMENTED_COLUMNS.values() for c in group)
ROW_FIELDS: tuple[str, ...] = tuple(c.name for c in COLUMNS)
# estimates.csv's last two columns, text, for people reading the file: mode and flags by the
# DBC's names (flag names joined by "|", empty for none). Not in memory: they are the same numbers.
TEXT_COLUMNS = (
    Column("mode_name", "", "ATT_STATUS MODE by its DBC name: INIT, CONVERGING, TRACKING, DEGRADED, FAULT"),
    Column("flag_names", "", "ATT_STATUS FLAGS by their DBC names, joined by | (empty: none set)"),
)
N_ROW = len(COLUMNS)
ROW = namedtuple("Row", ROW_FIELDS)(*range(N_ROW))

Q = slice(ROW.q0, ROW.q3 + 1)  # q0..q3
OMEGA = slice(ROW.omega_x_rad_s, ROW.omega_z_rad_s + 1)
P_DIAG = slice(ROW.p_q1, ROW.p_wz + 1)
NU = slice(ROW.nu_x, ROW.nu_z + 1)
GYRO_BIAS = slice(ROW.gyro_bias_x_rad_s, ROW.gyro_bias_z_rad_s + 1)
SIGMA_GYRO_BIAS = slice(ROW.sigma_gyro_bias_x_rad_s, ROW.sigma_gyro_bias_z_rad_s + 1)
MAG_OFFSET = slice(ROW.mag_offset_x_ut, ROW.mag_offset_z_ut + 1)
SIGMA_MAG_OFFSET = slice(ROW.sigma_mag_offset_x_ut, ROW.sigma_mag_offset_z_ut + 1)


class AugmentedColumns(NamedTuple):
    """An augmented state's columns in a row, its truth file's column names (hil.io.truth_file,
    ``{}`` the axis) and the unit it is shown in (``scale`` from the row's unit)."""

    value: slice
    sigma: slice
    truth: str
    shown_in: str
    scale: float


AUGMENTED_STATES: dict[str, AugmentedColumns] = {
    "gyro_bias": AugmentedColumns(GYRO_BIAS, SIGMA_GYRO_BIAS, "gyro_bias_{}_rad_s", "deg_s", 180.0 / np.pi),
    "mag_offset": AugmentedColumns(MAG_OFFSET, SIGMA_MAG_OFFSET, "mag_offset_{}_ut", "ut", 1.0),
}


def csv_columns(*augmented: str) -> list[int]:
    """The columns estimates.csv holds for a filter estimating the ``augmented`` states
    (names of AUGMENTED_COLUMNS): the study's filter writes exactly the study's columns; any
    other the attitude covariance's off-diagonal and its states' columns as well."""
    names = [c.name for c in COLUMNS[:N_STUDY_COLUMNS]]
    names += [c.name for c in ATTITUDE_COVARIANCE_COLUMNS] if augmented else []
    names += [c.name for a in AUGMENTED_COLUMNS if a in augmented for c in AUGMENTED_COLUMNS[a]]
    return [ROW_FIELDS.index(name) for name in names]


def csv_header(columns: list[int]) -> str:
    return ",".join([*(ROW_FIELDS[i] for i in columns), *(c.name for c in TEXT_COLUMNS)]) + "\n"


def mode_name(mode: float) -> str:
    return Mode(int(mode)).name if int(mode) in Mode._value2member_map_ else str(int(mode))


def flag_names(flags: float) -> str:
    bits = int(flags)
    return "|".join(f.name for f in Flags if bits & f.value)  # type: ignore[misc]


def csv_row_format(columns: list[int]) -> str:
    return ",".join(["%.10g"] * len(columns)) + "\n"


def empty_rows() -> np.ndarray:
    return np.empty((0, N_ROW))


def read_estimates(path: str | Path) -> dict[str, np.ndarray]:
    """An estimates CSV as arrays keyed by column name, every column of :data:`ROW_FIELDS`
    (NaN for the augmented states' columns a study filter's file does not have)."""
    path = Path(path)
    with path.open(encoding="utf-8") as f:
        header = f.readline().strip().split(",")
    numeric = [i for i, name in enumerate(header) if name in ROW_FIELDS]
    with warnings.catch_warnings():  # a run that made no estimate has a header only
        warnings.simplefilter("ignore", UserWarning)
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, usecols=numeric).reshape(-1, len(numeric))
    out = {header[i]: data[:, j] for j, i in enumerate(numeric)}
    return {name: out.get(name, np.full(len(data), np.nan)) for name in ROW_FIELDS}


def read_rows(path: str | Path) -> np.ndarray:
    """An estimates CSV as rows in memory's layout (n×N_ROW, columns by :data:`ROW`)."""
    columns = read_estimates(path)
    return np.column_stack([columns[name] for name in ROW_FIELDS]).reshape(-1, N_ROW)
