"""The filter-steps bench: the compiled step on the seed scenario's real frames against
filterpy's ExtendedKalmanFilter driven with our f, h, F, H, and filterpy's bare linear
algebra beside it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from estimator import kernel, measurement
from estimator.model import FilterModel
from hil.app.bench_timing import timed
from hil.config.filter import load_filter
from hil.config.scenario import load_scenario, with_overrides
from hil.icd.profile import icd_codec
from hil.icd.receiver import Receiver
from hil.icd.records import GyroHk, GyroRate, MagField
from hil.jit import jit
from hil.physics.quaternion import dcm_orb2b
from hil.physics.sensors import gyro_drift_rad_s
from hil.resources import FLIGHT_FILTER, LEO_IGRF_SCENARIO, SEED_SCENARIO
from sim_bus.emulator import Emulator


def filter_inputs(n_steps: int) -> dict[str, Any]:
    """Real filter inputs: the seed scenario's frames, decoded, with the model's environment."""
    sc = with_overrides(load_scenario(SEED_SCENARIO), simulation={"duration_s": n_steps / 20 + 2})
    codec = icd_codec()
    rx = Receiver(codec)
    m = FilterModel.from_config(load_filter())
    times, is_mag, zs, temp = [], [], [], 20.0
    for t_s, frames in Emulator(sc, codec).frames(sc.simulation.duration_s):
        for msg in frames:
            rec = rx.accept(msg)
            if isinstance(rec, GyroHk):
                temp = rec.temp_degc
            elif isinstance(rec, GyroRate | MagField):
                times.append(t_s)
                is_mag.append(isinstance(rec, MagField))
                zs.append((rec.field_ut if isinstance(rec, MagField) else rec.rate_rad_s, temp))
    times_a = np.array(times[:n_steps])
    t_from = np.concatenate(([times_a[0]], times_a[:-1]))
    dt = times_a - t_from
    temps = np.array([tp for _, tp in zs[:n_steps]])
    env_mid = np.array([m.environment(t - d / 2) for t, d in zip(times_a, dt, strict=True)])
    b_orb = np.array([m.field_orb_ut(t) for t in times_a])
    drift = np.array([gyro_drift_rad_s(tp, m.gyro_alpha, m.gyro_ref_temp_degc) for _, tp in zs[:n_steps]])
    z = np.array([v for v, _ in zs[:n_steps]], dtype=float)
    q0 = np.asarray(sc.initial.q_orb2b, float)
    x0 = np.concatenate((np.zeros(3), sc.initial.omega_b_rad_s))
    return {
        "model": m,
        "dt": dt,
        "t_from": t_from,
        "t_to": times_a,
        "temp": temps,
        "is_mag": np.array(is_mag[:n_steps]),
        "z": z,
        "env_mid": env_mid,
        "b_orb": b_orb,
        "drift": drift,
        "q0": q0,
        "x0": x0,
    }


@jit
def run_steps(x, p, q_ref, t_from, t_to, is_mag, z, temp, model):
    """The replay engine's call pattern: one workspace, every step in place."""
    x, p, q_ref = x.copy(), p.copy(), q_ref.copy()
    work = kernel.new_workspace(x.shape[0])
    for i in range(t_to.shape[0]):
        kernel.ekf_step_into(x, p, q_ref, t_from[i], t_to[i], is_mag[i], z[i], temp[i], model, np.inf, work)
    return x, p, q_ref


