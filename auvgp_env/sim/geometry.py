"""Batched rigid-body geometry shared by the simulator, the uncertainty propagation and the filter.

Conventions (see ``docs/architecture.md``): map frame ENU with z up, poses
``[x, y, z, roll, pitch, yaw]`` in metres and radians, ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
All functions broadcast over leading dimensions and never loop in Python.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "wrap_angle",
    "rotation_matrix",
    "rpy_from_matrix",
    "pose_to_matrix",
    "matrix_to_pose",
    "transform_points",
    "georeference",
    "euler_rate_matrix",
]


def wrap_angle(a: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles (radians) to ``[-pi, pi)``."""
    a = np.asarray(a, dtype=np.float64)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def rotation_matrix(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (body → map), shape ``(..., 3, 3)``.

    Angles in radians; the three inputs broadcast against each other.
    """
    roll, pitch, yaw = np.broadcast_arrays(
        np.asarray(roll, dtype=np.float64),
        np.asarray(pitch, dtype=np.float64),
        np.asarray(yaw, dtype=np.float64),
    )
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    R = np.empty(roll.shape + (3, 3), dtype=np.float64)
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def rpy_from_matrix(R: ArrayLike) -> NDArray[np.float64]:
    """Inverse of :func:`rotation_matrix`: ``(..., 3, 3)`` → ``(..., 3)`` ``[roll, pitch, yaw]`` (rad).

    Pitch is returned in ``[-pi/2, pi/2]``; at the gimbal-lock singularity roll is set to 0.
    """
    R = np.asarray(R, dtype=np.float64)
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    # Near gimbal lock the roll/yaw split is arbitrary; fold all of it into yaw.
    lock = np.abs(R[..., 2, 0]) > 1.0 - 1e-12
    if np.any(lock):
        yaw = np.where(lock, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), yaw)
        roll = np.where(lock, 0.0, roll)
    return np.stack([roll, pitch, yaw], axis=-1)


def pose_to_matrix(pose: ArrayLike) -> NDArray[np.float64]:
    """Homogeneous transforms ``T_map_body`` ``(..., 4, 4)`` from poses ``(..., 6)``."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape[-1] != 6:
        raise ValueError(f"pose must have last dimension 6 [x, y, z, roll, pitch, yaw], got shape {pose.shape}")
    T = np.zeros(pose.shape[:-1] + (4, 4), dtype=np.float64)
    T[..., :3, :3] = rotation_matrix(pose[..., 3], pose[..., 4], pose[..., 5])
    T[..., :3, 3] = pose[..., :3]
    T[..., 3, 3] = 1.0
    return T


def matrix_to_pose(T: ArrayLike) -> NDArray[np.float64]:
    """Poses ``(..., 6)`` from homogeneous transforms ``(..., 4, 4)``."""
    T = np.asarray(T, dtype=np.float64)
    return np.concatenate([T[..., :3, 3], rpy_from_matrix(T[..., :3, :3])], axis=-1)


def transform_points(R: ArrayLike, t: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
    """Apply ``p' = R p + t`` with ``R`` ``(..., 3, 3)``, ``t`` ``(..., 3)`` to ``points`` ``(..., B, 3)``."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    # matmul against R^T broadcasts (J,3,3) with (1,B,3) 3-4x faster than the einsum form.
    return np.matmul(points, np.swapaxes(R, -1, -2)) + t[..., None, :]


def georeference(
    pose: ArrayLike,
    beams_sensor: ArrayLike,
    mount_xyz: ArrayLike = (0.0, 0.0, 0.0),
    mount_rpy: ArrayLike = (0.0, 0.0, 0.0),
) -> NDArray[np.float64]:
    """Beam end points in the map frame.

    Args:
        pose: vehicle poses ``(..., 6)`` in the map frame.
        beams_sensor: beam end points ``(..., B, 3)`` in the sensor frame (m); NaN beams stay NaN
            and inf beams (injected faults) become non-finite points, without a RuntimeWarning.
        mount_xyz: sensor origin in the body frame (m).
        mount_rpy: sensor orientation relative to the body (rad).

    Returns:
        ``(..., B, 3)`` points in the map frame (m).
    """
    pose = np.asarray(pose, dtype=np.float64)
    R_mount = rotation_matrix(*np.asarray(mount_rpy, dtype=np.float64))
    R = rotation_matrix(pose[..., 3], pose[..., 4], pose[..., 5])
    # inf * 0 inside the rotation is NaN by design here: a non-finite beam is dropped by its consumer.
    with np.errstate(invalid="ignore"):
        beams_body = np.asarray(beams_sensor, dtype=np.float64) @ R_mount.T + np.asarray(mount_xyz, dtype=np.float64)
        return transform_points(R, pose[..., :3], beams_body)


def euler_rate_matrix(roll: ArrayLike, pitch: ArrayLike) -> NDArray[np.float64]:
    """Matrix ``E`` with ``[roll, pitch, yaw]' = E @ [p, q, r]`` (body rates → Euler-angle rates).

    Shape ``(..., 3, 3)``; singular at pitch = ±pi/2, which AUVs never reach.
    """
    roll, pitch = np.broadcast_arrays(np.asarray(roll, dtype=np.float64), np.asarray(pitch, dtype=np.float64))
    sr, cr = np.sin(roll), np.cos(roll)
    tp, cp = np.tan(pitch), np.cos(pitch)
    E = np.zeros(roll.shape + (3, 3), dtype=np.float64)
    E[..., 0, 0] = 1.0
    E[..., 0, 1] = sr * tp
    E[..., 0, 2] = cr * tp
    E[..., 1, 1] = cr
    E[..., 1, 2] = -sr
    E[..., 2, 1] = sr / cp
    E[..., 2, 2] = cr / cp
    return E
