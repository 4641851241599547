"""Dead reckoning: integration of body-frame odometry into poses, and its corruption with noise.

Motion model (the one every module uses; see ``docs/architecture.md`` for the conventions).
Odometry row ``k`` ``[u, v, w, p, q, r]`` is the body-frame velocity (m/s) and body angular
rate (rad/s), held constant over ``dt_k = t[k] - t[k-1]``, that moves pose ``k-1`` to pose ``k``::

    R_k = R_{k-1} @ Exp([p, q, r]_k * dt_k)         (exact for a constant body rate)
    x_k = x_{k-1} + R_{k-1} @ [u, v, w]_k * dt_k     (velocity in the body frame at the interval start)

with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (:func:`auvgp_env.sim.geometry.rotation_matrix`) and ``Exp``
the SO(3) exponential. :func:`odometry_from_poses` is the exact inverse of
:func:`integrate_odometry`, so odometry computed from ground-truth poses integrates back to
them to rounding error. The rotation chain is a product of rotation matrices evaluated with a
parallel prefix scan (``log2(T)`` batched matrix products) and positions with a cumulative sum,
so nothing loops over time steps in Python.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.geometry import euler_rate_matrix, rotation_matrix, rpy_from_matrix, wrap_angle

# One closed-form SO(3) exp/log for the whole project (tested against scipy.linalg.expm there).
from auvgp_env.sim.se3 import so3_exp, so3_log

__all__ = [
    "DRNoise",
    "so3_exp",
    "so3_log",
    "propagate_poses",
    "integrate_odometry",
    "odometry_from_poses",
    "corrupt_odometry",
    "measure_depth_attitude",
    "corrupt_step",
    "euler_rates",
    "check_increasing_times",
]

# Largest rotation per time step that odometry_from_poses accepts: the log map loses accuracy
# as the angle approaches pi, and an AUV never turns that far in one ping period.
_MAX_STEP_ROTATION = 3.0  # rad


@dataclass(frozen=True)
class DRNoise:
    """Noise levels of the navigation sensors (all iid Gaussian, one draw per time step).

    Attributes:
        yaw_rate_std: std of the additive noise on the body yaw rate ``r`` (rad/s); the paper's
            Table I uses 0, 1e-3 and 2e-3.
        other_std: std of the noise on ``[u, v, w]`` (m/s) and ``[p, q]`` (rad/s), in that order.
            Zero by default, as in the paper, where only the yaw rate is corrupted.
        depth_std: std of the pressure-sensor depth measurement ``z`` (m).
        attitude_std: std of the IMU roll and pitch measurements (rad).
    """

    yaw_rate_std: float = 1e-3
    other_std: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    depth_std: float = 0.05
    attitude_std: float = 5e-4

    def __post_init__(self) -> None:
        other = tuple(float(s) for s in np.asarray(self.other_std, dtype=np.float64).reshape(-1))
        if len(other) != 5:
            raise ValueError(f"DRNoise.other_std needs 5 values (u, v, w, p, q std), got {len(other)}")
        object.__setattr__(self, "other_std", other)
        for name in ("yaw_rate_std", "depth_std", "attitude_std"):
            val = float(getattr(self, name))
            object.__setattr__(self, name, val)
        for name, val in [("yaw_rate_std", self.yaw_rate_std), ("depth_std", self.depth_std),
                          ("attitude_std", self.attitude_std)] + [("other_std", s) for s in other]:
            if not np.isfinite(val) or val < 0:
                raise ValueError(f"DRNoise.{name} must be a finite standard deviation >= 0, got {val}")

    @property
    def odometry_std(self) -> NDArray[np.float64]:
        """Noise std per odometry component ``[u, v, w, p, q, r]`` (m/s, rad/s), shape ``(6,)``."""
        return np.array([*self.other_std, self.yaw_rate_std])

    @property
    def sensor_std(self) -> NDArray[np.float64]:
        """Noise std of the ``[depth, roll, pitch]`` sensors (m, rad, rad), shape ``(3,)``."""
        return np.array([self.depth_std, self.attitude_std, self.attitude_std])

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (used in mission metadata)."""
        d = asdict(self)
        d["other_std"] = list(self.other_std)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DRNoise:
        """Inverse of :meth:`to_dict`."""
        kw: dict[str, Any] = {k: (tuple(v) if k == "other_std" else v) for k, v in d.items()}
        return cls(**kw)


