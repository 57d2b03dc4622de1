"""The true state of the satellite over time, and the truth file that records it.

:class:`TruthPropagator` is the thin stateful shell over the pure dynamics: it
holds the state ``[r_eci, v_eci, q_orb2b, ω_b]`` and advances it to each
requested time. The truth file is a CSV (one row per truth sample, mission time
in seconds) with a JSON sidecar holding the constants (the boards' true
calibration among them). Neither ever goes onto the sensor bus.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import asdict
from pathlib import Path
from typing import IO

import numpy as np

from hil._jit import jit
from hil.dynamics import propagate_truth
from hil.errors import HilError
from hil.geomag import R_GEOMAG_REF_M, dipole_field, dipole_model, tilted_dipole_eci
from hil.orbit import (
    J2_EARTH,
    MU_EARTH_M3_S2,
    R_EARTH_M,
    dcm_eci2orb,
    kepler_rv_eci,
)
from hil.quaternion import dcm_orb2b
from hil.scenario import Scenario
from hil.textio import bounded_lines


@jit
def field_eci_and_body(
    x: np.ndarray, k_eci: np.ndarray, b0_t: float, r_ref_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The dipole field at the truth state's position, in ECI and in body axes (T):
    B_B = A_orb2b A_in2orb B_ECI."""
    r, v = x[0:3].copy(), x[3:6].copy()
    b_eci = dipole_field(r, k_eci, b0_t, r_ref_m)
    return b_eci, dcm_orb2b(x[6:10].copy()) @ (dcm_eci2orb(r, v) @ b_eci)


@jit
def propagate_truth_through(
    x: np.ndarray, t0_s: float, times_s: np.ndarray, max_step_s: float, inertia_kg_m2: np.ndarray,
    inertia_inv: np.ndarray, mu_m3_s2: float, j2: float, r_ref_m: float, cd_area_m2: float, r_cp_b_m: np.ndarray,
    atmosphere: np.ndarray, gravity_gradient_on: float,
) -> np.ndarray:  # fmt: skip
    """The truth state at each of ``times_s`` (ascending, ≥ t0), stepping from one to the
    next exactly as successive :func:`propagate_truth` calls would: n×13."""
    out = np.empty((times_s.shape[0], x.shape[0]))
    y, t = x, t0_s
    for i in range(times_s.shape[0]):
        y = propagate_truth(y, times_s[i] - t, max_step_s, inertia_kg_m2, inertia_inv, mu_m3_s2, j2, r_ref_m,
                            cd_area_m2, r_cp_b_m, atmosphere, gravity_gradient_on)  # fmt: skip
        t = times_s[i]
        out[i] = y
    return out


