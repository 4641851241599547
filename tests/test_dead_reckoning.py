"""Tests of auvgp_env.sim.dead_reckoning: the motion model, its inverse, and the yaw-rate noise."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from auvgp_env.sim.dead_reckoning import (
    DRNoise,
    corrupt_odometry,
    corrupt_step,
    euler_rates,
    integrate_odometry,
    measure_depth_attitude,
    odometry_from_poses,
    propagate_poses,
    so3_exp,
    so3_log,
)
from auvgp_env.sim.geometry import euler_rate_matrix, rotation_matrix, wrap_angle


def _random_poses(rng, T):
    P = np.zeros((T, 6))
    P[:, 0] = np.cumsum(rng.normal(1.5, 0.2, T))
    P[:, 1] = np.cumsum(rng.normal(0.0, 0.5, T))
    P[:, 2] = -30 + rng.normal(0, 0.5, T)
    P[:, 3] = rng.normal(0, 0.05, T)
    P[:, 4] = rng.normal(0, 0.1, T)
    P[:, 5] = wrap_angle(np.cumsum(rng.normal(0, 0.2, T)))
    return P


def _pose_err(a, b):
    d = a - b
    d[..., 3:] = wrap_angle(d[..., 3:])
    return np.abs(d)


def test_zero_noise_dr_reproduces_ground_truth():
    rng = np.random.default_rng(1)
    T = 3000
    t = np.cumsum(rng.uniform(0.5, 1.5, T))
    P = _random_poses(rng, T)
    odom = odometry_from_poses(P, t)
    assert np.all(odom[0] == 0.0)
    Q = integrate_odometry(P[0], odom, t)
    err = _pose_err(Q, P)
    # Required by the brief: <= 1e-9 m; rounding over 3000 steps leaves ~1e-12 m.
    assert err[:, :3].max() <= 1e-9
    assert err[:, 3:].max() <= 1e-12


@pytest.mark.portability
def test_step_function_matches_batch_integration():
    rng = np.random.default_rng(2)
    T = 200
    t = np.arange(T) * 1.0
    P = _random_poses(rng, T)
    odom = odometry_from_poses(P, t)
    Q = integrate_odometry(P[0], odom, t)
    s = P[0]
    for k in range(1, T):
        s = propagate_poses(s, odom[k], t[k] - t[k - 1])
    # Same model evaluated step by step vs prefix product: rounding only.
    assert _pose_err(s, Q[-1]).max() < 1e-10
    # Batched over particles: every row propagated identically.
    batch = propagate_poses(np.repeat(P[None, 5], 4, axis=0), np.repeat(odom[None, 6], 4, axis=0), 1.0)
    np.testing.assert_allclose(batch, np.repeat(Q[None, 6] * 0 + propagate_poses(P[5], odom[6], 1.0), 4, axis=0), atol=0)


def test_known_motion_straight_and_turning():
    # Constant forward speed 2 m/s and yaw rate 0.1 rad/s: exact circle of radius 20 m sampled by the chord model.
    T = 11
    t = np.arange(T) * 1.0
    odom = np.zeros((T, 6))
    odom[1:, 0] = 2.0
    odom[1:, 5] = 0.1
    P = integrate_odometry(np.zeros(6), odom, t)
    np.testing.assert_allclose(P[:, 5], wrap_angle(0.1 * np.arange(T)), atol=1e-14)
    # Position after step k: sum of 2 m chords along headings 0, 0.1, ..., 0.1 (k-1).
    k = np.arange(T)
    x = np.concatenate([[0.0], np.cumsum(2.0 * np.cos(0.1 * k[:-1]))])
    np.testing.assert_allclose(P[:, 0], x, atol=1e-12)


@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), st.floats(0.0, 3.0))
def test_so3_exp_log_round_trip(axis, angle):
    a = np.asarray(axis)
    n = np.linalg.norm(a)
    w = a / n * angle if n > 1e-6 else a  # angles up to 3 rad, the documented range of so3_log
    R = so3_exp(w)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-13)
    np.testing.assert_allclose(so3_log(R), w, atol=1e-10)


def test_euler_rates_agree_with_finite_difference_for_small_steps():
    rng = np.random.default_rng(3)
    T = 50
    t = np.arange(T) * 0.01
    P = np.zeros((T, 6))
    P[:, 3] = 0.1 * np.sin(t)
    P[:, 4] = 0.05 * np.cos(t)
    P[:, 5] = 0.3 * t
    odom = odometry_from_poses(P, t)
    er = euler_rates(P, odom)
    fd = np.diff(P[:, 3:], axis=0) / 0.01
    # First-order view of a 0.01 s step: agreement to O(dt * rate^2) ~ 1e-3 rad/s.
    np.testing.assert_allclose(er[1:], fd, atol=2e-3)
    assert euler_rate_matrix(0.0, 0.0).shape == (3, 3)
    assert rng is not None


def test_corrupt_only_yaw_by_default_and_row0_zero():
    rng = np.random.default_rng(0)
    odom = np.zeros((1001, 6))
    noisy = corrupt_odometry(odom, rng, yaw_rate_std=2e-3)
    assert np.all(noisy[0] == 0.0)
    assert np.all(noisy[:, :5] == 0.0)
    # 1000 draws: sample std within 10 % of 2e-3 (its relative standard error is ~2.2 %).
    assert np.std(noisy[1:, 5]) == pytest.approx(2e-3, rel=0.1)
    noisy2 = corrupt_odometry(odom, np.random.default_rng(0), 1e-3, other_std=(0.1, 0.1, 0.1, 0.01, 0.01))
    assert np.std(noisy2[1:, 0]) == pytest.approx(0.1, rel=0.1)


def test_drift_grows_with_yaw_noise():
    T = 600
    t = np.arange(T) * 1.0
    odom = np.zeros((T, 6))
    odom[1:, 0] = 1.5
    P = integrate_odometry(np.array([0, 0, -20, 0, 0, 0.0]), odom, t)
    drifts = {}
    for std in (0.0, 1e-3, 2e-3):
        d = []
        for seed in range(20):
            noisy = corrupt_odometry(odom, np.random.default_rng(seed), yaw_rate_std=std)
            Q = integrate_odometry(P[0], noisy, t)
            d.append(np.linalg.norm(Q[-1, :2] - P[-1, :2]))
        drifts[std] = np.mean(d)
    # Expected final drift ~ v * sigma * T^1.5 / sqrt(3) ~ 12 m at 1e-3 and twice that at 2e-3.
    assert drifts[0.0] < 1e-9
    assert drifts[2e-3] > 1.5 * drifts[1e-3] > 1.5 * 5.0


def test_bad_input():
    with pytest.raises(ValueError, match="strictly increasing"):
        integrate_odometry(np.zeros(6), np.zeros((3, 6)), np.array([0.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match=r"\(T, 6\)"):
        integrate_odometry(np.zeros(6), np.zeros((3, 5)), np.arange(3.0))
    with pytest.raises(ValueError, match="initial_pose"):
        integrate_odometry(np.zeros(5), np.zeros((3, 6)), np.arange(3.0))
    with pytest.raises(ValueError, match=">= 0"):
        corrupt_odometry(np.zeros((3, 6)), np.random.default_rng(0), yaw_rate_std=-1.0)
    with pytest.raises(ValueError, match="yaw_rate_std"):
        DRNoise(yaw_rate_std=-1e-3)
    with pytest.raises(ValueError, match="5 values"):
        DRNoise(other_std=(0.0, 0.0))
    P = np.zeros((2, 6))
    P[1, 3] = 3.1
    with pytest.raises(ValueError, match="rotates"):
        odometry_from_poses(P, np.arange(2.0))
    assert rotation_matrix(0, 0, 0).shape == (3, 3)


def test_drnoise_round_trip():
    n = DRNoise(yaw_rate_std=2e-3, other_std=(0.01, 0.0, 0.0, 1e-4, 1e-4), depth_std=0.1, attitude_std=1e-3)
    assert DRNoise.from_dict(n.to_dict()) == n


def test_noise_std_vectors_and_one_step_corruption():
    n = DRNoise(yaw_rate_std=2e-3, other_std=(0.1, 0.2, 0.3, 0.4, 0.5), depth_std=0.07, attitude_std=1e-3)
    assert n.odometry_std.tolist() == [0.1, 0.2, 0.3, 0.4, 0.5, 2e-3]
    assert n.sensor_std.tolist() == [0.07, 1e-3, 1e-3]
    odo, pose = np.arange(6.0), np.arange(6.0) + 10.0
    o, da = corrupt_step(odo, pose, n, np.random.default_rng(5))
    e = np.random.default_rng(5).standard_normal(9)  # one draw: 6 odometry, then depth/roll/pitch
    assert np.array_equal(o, odo + e[:6] * n.odometry_std)
    assert np.array_equal(da, pose[2:5] + e[6:] * n.sensor_std)


@pytest.mark.portability
def test_measure_depth_attitude_batch():
    n = DRNoise(depth_std=0.1, attitude_std=0.01)
    P = np.random.default_rng(0).normal(size=(7, 6))
    m = measure_depth_attitude(P, np.random.default_rng(2), n)
    want = P[:, 2:5] + np.random.default_rng(2).standard_normal((7, 3)) * n.sensor_std
    assert m.shape == (7, 3) and np.array_equal(m, want)


def test_non_increasing_stamps_name_the_ping_and_the_remedy():
    """Issue 16 (fault matrix): a repeated or out-of-order stamp was "times must be strictly
    increasing" with no ping named; the message now names the first bad ping and the repair."""
    with pytest.raises(ValueError, match=r"ping 2 has t = 1\.0 after 2\.0 .*repair_stamps"):
        integrate_odometry(np.zeros(6), np.zeros((4, 6)), np.array([0.0, 2.0, 1.0, 3.0]))
    with pytest.raises(ValueError, match=r"ping 3 has t = 2\.0 after 2\.0"):
        integrate_odometry(np.zeros(6), np.zeros((4, 6)), np.array([0.0, 1.0, 2.0, 2.0]))