def propagate_poses(poses: ArrayLike, odometry: ArrayLike, dt: ArrayLike) -> NDArray[np.float64]:
    """One step of the motion model, batched: poses ``(..., 6)`` moved by odometry ``(..., 6)`` over ``dt`` (s).

    This is the per-step form of :func:`integrate_odometry` (e.g. for propagating particles);
    ``dt`` broadcasts against the leading dimensions. Returns ``(..., 6)`` poses with yaw wrapped to ``[-pi, pi)``.
    """
    poses = np.asarray(poses, dtype=np.float64)
    odom = np.asarray(odometry, dtype=np.float64)
    if poses.shape[-1] != 6 or odom.shape[-1] != 6:
        raise ValueError(f"poses and odometry need last dimension 6, got {poses.shape} and {odom.shape}")
    dt = np.asarray(dt, dtype=np.float64)[..., None]
    R = rotation_matrix(poses[..., 3], poses[..., 4], poses[..., 5])
    R_new = R @ so3_exp(odom[..., 3:] * dt)
    # matmul broadcasts one odometry row against (J, 3, 3) particle rotations faster than einsum.
    xyz = poses[..., :3] + np.matmul(R, (odom[..., :3] * dt)[..., None])[..., 0]
    rpy = rpy_from_matrix(R_new)
    rpy[..., 2] = wrap_angle(rpy[..., 2])
    return np.concatenate([xyz, rpy], axis=-1)


def check_increasing_times(t: NDArray[np.float64], name: str = "times") -> None:
    """ValueError naming the first ping whose stamp ``t`` (s) does not increase (repeated or out of order)."""
    if t.size > 1:
        bad = ~(np.diff(t) > 0)
        if bad.any():
            k = int(np.argmax(bad)) + 1
            raise ValueError(
                f"{name} must be strictly increasing (s), but ping {k} has t = {float(t[k])!r} after {float(t[k - 1])!r} "
                "(a repeated or out-of-order stamp); sort the pings and drop the repeats first "
                "(auvgp_env.sim.faults.repair_stamps does both)"
            )


def _check_series(initial_pose: ArrayLike, odometry: ArrayLike, times: ArrayLike):
    pose0 = np.asarray(initial_pose, dtype=np.float64)
    odom = np.asarray(odometry, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)
    if pose0.shape != (6,):
        raise ValueError(f"initial_pose must have shape (6,) [x, y, z, roll, pitch, yaw], got {pose0.shape}")
    if odom.ndim != 2 or odom.shape[1] != 6:
        raise ValueError(f"odometry must have shape (T, 6) [u, v, w, p, q, r], got {odom.shape}")
    if t.shape != (odom.shape[0],):
        raise ValueError(f"times must have shape (T,) = ({odom.shape[0]},) matching odometry, got {t.shape}")
    check_increasing_times(t, "times")
    if not (np.all(np.isfinite(pose0)) and np.all(np.isfinite(odom)) and np.all(np.isfinite(t))):
        raise ValueError("initial_pose, odometry and times must be finite (no NaN/inf)")
    return pose0, odom, t