@jit
def fields_eci_and_body(
    states: np.ndarray, times_s: np.ndarray, k: np.ndarray, tilted: bool, gmst0_rad: float, b0_t: float,
    r_ref_m: float,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """:func:`field_eci_and_body` at each state (the tilted dipole turned to each time)."""
    n = states.shape[0]
    b_eci, b_b = np.empty((n, 3)), np.empty((n, 3))
    for i in range(n):
        k_i = tilted_dipole_eci(k, times_s[i], gmst0_rad) if tilted else k
        b_eci[i], b_b[i] = field_eci_and_body(states[i], k_i, b0_t, r_ref_m)
    return b_eci, b_b


class TruthPropagator:
    """Advances the scenario's true state monotonically in time."""

    def __init__(self, sc: Scenario) -> None:
        self.scenario = sc
        r, v = kepler_rv_eci(sc.orbit.elements(), 0.0)
        q = np.asarray(sc.initial.q_orb2b, dtype=float)
        self._x = np.concatenate([r, v, q / np.linalg.norm(q), sc.initial.omega_b_rad_s])
        self.t_s = 0.0
        inertia = np.asarray(sc.spacecraft.inertia_kg_m2, dtype=float)
        a = sc.aero
        self._args = (
            inertia,
            np.linalg.inv(inertia),
            MU_EARTH_M3_S2,
            J2_EARTH if sc.orbit.j2 else 0.0,
            R_EARTH_M,
            a.drag_coefficient * a.area_m2 if sc.torques.aerodynamic else 0.0,
            np.asarray(a.cop_offset_b_m, dtype=float),
            np.array([a.rho0_kg_m3, a.h0_km * 1e3, a.scale_height_km * 1e3, R_EARTH_M]),
            1.0 if sc.torques.gravity_gradient else 0.0,
        )
        self._max_step_s = sc.simulation.step_s
        fld = sc.field
        self._k, self._b0_t = dipole_model(fld.model, fld.g10_nt, fld.g11_nt, fld.h11_nt)
        self._tilted = fld.model == "tilted"
        self._gmst0_rad = math.radians(fld.gmst0_deg)

    @property
    def state(self) -> np.ndarray:
        return self._x.copy()

    def advance_to(self, t_s: float) -> None:
        if t_s < self.t_s:
            raise ValueError(f"truth cannot go back in time ({t_s} < {self.t_s})")
        if t_s > self.t_s:
            self._x = propagate_truth(self._x, t_s - self.t_s, self._max_step_s, *self._args)
            self.t_s = t_s

    def advance_through(self, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance through ``times_s`` in one compiled call: the state at each (n×13) and the
        field there in ECI and in body axes (n×3 each, T)."""
        if len(times_s) and times_s[0] < self.t_s:
            raise ValueError(f"truth cannot go back in time ({times_s[0]} < {self.t_s})")
        states = propagate_truth_through(self._x, self.t_s, times_s, self._max_step_s, *self._args)
        if len(times_s):
            self._x, self.t_s = states[-1].copy(), float(times_s[-1])
        b_eci, b_b = fields_eci_and_body(states, times_s, self._k, self._tilted, self._gmst0_rad, self._b0_t,
                                         R_GEOMAG_REF_M)  # fmt: skip
        return states, b_eci, b_b


# ----------------------------------------------------------------------------- truth file

TRUTH_COLUMNS = (
    "t_s",
    "q0",
    "q1",
    "q2",
    "q3",
    "omega_x_rad_s",
    "omega_y_rad_s",
    "omega_z_rad_s",
    "r_eci_x_m",
    "r_eci_y_m",
    "r_eci_z_m",
    "v_eci_x_m_s",
    "v_eci_y_m_s",
    "v_eci_z_m_s",
    "b_eci_x_t",
    "b_eci_y_t",
    "b_eci_z_t",
    "b_b_x_t",
    "b_b_y_t",
    "b_b_z_t",
    "temp_gyro_degc",
    "temp_mag_degc",
    "gyro_drift_x_rad_s",
    "gyro_drift_y_rad_s",
    "gyro_drift_z_rad_s",
)


def truth_paths(capture_path: str | Path) -> tuple[Path, Path]:
    """The truth CSV and its JSON sidecar beside a capture: ``run.log`` → ``run.truth.csv``."""
    p = Path(capture_path)
    stem = p.with_suffix("") if p.suffix else p
    return stem.with_name(stem.name + ".truth.csv"), stem.with_name(stem.name + ".truth.json")


class TruthWriter:
    """Streams truth rows to CSV, flushed at least once a second so a crash loses little."""

    def __init__(self, csv_path: str | Path, meta: dict[str, object], flush_interval_s: float = 1.0):
        self.csv_path = Path(csv_path)
        self.json_path = self.csv_path.with_name(self.csv_path.name.removesuffix(".csv") + ".json")
        try:
            self.json_path.write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
            self._file: IO[str] = open(self.csv_path, "w", encoding="utf-8", newline="\n")  # noqa: SIM115
        except OSError as exc:
            raise HilError(f"{self.csv_path}: cannot write the truth file ({exc.strerror})") from None
        self._file.write(",".join(TRUTH_COLUMNS) + "\n")
        self._row_format = ",".join(["%.12g"] * len(TRUTH_COLUMNS)) + "\n"
        self._flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.rows = 0

    def write_row(self, values: np.ndarray) -> None:
        """One row of :data:`TRUTH_COLUMNS` values."""
        self._file.write(self._row_format % tuple(values.tolist()))
        self.rows += 1
        now = time.monotonic()
        if now - self._last_flush >= self._flush_interval_s:
            self._file.flush()
            self._last_flush = now

    def close(self) -> None:
        if not self._file.closed:
            self._file.flush()
            self._file.close()


def truth_metadata(sc: Scenario) -> dict[str, object]:
    """The constants of a run: the scenario as loaded (with the boards' true errors)."""
    return {
        "format": "cubesat-hil truth 1",
        "columns": list(TRUTH_COLUMNS),
        "time": "t_s is mission time: seconds since the epoch of the orbital elements",
        "quaternion": "q0..q3: Hamilton, scalar first, orientation of the body frame in ORB",
        "scenario_source": sc.source,
        "scenario": {k: v for k, v in asdict(sc).items() if k != "source"},
    }


def read_truth(csv_path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a truth CSV as arrays, keyed by :data:`TRUTH_COLUMNS` names.

    Streamed (the arrays are all it holds); a file cut short by a crash is read up to its
    last complete row.
    """
    path = Path(csv_path)
    try:
        with open(path, encoding="utf-8") as f:
            lines = bounded_lines(f, path)
            header = next(lines, "").rstrip("\n").split(",")
            missing = [c for c in ("t_s", "q0", "q1", "q2", "q3", "omega_x_rad_s") if c not in header]
            if missing:
                raise HilError(f"{path}: not a truth file (no column {missing[0]!r} in its first line)")
            complete = (ln for ln in lines if ln.count(",") == len(header) - 1)
            with warnings.catch_warnings():  # no rows at all: said below
                warnings.simplefilter("ignore", UserWarning)
                data = np.loadtxt(complete, delimiter=",", ndmin=2).reshape(-1, len(header))
    except (OSError, UnicodeDecodeError) as exc:
        raise HilError(f"{path}: cannot read truth file ({getattr(exc, 'strerror', None) or exc})") from None
    except ValueError as exc:
        raise HilError(f"{path}: a truth row is not numeric ({exc})") from None
    if len(data) < 2:
        raise HilError(f"{path}: the truth file has {len(data)} complete rows; at least 2 are needed")
    return {name: data[:, i] for i, name in enumerate(header)}