def bench_filter(repeat: int = 5, n_steps: int = 20000, n_reference: int = 1000) -> dict[str, Any]:
    d = filter_inputs(n_steps)
    m = d["model"]
    p0 = np.diag([1e-3] * 3 + [1e-6] * 3)
    model = m.arrays()
    arrays = (d["t_from"], d["t_to"], d["is_mag"], d["z"], d["temp"])
    run_steps(d["x0"], p0, d["q0"], *(a[:10] for a in arrays), model)  # compile outside the timing

    def compiled() -> int:
        run_steps(d["x0"], p0, d["q0"], *arrays, model)
        return n_steps

    # The flight filter's 12 states (gyro bias and hard iron) on the same frames.
    model12 = FilterModel.from_config(load_filter(FLIGHT_FILTER)).arrays()
    x12, p12 = (
        np.concatenate((d["x0"], np.zeros(6))),
        np.diag([1e-3] * 3 + [1e-6] * 3 + [1e-5] * 3 + [4.0] * 3),
    )
    run_steps(x12, p12, d["q0"], *(a[:10] for a in arrays), model12)

    def compiled12() -> int:
        run_steps(x12, p12, d["q0"], *arrays, model12)
        return n_steps

    # The same on the real sky: a TLE's SGP4 table and the IGRF-14 to degree 13 (leo-igrf.toml).
    model12_igrf = FilterModel.from_config(load_filter(FLIGHT_FILTER, scenario=LEO_IGRF_SCENARIO)).arrays()
    run_steps(x12, p12, d["q0"], *(a[:10] for a in arrays), model12_igrf)

    def compiled12_igrf() -> int:
        run_steps(x12, p12, d["q0"], *arrays, model12_igrf)
        return n_steps

    fields = tuple(model)  # as the Estimator passes its bundles: plain tuples type faster

    def from_python() -> int:  # the Estimator's call pattern: one kernel call per frame
        x, p, q = d["x0"], p0, d["q0"]
        for i in range(n_steps):
            x, p, q, _, _, _ = kernel.ekf_step(
                x, p, q, d["t_from"][i], d["t_to"][i], bool(d["is_mag"][i]), d["z"][i], d["temp"][i], fields
            )
        return n_steps

    def filterpy_reference() -> int:
        ekf = ExtendedKalmanFilter(dim_x=6, dim_z=3)
        ekf.x, ekf.P = d["x0"].reshape(6, 1).copy(), p0.copy()
        c_ref = dcm_orb2b(d["q0"])
        for i in range(n_reference):
            env, dt = d["env_mid"][i], d["dt"][i]
            x_new, phi = kernel.propagate(
                ekf.x.ravel(), dt, m.max_step_s, c_ref, env, m.inertia, m.inertia_inv, m.aero
            )
            ekf.F, ekf.Q = phi, np.diag(m.q_diag_per_s * dt)
            ekf.predict_x = lambda u=0, x_new=x_new: setattr(ekf, "x", x_new.reshape(6, 1))
            ekf.predict()
            if d["is_mag"][i]:
                hx, jac = measurement.mag_model(ekf.x.ravel(), c_ref, d["b_orb"][i], m.mag_m_inv, m.mag_x0_ut)
                r = m.r_mag
            else:
                hx, jac = measurement.gyro_model(ekf.x.ravel(), m.gyro_a_inv, d["drift"][i])
                r = m.r_gyro
            ekf.update(
                d["z"][i].reshape(3, 1),
                HJacobian=lambda _x, j=jac: j,
                Hx=lambda _x, h=hx: h.reshape(3, 1),
                R=np.diag(r),
            )
        return n_reference

    def filterpy_floor() -> int:
        """filterpy's own linear algebra alone: F, H and h(x) given, nothing of ours called."""
        ekf = ExtendedKalmanFilter(dim_x=6, dim_z=3)
        ekf.x, ekf.P = d["x0"].reshape(6, 1).copy(), p0.copy()
        phi, q = np.eye(6), np.diag(m.q_diag_per_s * 0.05)
        jac, hx, r = np.hstack((np.zeros((3, 3)), m.gyro_a_inv)), np.zeros((3, 1)), np.diag(m.r_gyro)
        ekf.F, ekf.Q = phi, q
        for i in range(n_reference):
            ekf.predict()
            ekf.update(d["z"][i].reshape(3, 1), HJacobian=lambda _x: jac, Hx=lambda _x: hx, R=r)
        return n_reference

    ours, ours12, ours12_igrf = (
        timed(compiled, repeat),
        timed(compiled12, repeat),
        timed(compiled12_igrf, repeat),
    )
    python = timed(from_python, repeat)
    ref, floor = timed(filterpy_reference, repeat), timed(filterpy_floor, repeat)
    return {
        "compiled_loop_steps_s": ours,
        "compiled_loop_12_states_steps_s": ours12,
        "ratio_12_to_6_states": ours12["median"] / ours["median"],
        "compiled_loop_12_states_igrf13_steps_s": ours12_igrf,
        "ratio_igrf13_to_dipole_12_states": ours12_igrf["median"] / ours12["median"],
        "python_driven_steps_s": python,
        "filterpy_steps_s": ref,
        "filterpy_linear_algebra_only_steps_s": floor,
        "ratio_compiled": ours["median"] / ref["median"],
        "ratio_python_driven": python["median"] / ref["median"],
        "target": (
            "≥ 50× filterpy and ≥ 300,000 steps/s; 12 states ≥ 200,000 steps/s; "
            "12 states with a TLE and IGRF-14 degree 13 ≥ 150,000 steps/s"
        ),
    }


# ----------------------------------------------------------------------------- replay
