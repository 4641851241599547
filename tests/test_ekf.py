"""Tests of auvgp_env.uncertainty.ekf: Jacobians by finite differences, EKF covariance against Monte Carlo DR, bad input."""

import numpy as np
import pytest

from auvgp_env.sim.geometry import pose_to_matrix
from auvgp_env.sim.se3 import se3_log
from auvgp_env.uncertainty import ekf


def _state(rng):
    return np.r_[rng.normal(size=3) * 200.0, rng.normal(size=2) * 0.2, rng.uniform(-3, 3)]


def _odom(rng):
    return np.r_[1.5 + 0.2 * rng.normal(), 0.1 * rng.normal(size=2), 0.05 * rng.normal(size=3)]


def test_motion_model_is_the_dead_reckoning_model():
    dead_reckoning = pytest.importorskip("auvgp_env.sim.dead_reckoning")
    rng = np.random.default_rng(0)
    x = np.stack([_state(rng) for _ in range(50)])
    u = np.stack([_odom(rng) for _ in range(50)])
    ours = ekf.motion_model(x, u, 0.8)
    theirs = dead_reckoning.propagate_poses(x, u, 0.8)
    d = ours - theirs
    d[:, 5] = np.angle(np.exp(1j * d[:, 5]))  # same yaw up to the 2 pi wrapping
    assert np.abs(d).max() < 1e-12


@pytest.mark.parametrize("seed", range(5))
def test_motion_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    x, u, dt = _state(rng), _odom(rng), rng.uniform(0.2, 2.0)
    F, G = ekf.motion_jacobians(x, u, dt)
    h = 1e-6
    Fn = np.stack([(ekf.motion_model(x + h * e, u, dt) - ekf.motion_model(x - h * e, u, dt)) / (2 * h) for e in np.eye(6)], 1)
    Gn = np.stack([(ekf.motion_model(x, u + h * e, dt) - ekf.motion_model(x, u - h * e, dt)) / (2 * h) for e in np.eye(6)], 1)
    # central differences: truncation ~h^2 * |third derivative| and rounding ~eps*|x|/h ~ 1e-8 at |x| ~ 500 m
    np.testing.assert_allclose(F, Fn, atol=1e-7)
    np.testing.assert_allclose(G, Gn, atol=1e-7)


@pytest.mark.parametrize("seed", range(5))
def test_euler_to_twist_jacobian_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    x = _state(rng)
    T0inv = np.linalg.inv(pose_to_matrix(x))
    h = 1e-6
    Jn = np.stack(
        [(se3_log(pose_to_matrix(x + h * e) @ T0inv) - se3_log(pose_to_matrix(x - h * e) @ T0inv)) / (2 * h) for e in np.eye(6)],
        1,
    )
    np.testing.assert_allclose(ekf.euler_to_twist_jacobian(x), Jn, atol=1e-7)


def _straight_track(T=200, dt=1.0, yaw=0.3):
    t = np.arange(T) * dt
    odom = np.zeros((T, 6))
    odom[1:, 0] = 1.5
    odom[1:, 5] = 0.002  # a gentle turn
    pose0 = np.array([100.0, -50.0, -20.0, 0.01, -0.02, yaw])
    poses = np.empty((T, 6))
    poses[0] = pose0
    for k in range(1, T):
        poses[k] = ekf.motion_model(poses[k - 1], odom[k], dt)
    return t, odom, poses


def test_ekf_covariance_matches_monte_carlo_dead_reckoning():
    """P_T from the EKF vs the sample covariance of 4000 DR runs with iid odometry noise."""
    t, odom, poses = _straight_track()
    std = np.array([0.01, 0.01, 0.005, 1e-4, 1e-4, 2e-3])
    Q_c = np.diag(std**2)
    P = ekf.ekf_dr_state_covariance(poses, odom, t, Q_c)
    rng = np.random.default_rng(0)
    n = 4000
    x = np.broadcast_to(poses[0], (n, 6)).copy()
    for k in range(1, t.size):
        x = ekf.motion_model(x, odom[k] + rng.standard_normal((n, 6)) * std, t[k] - t[k - 1])
    S = np.cov(x.T)
    # sample covariance of 4000 draws: ~sqrt(2/4000) = 2.2 % relative noise per entry; linearisation
    # error is small at 2e-3 rad/s yaw noise (yaw std 0.03 rad at the end). Compare the dominant block.
    rel = np.linalg.norm(P[-1][:3, :3] - S[:3, :3]) / np.linalg.norm(S[:3, :3])
    assert rel < 0.08, rel
    assert abs(P[-1][5, 5] - S[5, 5]) / S[5, 5] < 0.08