def _prefix_matmul(M: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inclusive prefix products ``M[0] @ M[1] @ ... @ M[k]`` for ``(T, 3, 3)`` (Hillis-Steele scan)."""
    out = M.copy()
    shift = 1
    n = out.shape[0]
    while shift < n:
        out[shift:] = out[:-shift] @ out[shift:]
        shift *= 2
    return out


def integrate_odometry(initial_pose: ArrayLike, odometry: ArrayLike, times: ArrayLike) -> NDArray[np.float64]:
    """Dead-reckoned poses ``(T, 6)`` (map frame) from odometry ``(T, 6)`` (body frame) and ``times`` ``(T,)`` (s).

    Row 0 of the output is ``initial_pose`` (yaw wrapped); row 0 of ``odometry`` is ignored
    (it is zero by convention). Exact inverse of :func:`odometry_from_poses`.
    """
    pose0, odom, t = _check_series(initial_pose, odometry, times)
    T = t.size
    out = np.empty((T, 6))
    out[0] = pose0
    out[0, 5] = wrap_angle(pose0[5])
    if T == 1:
        return out
    dt = np.diff(t)[:, None]
    chain = np.empty((T, 3, 3))
    chain[0] = rotation_matrix(out[0, 3], out[0, 4], out[0, 5])
    chain[1:] = so3_exp(odom[1:, 3:] * dt)
    R = _prefix_matmul(chain)  # R[k] = R_0 @ dR_1 @ ... @ dR_k
    steps = np.einsum("kij,kj->ki", R[:-1], odom[1:, :3] * dt)
    out[1:, :3] = pose0[:3] + np.cumsum(steps, axis=0)
    rpy = rpy_from_matrix(R[1:])
    out[1:, 3:5] = rpy[:, :2]
    out[1:, 5] = wrap_angle(rpy[:, 2])
    return out


def odometry_from_poses(poses: ArrayLike, times: ArrayLike) -> NDArray[np.float64]:
    """Body-frame odometry ``(T, 6)`` ``[u, v, w, p, q, r]`` that moves ``poses[k-1]`` to ``poses[k]`` over ``dt_k``.

    Exact inverse of :func:`integrate_odometry`; row 0 is zero. The rotation between two
    consecutive poses must stay below 3 rad.
    """
    P = np.asarray(poses, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 6:
        raise ValueError(f"poses must have shape (T, 6), got {P.shape}")
    _check_series(P[0] if len(P) else np.zeros(6), np.zeros_like(P), t)
    odom = np.zeros_like(P)
    if P.shape[0] < 2:
        return odom
    dt = np.diff(t)[:, None]
    R = rotation_matrix(P[:, 3], P[:, 4], P[:, 5])
    rel = np.swapaxes(R[:-1], -1, -2) @ R[1:]
    rv = so3_log(rel)
    ang = np.linalg.norm(rv, axis=-1)
    if np.any(ang > _MAX_STEP_ROTATION):
        k = int(np.argmax(ang)) + 1
        raise ValueError(
            f"pose {k} rotates {ang[k - 1]:.3f} rad from pose {k - 1} in one step; use a shorter "
            "time step (odometry is only defined for rotations below 3 rad per step)"
        )
    odom[1:, 3:] = rv / dt
    odom[1:, :3] = np.einsum("kji,kj->ki", R[:-1], np.diff(P[:, :3], axis=0)) / dt
    return odom


def corrupt_odometry(
    odometry: ArrayLike,
    rng: np.random.Generator,
    yaw_rate_std: float = 1e-3,
    other_std: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0),
) -> NDArray[np.float64]:
    """Odometry ``(T, 6)`` with iid Gaussian noise added per component and time step.

    Args:
        odometry: true odometry ``(T, 6)`` ``[u, v, w, p, q, r]`` (m/s, rad/s), body frame.
        rng: source of the noise.
        yaw_rate_std: std of the noise on ``r`` (rad/s), as the "DR iid yaw noise" of the paper.
        other_std: std of the noise on ``u, v, w`` (m/s) and ``p, q`` (rad/s).

    Row 0 stays zero (it moves nothing by convention).
    """
    odom = np.asarray(odometry, dtype=np.float64)
    if odom.ndim != 2 or odom.shape[1] != 6:
        raise ValueError(f"odometry must have shape (T, 6), got {odom.shape}")
    other = np.asarray(other_std, dtype=np.float64).reshape(-1)
    if other.size != 5:
        raise ValueError(f"other_std needs 5 values (u, v, w, p, q std), got {other.size}")
    std = np.concatenate([other, [float(yaw_rate_std)]])
    if not np.all(np.isfinite(std)) or np.any(std < 0):
        raise ValueError(f"noise standard deviations must be finite and >= 0, got {std.tolist()}")
    noisy = odom.copy()
    if odom.shape[0] > 1:
        noisy[1:] += rng.standard_normal((odom.shape[0] - 1, 6)) * std
    return noisy


def measure_depth_attitude(poses: ArrayLike, rng: np.random.Generator, noise: DRNoise) -> NDArray[np.float64]:
    """Depth and attitude measurements ``(..., 3)`` ``[z, roll, pitch]`` (m, rad) of true ``poses`` ``(..., 6)``.

    iid Gaussian noise of ``noise.sensor_std``, one ``(..., 3)`` draw from ``rng``.
    """
    P = np.asarray(poses, dtype=np.float64)
    return P[..., 2:5] + rng.standard_normal(P.shape[:-1] + (3,)) * noise.sensor_std


def corrupt_step(
    odometry_true: NDArray[np.float64], pose_true: NDArray[np.float64], noise: DRNoise, rng: np.random.Generator
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One time step of the navigation sensors: noisy odometry ``(6,)`` and ``[z, roll, pitch]`` ``(3,)``.

    The per-step form of :func:`corrupt_odometry` and :func:`measure_depth_attitude` for a
    vehicle stepped online: ``odometry_true`` ``(6,)`` body frame (m/s, rad/s) and ``pose_true``
    ``(6,)`` map frame at the end of the step. One draw of 9 normals from ``rng`` (6 odometry,
    then depth, roll, pitch), so the stream order is fixed.
    """
    e = rng.standard_normal(9)
    return odometry_true + e[:6] * noise.odometry_std, pose_true[2:5] + e[6:] * noise.sensor_std


def euler_rates(poses: ArrayLike, odometry: ArrayLike) -> NDArray[np.float64]:
    """Euler-angle rates ``(T, 3)`` (rad/s) ``[roll', pitch', yaw']`` implied by the body rates of ``odometry``.

    Uses :func:`auvgp_env.sim.geometry.euler_rate_matrix` at ``poses[k-1]`` for row ``k`` (a first-order
    view of the motion model, handy for linearised uncertainty propagation); row 0 is zero.
    """
    P = np.asarray(poses, dtype=np.float64)
    odom = np.asarray(odometry, dtype=np.float64)
    out = np.zeros((odom.shape[0], 3))
    if odom.shape[0] > 1:
        E = euler_rate_matrix(P[:-1, 3], P[:-1, 4])
        out[1:] = np.einsum("kij,kj->ki", E, odom[1:, 3:])
    return out
