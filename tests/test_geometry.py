"""Tests of the shared batched geometry (rotations, transforms, georeferencing)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from auvgp_env.sim.geometry import (
    euler_rate_matrix,
    georeference,
    matrix_to_pose,
    pose_to_matrix,
    rotation_matrix,
    rpy_from_matrix,
    transform_points,
    wrap_angle,
)

angles = st.floats(-np.pi, np.pi, allow_nan=False)
# Pitch away from ±pi/2, where roll and yaw are not separable (AUVs never get there).
pitches = st.floats(-1.5, 1.5, allow_nan=False)


def test_rotation_matches_scipy_intrinsic_zyx():
    rng = np.random.default_rng(0)
    rpy = rng.uniform(-np.pi, np.pi, size=(50, 3))
    rpy[:, 1] /= 2.0
    R = rotation_matrix(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    ref = Rotation.from_euler("ZYX", rpy[:, ::-1]).as_matrix()
    # Both are closed forms of the same product: only float64 round-off separates them.
    np.testing.assert_allclose(R, ref, atol=1e-14)


@given(angles, pitches, angles)
def test_rotation_is_orthonormal_and_round_trips(roll, pitch, yaw):
    R = rotation_matrix(roll, pitch, yaw)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    back = rpy_from_matrix(R)
    # Compare through the matrix: angles are unique only up to the 2pi wrap.
    np.testing.assert_allclose(rotation_matrix(*back), R, atol=1e-10)
    assert np.abs(wrap_angle(back - np.array([roll, pitch, yaw]))).max() < 1e-7


def test_gimbal_lock_gives_a_valid_decomposition():
    R = rotation_matrix(0.3, np.pi / 2, 1.0)
    back = rpy_from_matrix(R)
    assert back[0] == 0.0
    np.testing.assert_allclose(rotation_matrix(*back), R, atol=1e-9)


def test_pose_matrix_round_trip_and_shape_error():
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.normal(0, 100, (20, 3)), rng.uniform(-0.5, 0.5, (20, 2)), rng.uniform(-np.pi, np.pi, 20)])
    T = pose_to_matrix(poses)
    assert T.shape == (20, 4, 4)
    np.testing.assert_allclose(T[:, 3], np.tile([0, 0, 0, 1.0], (20, 1)))
    np.testing.assert_allclose(matrix_to_pose(T), poses, atol=1e-12)
    with pytest.raises(ValueError, match="last dimension 6"):
        pose_to_matrix(np.zeros((3, 5)))


def test_transform_points_broadcasts_particles_against_one_ping():
    rng = np.random.default_rng(2)
    R = rotation_matrix(*rng.uniform(-1, 1, (3, 7)))  # (7, 3, 3)
    t = rng.normal(size=(7, 3))
    pts = rng.normal(size=(1, 5, 3))
    out = transform_points(R, t, pts)
    assert out.shape == (7, 5, 3)
    ref = np.stack([[R[j] @ p + t[j] for p in pts[0]] for j in range(7)])
    np.testing.assert_allclose(out, ref, atol=1e-12)


def test_georeference_applies_mount_then_pose():
    # Sensor 1 m forward and rolled 90 deg to port; vehicle heading north at (10, 20, -5).
    pose = np.array([10.0, 20.0, -5.0, 0.0, 0.0, np.pi / 2])
    beam = np.array([[[0.0, 0.0, -10.0]]])  # 10 m along the sensor's -z
    p = georeference(pose[None], beam, mount_xyz=(1.0, 0.0, 0.0), mount_rpy=(np.pi / 2, 0.0, 0.0))
    # Rolled sensor: its -z is the body's +y (port); body +y with yaw 90 deg is map -x.
    # Mount offset 1 m forward = map +y.
    np.testing.assert_allclose(p[0, 0], [10.0 - 10.0, 21.0, -5.0], atol=1e-12)
    nan_beam = np.full((1, 1, 3), np.nan)
    assert np.isnan(georeference(pose[None], nan_beam)).all()


def test_euler_rate_matrix_matches_finite_difference():
    rng = np.random.default_rng(3)
    for _ in range(10):
        rpy = rng.uniform(-0.6, 0.6, 3)
        omega = rng.normal(size=3)  # body rates (rad/s)
        h = 1e-6
        R = rotation_matrix(*rpy)
        # Body-rate kinematics: R' = R [omega]_x.
        W = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
        R_next = R @ (np.eye(3) + h * W)
        U, _, Vt = np.linalg.svd(R_next)
        rates_fd = (rpy_from_matrix(U @ Vt) - rpy) / h
        # First-order finite difference with h = 1e-6: error O(h) ~ 1e-6.
        np.testing.assert_allclose(euler_rate_matrix(rpy[0], rpy[1]) @ omega, rates_fd, atol=1e-5)


def test_wrap_angle_range():
    a = np.linspace(-20, 20, 1001)
    w = wrap_angle(a)
    assert w.min() >= -np.pi and w.max() < np.pi
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
