"""The filter's maths: analytic Jacobians against finite differences, the update against
filterpy's reference ExtendedKalmanFilter, the reference reset against its definition."""

import dataclasses

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from estimator import algebra, measurement
from estimator import kernel as k
from estimator.layout import ENV
from estimator.model import FilterModel
from hil.config.filter import Estimate, load_filter
from hil.physics.quaternion import dcm_orb2b, quat_conj, quat_from_axis_angle, quat_mul
from hil.physics.sensors import gyro_drift_rad_s


@pytest.fixture(scope="module")
def model():
    return FilterModel.from_config(load_filter())


def numeric_jacobian(fn, x, h=1e-7):
    cols = []
    for j in range(len(x)):
        e = np.zeros(len(x))
        e[j] = h
        cols.append((fn(x + e) - fn(x - e)) / (2 * h))
    return np.stack(cols, axis=1)


def random_case(rng, model):
    c_ref = dcm_orb2b(quat_from_axis_angle(rng.standard_normal(3), rng.uniform(0, np.pi)))
    x = np.concatenate([rng.standard_normal(3) * 0.2, rng.standard_normal(3) * 0.02])
    return x, c_ref, model.environment(rng.uniform(0, 6000))


def test_rotation_jacobian_matches_finite_differences():
    rng = np.random.default_rng(11)
    for _ in range(10):
        qv, v = rng.standard_normal(3) * 0.3, rng.standard_normal(3)
        np.testing.assert_allclose(
            algebra.rot_t_jacobian(qv, v), numeric_jacobian(lambda q: algebra.rot_t(q, v), qv), atol=1e-7
        )


def test_dynamics_jacobian_matches_finite_differences(model):
    rng = np.random.default_rng(12)
    for _ in range(10):
        x, c_ref, env = random_case(rng, model)
        analytic = k.dynamics_jacobian(x, c_ref, env, model.inertia, model.inertia_inv, model.aero)
        numeric = numeric_jacobian(
            lambda y: k.dynamics(y, c_ref, env, model.inertia, model.inertia_inv, model.aero), x
        )
        np.testing.assert_allclose(analytic, numeric, atol=1e-9 * max(1.0, np.abs(analytic).max()))


def test_measurement_jacobians_match_finite_differences(model):
    rng = np.random.default_rng(13)
    for _ in range(10):
        x, c_ref, env = random_case(rng, model)
        _, h_mag = measurement.mag_model(
            x, c_ref, env[ENV.b_orb_ut : ENV.b_orb_ut + 3], model.mag_m_inv, model.mag_x0_ut
        )
        fd = numeric_jacobian(
            lambda y: measurement.mag_model(
                y, c_ref, env[ENV.b_orb_ut : ENV.b_orb_ut + 3], model.mag_m_inv, model.mag_x0_ut
            )[0],
            x,
        )
        np.testing.assert_allclose(h_mag, fd, atol=1e-6)
        drift = gyro_drift_rad_s(21.0, model.gyro_alpha, model.gyro_ref_temp_degc)
        _, h_gyro = measurement.gyro_model(x, model.gyro_a_inv, drift)
        np.testing.assert_allclose(
            h_gyro,
            numeric_jacobian(lambda y: measurement.gyro_model(y, model.gyro_a_inv, drift)[0], x),
            atol=1e-9,
        )


def test_the_reference_reset_keeps_the_attitude_and_maps_the_error_exactly_to_first_order():
    rng = np.random.default_rng(14)
    q_ref = quat_from_axis_angle(rng.standard_normal(3), 2.0)
    x = np.concatenate([[0.03, -0.02, 0.05], [0.01, 0.0, -0.01]])
    p = np.diag([1e-4, 2e-4, 3e-4, 1e-6, 1e-6, 1e-6])
    x_new, p_new, q_new = k.reset_reference(x, p, q_ref)
    np.testing.assert_allclose(q_new, k.attitude(x, q_ref), atol=1e-15)
    assert np.all(x_new[:3] == 0) and np.all(x_new[3:] == x[3:])

    # The new error coordinates of a true state x + δ: vec(q̂_rel⁻¹ ⊗ q_rel(x + δ)).
    def new_error(y):
        q_hat = np.concatenate(([algebra.scalar_part(x[:3])], x[:3]))
        q_true = np.concatenate(([algebra.scalar_part(y[:3])], y[:3]))
        return np.concatenate([quat_mul(quat_conj(q_hat), q_true)[1:], y[3:]])

    g = numeric_jacobian(new_error, x)
    np.testing.assert_allclose(p_new, g @ p @ g.T, rtol=1e-6, atol=1e-14)


class ReferenceEKF(ExtendedKalmanFilter):
    """filterpy's EKF, its state propagated with our f (the transition F is set per step)."""

    def __init__(self, propagate_x):
        super().__init__(dim_x=6, dim_z=3)
        self._propagate_x = propagate_x

    def predict_x(self, u=0):
        self.x = self._propagate_x(self.x.ravel()).reshape(6, 1)


