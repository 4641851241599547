"""Tests of agents.motion_model: kinematics, process-noise statistics, sensor overwrite, validation."""

import numpy as np
import pytest

from agents.motion_model import OdometryMotionModel
from auvgp_env.sim.dead_reckoning import propagate_poses


def _still(n=1, yaw=0.0):
    p = np.zeros((n, 6))
    p[:, 2] = -20.0
    p[:, 5] = yaw
    return p


@pytest.mark.parametrize("yaw, expect", [(0.0, (2.0, 0.0)), (np.pi / 2, (0.0, 2.0)), (np.pi, (-2.0, 0.0))])
def test_noise_free_forward_motion_follows_heading(yaw, expect):
    mm = OdometryMotionModel(np.zeros(6), np.zeros(3))
    out = mm.propagate(_still(3, yaw), [1.0, 0, 0, 0, 0, 0], 2.0, np.random.default_rng(0))
    np.testing.assert_allclose(out[:, :2], np.tile(expect, (3, 1)), atol=1e-12)  # exact trig up to rounding
    np.testing.assert_allclose(out[:, 2], -20.0, atol=1e-12)


def test_noise_free_matches_the_project_motion_model():
    rng = np.random.default_rng(4)
    p = rng.normal(size=(50, 6)) * [10, 10, 5, 0.05, 0.05, 2]
    odom = np.array([1.2, 0.1, -0.05, 0.01, -0.02, 0.05])
    out = OdometryMotionModel(np.zeros(6), np.zeros(3)).propagate(p, odom, 0.7, rng)
    ref = propagate_poses(p, odom, 0.7)
    np.testing.assert_allclose(out, ref, atol=1e-12)


def test_process_noise_is_a_random_walk_in_dt():
    std = np.array([0.1, 0.2, 0.0, 0.0, 0.0, 0.01])
    mm = OdometryMotionModel(std, np.zeros(3))
    J, dt = 40000, 4.0
    out = mm.propagate(_still(J), np.zeros(6), dt, np.random.default_rng(1), noise_scale=1.5)
    got = out.std(axis=0)
    want = std * 1.5 * np.sqrt(dt)
    # The sample std of 40000 Gaussians has relative std 1/sqrt(2J) = 0.35 %; 3 % is > 8 of those.
    np.testing.assert_allclose(got[[0, 1, 5]], want[[0, 1, 5]], rtol=0.03)
    assert np.all(got[[2, 3, 4]] == 0.0)


def test_zero_dt_adds_no_noise():
    mm = OdometryMotionModel()
    p = _still(100)
    out = mm.propagate(p, np.zeros(6), 0.0, np.random.default_rng(0))
    # Zero angles: an identity rotation and atan2/asin of exact 0 and 1, zero noise; exact in any libm.
    np.testing.assert_array_equal(out, p)


def test_depth_attitude_replaces_the_integrated_states():
    mm = OdometryMotionModel(np.zeros(6), (0.02, 1e-3, 1e-3))
    out = mm.propagate(_still(20000), [1, 0, 0.5, 0.1, 0.1, 0], 1.0, np.random.default_rng(2),
                       depth_attitude=[-33.0, 0.01, -0.02])
    # Means of 20000 draws have std 0.02/141 = 1.4e-4 m and 7e-6 rad; 10x that as tolerance.
    err = np.abs(out[:, 2:5].mean(axis=0) - [-33.0, 0.01, -0.02])
    assert np.all(err < [1.5e-3, 7e-5, 7e-5]), err
    np.testing.assert_allclose(out[:, 2:5].std(axis=0), [0.02, 1e-3, 1e-3], rtol=0.05)


def test_yaw_stays_wrapped():
    mm = OdometryMotionModel(np.zeros(6), np.zeros(3))
    out = mm.propagate(_still(5, np.pi - 0.01), [0, 0, 0, 0, 0, 0.1], 1.0, np.random.default_rng(0))
    assert np.all((out[:, 5] >= -np.pi) & (out[:, 5] < np.pi))
    np.testing.assert_allclose(out[:, 5], -np.pi + 0.09, atol=1e-12)


def test_same_seed_same_particles():
    mm = OdometryMotionModel()
    a = mm.propagate(_still(64), [1, 0, 0, 0, 0, 0.01], 1.0, np.random.default_rng(9))
    b = mm.propagate(_still(64), [1, 0, 0, 0, 0, 0.01], 1.0, np.random.default_rng(9))
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("kwargs, match", [
    (dict(odometry=[np.nan, 0, 0, 0, 0, 0], dt=1.0), "odometry"),
    (dict(odometry=[0, 0, 0], dt=1.0), "odometry"),
    (dict(odometry=np.zeros(6), dt=-1.0), "dt"),
    (dict(odometry=np.zeros(6), dt=np.inf), "dt"),
])
def test_bad_input_raises(kwargs, match):
    with pytest.raises(ValueError, match=match):
        OdometryMotionModel().propagate(_still(3), rng=np.random.default_rng(0), **kwargs)


def test_bad_noise_settings_raise():
    with pytest.raises(ValueError, match="process_noise_std"):
        OdometryMotionModel([-1.0, 0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="attitude_noise_std"):
        OdometryMotionModel(attitude_noise_std=[0.1, 0.1])
    with pytest.raises(ValueError, match="particles"):
        OdometryMotionModel().propagate(np.zeros((3, 5)), np.zeros(6), 1.0, np.random.default_rng(0))