def test_W_is_symmetric_psd_and_grows_with_time_and_yaw_noise():
    t, odom, poses = _straight_track()
    W1 = ekf.ekf_dr_covariance(poses, odom, t, ekf.odometry_noise_covariance(1e-3))
    W2 = ekf.ekf_dr_covariance(poses, odom, t, ekf.odometry_noise_covariance(2e-3))
    assert W1.shape == (t.size, 6, 6)
    np.testing.assert_array_equal(W1, np.swapaxes(W1, -1, -2))  # symmetrised as 0.5 (W + Wᵀ): exact
    assert np.linalg.eigvalsh(W1).min() > -1e-12 * np.abs(W1).max()
    tr = np.trace(W1[:, :2, :2], axis1=1, axis2=2)
    assert np.all(np.diff(tr) > 0)  # horizontal uncertainty grows monotonically under pure prediction
    assert np.trace(W2[-1, :2, :2]) > 3.0 * np.trace(W1[-1, :2, :2])  # ~t^3 sigma^2 drift: x4 for 2x noise


def test_process_noise_is_proportional_to_yaw_noise_with_floors():
    Q = ekf.odometry_noise_covariance(1e-3, factor=2.0)
    np.testing.assert_allclose(np.sqrt(np.diag(Q)), [1e-3, 1e-3, 1e-3, 1e-5, 1e-5, 2e-3])
    Q0 = ekf.odometry_noise_covariance(0.0)
    assert Q0[5, 5] == pytest.approx(1e-10)  # rate floor keeps W full rank for a noise-free mission
    with pytest.raises(ValueError, match=">= 0"):
        ekf.odometry_noise_covariance(-1.0)


def test_depth_attitude_update_bounds_z_roll_pitch():
    t, odom, poses = _straight_track()
    Q_c = np.diag([0.01, 0.01, 0.05, 1e-3, 1e-3, 1e-3]) ** 2
    P_pred = ekf.ekf_dr_state_covariance(poses, odom, t, Q_c)
    P_upd = ekf.ekf_dr_state_covariance(poses, odom, t, Q_c, depth_attitude_std=(0.05, 5e-4, 5e-4))
    assert P_upd[-1, 2, 2] <= 0.05**2 and P_upd[-1, 3, 3] <= (5e-4) ** 2
    assert P_pred[-1, 2, 2] > 10 * P_upd[-1, 2, 2]
    assert np.linalg.eigvalsh(P_upd).min() > -1e-15


def test_initial_covariance_and_bad_input():
    t, odom, poses = _straight_track(T=5)
    Q = ekf.odometry_noise_covariance(1e-3)
    P = ekf.ekf_dr_state_covariance(poses, odom, t, Q, P0=np.full(6, 0.5))
    np.testing.assert_allclose(P[0], 0.5 * np.eye(6))
    with pytest.raises(ValueError, match=r"odometry must have shape \(T, 6\)"):
        ekf.ekf_dr_covariance(poses, odom[:-1], t, Q)
    with pytest.raises(ValueError, match="strictly increasing"):
        ekf.ekf_dr_covariance(poses, odom, t[::-1], Q)
    bad = poses.copy()
    bad[2, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        ekf.ekf_dr_covariance(bad, odom, t, Q)
    with pytest.raises(ValueError, match="Q_c"):
        ekf.ekf_dr_covariance(poses, odom, t, np.eye(3))
    with pytest.raises(ValueError, match="positive semi-definite"):
        ekf.ekf_dr_covariance(poses, odom, t, -np.eye(6))
    with pytest.raises(ValueError, match="depth_attitude_std"):
        ekf.ekf_dr_covariance(poses, odom, t, Q, depth_attitude_std=(0.1, 0.0, 1.0))