def test_the_kernel_equals_filterpy_s_extended_kalman_filter_over_100_steps(model):
    """Same f, h, F, H, Q, R and measurements: the same x and P at every step (the study's
    filter: a fixed reference, no reset)."""
    rng = np.random.default_rng(15)
    q_ref = quat_from_axis_angle(rng.standard_normal(3), 0.7)
    c_ref = dcm_orb2b(q_ref)
    x = np.array([0.01, -0.02, 0.015, 0.01, -0.008, 0.012])
    p = np.diag([1e-3] * 3 + [1e-5] * 3)
    dt = 0.05
    ref = ReferenceEKF(
        lambda y: k.propagate(
            y, dt, model.max_step_s, c_ref, env, model.inertia, model.inertia_inv, model.aero
        )[0]
    )
    ref.x, ref.P = x.reshape(6, 1).copy(), p.copy()
    drift = gyro_drift_rad_s(18.0, model.gyro_alpha, model.gyro_ref_temp_degc)
    for step in range(100):
        t = 100.0 + step * dt
        env = model.environment(t)
        _, phi = k.propagate(
            x, dt, model.max_step_s, c_ref, env, model.inertia, model.inertia_inv, model.aero
        )
        x, p = k.predict(
            x,
            p,
            dt,
            model.max_step_s,
            c_ref,
            env,
            model.inertia,
            model.inertia_inv,
            model.aero,
            model.q_diag_per_s,
        )
        ref.F, ref.Q = phi, np.diag(model.q_diag_per_s * dt)
        ref.predict()
        if step % 2:
            hx, jac = measurement.mag_model(
                x, c_ref, env[ENV.b_orb_ut : ENV.b_orb_ut + 3], model.mag_m_inv, model.mag_x0_ut
            )
            z, r = hx + rng.standard_normal(3) * 0.88, model.r_mag
        else:
            hx, jac = measurement.gyro_model(x, model.gyro_a_inv, drift)
            z, r = hx + rng.standard_normal(3) * 1.85e-3, model.r_gyro
        x, p, _, _, _ = measurement.update(x, p, z, hx, jac, r)
        ref.update(
            z.reshape(3, 1), HJacobian=lambda _x, j=jac: j, Hx=lambda _x, h=hx: h.reshape(3, 1), R=np.diag(r)
        )
        np.testing.assert_allclose(ref.x.ravel(), x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(ref.P, p, rtol=1e-9, atol=1e-16)
    assert np.linalg.eigvalsh(p).min() > 0


def test_the_production_step_equals_filterpy_followed_by_the_same_reference_fold(model):
    """``ekf_step``, the one call the service and replay make per frame, against filterpy's
    EKF doing the predict and update, with the reference fold applied to its state too."""
    rng = np.random.default_rng(16)
    x = np.array([0.0, 0.0, 0.0, 0.01, -0.008, 0.012])
    p = np.diag([1e-3] * 3 + [1e-5] * 3)
    q_ref = quat_from_axis_angle(rng.standard_normal(3), 1.1)
    ref_x, ref_p, ref_q = x.copy(), p.copy(), q_ref.copy()
    t, temp = 100.0, 17.5
    for step in range(100):
        t_next = t + 0.05
        is_mag = bool(step % 2)
        truth_like = k.attitude(x, q_ref)
        env_mid, _env_end = model.environment(t + 0.025), model.environment(t_next)
        c_ref = dcm_orb2b(ref_q)
        if is_mag:
            z = (
                measurement.mag_model(
                    np.zeros(6),
                    dcm_orb2b(truth_like),
                    model.field_orb_ut(t_next),
                    model.mag_m_inv,
                    model.mag_x0_ut,
                )[0]
                + rng.standard_normal(3) * 0.88
            )
        else:
            z = x[3:6] + rng.standard_normal(3) * 1.85e-3
        x, p, q_ref, _, _, _ = k.ekf_step(x, p, q_ref, t, t_next, is_mag, z, temp, model.arrays())

        ekf = ReferenceEKF(
            lambda y, c=c_ref, e=env_mid: k.propagate(
                y, 0.05, model.max_step_s, c, e, model.inertia, model.inertia_inv, model.aero
            )[0]
        )
        ekf.x, ekf.P = ref_x.reshape(6, 1).copy(), ref_p.copy()
        _, phi = k.propagate(
            ref_x, 0.05, model.max_step_s, c_ref, env_mid, model.inertia, model.inertia_inv, model.aero
        )
        ekf.F, ekf.Q = phi, np.diag(model.q_diag_per_s * 0.05)
        ekf.predict()
        prior = ekf.x.ravel()
        if is_mag:
            hx, jac = measurement.mag_model(
                prior, c_ref, model.field_orb_ut(t_next), model.mag_m_inv, model.mag_x0_ut
            )
            r = model.r_mag
        else:
            drift = gyro_drift_rad_s(temp, model.gyro_alpha, model.gyro_ref_temp_degc)
            hx, jac = measurement.gyro_model(prior, model.gyro_a_inv, drift)
            r = model.r_gyro
        ekf.update(
            z.reshape(3, 1), HJacobian=lambda _x, j=jac: j, Hx=lambda _x, h=hx: h.reshape(3, 1), R=np.diag(r)
        )
        ref_x, ref_p, ref_q = k.reset_reference(ekf.x.ravel(), ekf.P, ref_q)
        t = t_next
        np.testing.assert_allclose(x, ref_x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(p, ref_p, rtol=1e-9, atol=1e-16)
        np.testing.assert_allclose(q_ref, ref_q, rtol=1e-9, atol=1e-12)


def test_the_augmented_measurement_jacobians_match_finite_differences(model):
    """With b_g at x[6:9] and b_m at x[9:12], H gains their identity blocks, each in its own
    sensor's rows only."""
    rng = np.random.default_rng(14)
    for _ in range(10):
        core, c_ref, env = random_case(rng, model)
        x = np.concatenate([core, rng.standard_normal(3) * 1e-3, rng.standard_normal(3) * 2.0])
        b_orb = env[ENV.b_orb_ut : ENV.b_orb_ut + 3]

        def mag(y):
            return measurement.mag_model(y, c_ref, b_orb, model.mag_m_inv, model.mag_x0_ut, 9)[0]

        drift = gyro_drift_rad_s(21.0, model.gyro_alpha, model.gyro_ref_temp_degc)

        def gyro(y):
            return measurement.gyro_model(y, model.gyro_a_inv, drift, 6)[0]

        h_mag = measurement.mag_model(x, c_ref, b_orb, model.mag_m_inv, model.mag_x0_ut, 9)[1]
        h_gyro = measurement.gyro_model(x, model.gyro_a_inv, drift, 6)[1]
        np.testing.assert_allclose(h_mag, numeric_jacobian(mag, x), atol=1e-6)
        np.testing.assert_allclose(h_gyro, numeric_jacobian(gyro, x), atol=1e-9)
        assert (h_mag[:, 9:12] == np.eye(3)).all() and (h_mag[:, 3:9] == 0).all()
        assert (h_gyro[:, 6:9] == np.eye(3)).all() and (h_gyro[:, 9:12] == 0).all()


def test_the_augmented_step_equals_a_dense_ekf_with_the_same_blocks(model):
    """The 12-state step (block prediction, rank-3 Joseph update) against filterpy's dense EKF
    with Φ = diag(Φ₆, I) and the full H, then the same reference fold, over 100 steps."""
    rng = np.random.default_rng(15)
    m12 = FilterModel.from_config(
        dataclasses.replace(load_filter(), estimate=Estimate(gyro_bias=True, mag_offset=True))
    )
    m12 = dataclasses.replace(m12, q_diag_per_s=np.concatenate([model.q_diag_per_s, [1e-10] * 3, [1e-4] * 3]))
    arrays = m12.arrays()
    x = np.concatenate([rng.standard_normal(3) * 0.05, rng.standard_normal(3) * 0.01, np.zeros(6)])
    p = np.diag([1e-3] * 3 + [1e-5] * 3 + [1e-5] * 3 + [4.0] * 3)
    q_ref = quat_from_axis_angle(rng.standard_normal(3), 0.7)
    t = 0.0
    for step in range(100):
        is_mag = step % 2 == 1
        t_next, temp = t + 0.05, 21.0
        c_ref = dcm_orb2b(q_ref)
        env = m12.environment(t + 0.025)
        x6, phi6 = k.propagate(x, 0.05, m12.max_step_s, c_ref, env, m12.inertia, m12.inertia_inv, m12.aero)
        phi = np.eye(12)
        phi[:6, :6] = phi6
        ekf = ExtendedKalmanFilter(12, 3)
        ekf.x, ekf.P = x6, phi @ p @ phi.T + np.diag(m12.q_diag_per_s * 0.05)  # the dense prediction
        if is_mag:
            b_orb = m12.field_orb_ut(t_next)
            hx, hj = measurement.mag_model(ekf.x, c_ref, b_orb, m12.mag_m_inv, m12.mag_x0_ut, 9)
            r = m12.r_mag
        else:
            drift = gyro_drift_rad_s(temp, m12.gyro_alpha, m12.gyro_ref_temp_degc)
            hx, hj = measurement.gyro_model(ekf.x, m12.gyro_a_inv, drift, 6)
            r = m12.r_gyro
        z = hx + rng.standard_normal(3) * np.sqrt(r) * 3.0  # innovations that move every state
        ekf.R = np.diag(r)
        ekf.update(z, HJacobian=lambda _x, hj=hj: hj, Hx=lambda _x, hx=hx: hx)  # filterpy: Joseph form
        x_ref, p_ref, q_ref_ref = k.reset_reference(ekf.x, ekf.P, q_ref)
        x, p, q_ref, _, _, _ = k.ekf_step(x, p, q_ref, t, t_next, is_mag, z, temp, arrays)
        np.testing.assert_allclose(x, x_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(p, p_ref, rtol=1e-7, atol=1e-16)
        np.testing.assert_allclose(q_ref, q_ref_ref, rtol=1e-12, atol=1e-12)
        t = t_next
    assert np.linalg.eigvalsh(p).min() > 0
