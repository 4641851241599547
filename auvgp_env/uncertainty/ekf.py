"""Dead-reckoning covariance: EKF prediction over the 6-DoF motion model driven by odometry.

The paper (Sec. IV, experimental setup) approximates the vehicle's localisation uncertainty
with "an EKF with a 6 DOF point-mass motion model, using as inputs the AUV velocities", and
adapts its process noise to the yaw-noise level of the mission. This module does exactly that
for the motion model of :mod:`auvgp_env.sim.dead_reckoning` (``docs/architecture.md``)::

    x_k = x_{k-1} + R(a_{k-1}) [u, v, w]_k dt_k
    R(a_k) = R(a_{k-1}) Exp([p, q, r]_k dt_k)

on the Euler state ``s = [x, y, z, roll, pitch, yaw]`` (map frame, m and rad). The odometry
noise is iid per time step with covariance ``Q_c = diag(std^2)`` of ``[u, v, w, p, q, r]``
(m/s, rad/s) and the covariance is propagated with ``P_k = F P_{k-1} F^T + G Q_c G^T``,
``F = ds_k/ds_{k-1}``, ``G = ds_k/du_k`` in closed form (:func:`motion_jacobians`). Optionally
the absolute depth and roll/pitch sensors update ``P`` (they bound those components, as on a
real AUV). Finally ``P_k`` is mapped to the covariance ``W_k`` of the left SE(3) perturbation
``xi = [rho; phi]`` (``T = exp(xi^) T_bar``) with the exact first-order Jacobian
:func:`euler_to_twist_jacobian`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.dead_reckoning import check_increasing_times
from auvgp_env.sim.geometry import euler_rate_matrix, rotation_matrix, rpy_from_matrix
from auvgp_env.sim.se3 import skew, so3_exp, so3_left_jacobian

__all__ = [
    "odometry_noise_covariance",
    "motion_model",
    "motion_jacobians",
    "map_rate_matrix",
    "euler_to_twist_jacobian",
    "ekf_dr_state_covariance",
    "ekf_dr_covariance",
]

# Default floors on the odometry noise of the components the mission does not corrupt: a
# DVL's ~1 mm/s velocity noise and a tactical IMU's ~1e-5 rad/s rate noise. They keep W full
# rank (so its Cholesky factor exists) without changing the yaw-driven drift noticeably.
DEFAULT_VELOCITY_FLOOR = 1e-3  # m/s
DEFAULT_RATE_FLOOR = 1e-5  # rad/s


def odometry_noise_covariance(
    yaw_rate_std: float,
    factor: float = 1.0,
    velocity_std: float | Sequence[float] | NDArray[np.float64] = DEFAULT_VELOCITY_FLOOR,
    rate_std: float | Sequence[float] | NDArray[np.float64] = DEFAULT_RATE_FLOOR,
) -> NDArray[np.float64]:
    """Per-step odometry noise covariance ``Q_c`` ``(6, 6)`` of ``[u, v, w, p, q, r]``.

    Args:
        yaw_rate_std: yaw-rate noise std of the mission (rad/s), e.g. ``DRNoise.yaw_rate_std``.
        factor: multiplier on ``yaw_rate_std`` (the paper adapts ``W`` proportionally to the
            yaw noise; ``factor`` is that proportionality constant).
        velocity_std: std of ``u, v, w`` (m/s), one value or three.
        rate_std: std of ``p, q`` (rad/s), one value or two; also a floor on the yaw-rate std so
            that a noise-free mission still gets a (tiny) full-rank ``W``.
    """
    vel = np.broadcast_to(np.asarray(velocity_std, dtype=np.float64), (3,))
    rates = np.broadcast_to(np.asarray(rate_std, dtype=np.float64), (2,))
    yaw = float(yaw_rate_std) * float(factor)
    if not (np.isfinite(yaw) and yaw >= 0 and float(yaw_rate_std) >= 0 and float(factor) >= 0):
        raise ValueError(f"yaw_rate_std (rad/s) and factor must be finite and >= 0, got {yaw_rate_std}, {factor}")
    std = np.concatenate([vel, rates, [max(yaw, float(rates.min()))]])
    if not np.all(np.isfinite(std)) or np.any(std < 0):
        raise ValueError(f"odometry noise standard deviations must be finite and >= 0, got {std.tolist()}")
    return np.diag(std**2)


def motion_model(pose: ArrayLike, odometry: ArrayLike, dt: ArrayLike) -> NDArray[np.float64]:
    """One step of the motion model on Euler states ``(..., 6)`` (no angle wrapping), batched.

    Same model as :func:`auvgp_env.sim.dead_reckoning.propagate_poses`; kept here so that the
    Jacobians below can be checked against it by finite differences.
    """
    pose = np.asarray(pose, dtype=np.float64)
    odom = np.asarray(odometry, dtype=np.float64)
    dt = np.asarray(dt, dtype=np.float64)[..., None]
    R = rotation_matrix(pose[..., 3], pose[..., 4], pose[..., 5])
    xyz = pose[..., :3] + np.einsum("...ij,...j->...i", R, odom[..., :3] * dt)
    rpy = rpy_from_matrix(R @ so3_exp(odom[..., 3:] * dt))
    # Keep yaw continuous with the input so finite differences and linearisation never see a 2 pi jump.
    rpy[..., 2] = pose[..., 5] + np.angle(np.exp(1j * (rpy[..., 2] - pose[..., 5])))
    return np.concatenate([xyz, rpy], axis=-1)


def map_rate_matrix(rpy: ArrayLike) -> NDArray[np.float64]:
    """``N(a)`` ``(..., 3, 3)`` with map-frame angular velocity ``omega = N(a) a'`` for ``R = Rz Ry Rx``.

    Equivalently, ``R(a + da) = exp((N(a) da)^) R(a)`` to first order (left perturbation).
    Columns: ``Rz(yaw) Ry(pitch) e_x``, ``Rz(yaw) e_y``, ``e_z``.
    """
    rpy = np.asarray(rpy, dtype=np.float64)
    p, y = rpy[..., 1], rpy[..., 2]
    cp, sp, cy, sy = np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    N = np.zeros(rpy.shape[:-1] + (3, 3))
    N[..., 0, 0] = cy * cp
    N[..., 1, 0] = sy * cp
    N[..., 2, 0] = -sp
    N[..., 0, 1] = -sy
    N[..., 1, 1] = cy
    N[..., 2, 2] = 1.0
    return N


def _right_jacobian_so3(phi: NDArray[np.float64]) -> NDArray[np.float64]:
    """Right Jacobian of SO(3): ``Exp(phi + d) = Exp(phi) Exp(J_r d)`` to first order."""
    return so3_left_jacobian(-phi)


def motion_jacobians(
    pose_prev: ArrayLike, odometry: ArrayLike, dt: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Jacobians ``F = ds_k/ds_{k-1}`` and ``G = ds_k/du_k`` ``(..., 6, 6)`` of :func:`motion_model`.

    Derivation (left perturbations, ``phi = N(a) da``): ``d(R v dt) = -(R v dt)^ N(a) da`` and
    ``dR_k = exp((N(a) da)^) R_k`` give ``F_xa = -(R v dt)^ N(a)``, ``F_aa = N(a_k)^-1 N(a)``; an
    odometry error moves ``x`` by ``R dt du_v`` and rotates ``R_k`` on the right by
    ``J_r(omega dt) dt du_w``, i.e. ``da_k = E(a_k) J_r dt du_w`` with ``E = N^-1 R`` the
    body-rate → Euler-rate matrix.
    """
    pose_prev = np.asarray(pose_prev, dtype=np.float64)
    odom = np.asarray(odometry, dtype=np.float64)
    dt = np.broadcast_to(np.asarray(dt, dtype=np.float64), pose_prev.shape[:-1])
    pose_next = motion_model(pose_prev, odom, dt)
    R = rotation_matrix(pose_prev[..., 3], pose_prev[..., 4], pose_prev[..., 5])
    N0 = map_rate_matrix(pose_prev[..., 3:])
    N1 = map_rate_matrix(pose_next[..., 3:])
    step = np.einsum("...ij,...j->...i", R, odom[..., :3]) * dt[..., None]
    shape = pose_prev.shape[:-1] + (6, 6)
    F = np.zeros(shape)
    F[..., :3, :3] = np.eye(3)
    F[..., :3, 3:] = -skew(step) @ N0
    F[..., 3:, 3:] = np.linalg.solve(N1, N0)
    G = np.zeros(shape)
    G[..., :3, :3] = R * dt[..., None, None]
    E1 = euler_rate_matrix(pose_next[..., 3], pose_next[..., 4])
    G[..., 3:, 3:] = E1 @ _right_jacobian_so3(odom[..., 3:] * dt[..., None]) * dt[..., None, None]
    return F, G


def euler_to_twist_jacobian(pose: ArrayLike) -> NDArray[np.float64]:
    """Exact first-order Jacobian ``d xi / d s`` ``(..., 6, 6)`` at the Euler state ``pose``.

    With ``T(s) = [[R(a), x], [0, 1]]`` and the left perturbation ``T(s + ds) = exp(xi^) T(s)``:
    ``phi = N(a) da`` and ``rho = dx + x^ N(a) da`` (the rotation of the map frame about its
    origin also moves the vehicle), so ``J = [[I, x^ N], [0, N]]``.
    """
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape[-1] != 6:
        raise ValueError(f"pose must have last dimension 6, got shape {pose.shape}")
    N = map_rate_matrix(pose[..., 3:])
    J = np.zeros(pose.shape[:-1] + (6, 6))
    J[..., :3, :3] = np.eye(3)
    J[..., :3, 3:] = skew(pose[..., :3]) @ N
    J[..., 3:, 3:] = N
    return J


def _check_inputs(
    poses_in: ArrayLike, odometry: ArrayLike, t_in: ArrayLike, Q_in: ArrayLike, P0_in: ArrayLike | None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The EKF inputs as float arrays, shapes checked; ``Q_c`` and ``P0`` as ``(6, 6)`` matrices."""
    poses = np.asarray(poses_in, dtype=np.float64)
    odom = np.asarray(odometry, dtype=np.float64)
    t = np.asarray(t_in, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 6:
        raise ValueError(f"poses_dr must have shape (T, 6) [x, y, z, roll, pitch, yaw], got {poses.shape}")
    T = poses.shape[0]
    if odom.shape != (T, 6):
        raise ValueError(f"odometry must have shape (T, 6) = ({T}, 6) like poses_dr, got {odom.shape}")
    if t.shape != (T,):
        raise ValueError(f"t must have shape (T,) = ({T},) like poses_dr, got {t.shape}")
    check_increasing_times(t, "t")
    if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(odom)) and np.all(np.isfinite(t))):
        raise ValueError("poses_dr, odometry and t must be finite (no NaN/inf)")
    Q_c = np.asarray(Q_in, dtype=np.float64)
    if Q_c.shape == (6,):
        Q_c = np.diag(Q_c)
    if Q_c.shape != (6, 6):
        raise ValueError(f"Q_c must be a (6, 6) covariance (or 6 variances) of [u, v, w, p, q, r], got {Q_c.shape}")
    if np.linalg.eigvalsh(0.5 * (Q_c + Q_c.T)).min() < -1e-12 * max(np.abs(Q_c).max(), 1e-300):
        raise ValueError("Q_c must be positive semi-definite")
    P0 = np.zeros((6, 6)) if P0_in is None else np.asarray(P0_in, dtype=np.float64)
    if P0.shape == (6,):
        P0 = np.diag(P0)
    if P0.shape != (6, 6):
        raise ValueError(f"P0 must be a (6, 6) covariance (or 6 variances) of the initial pose, got {P0.shape}")
    return poses, odom, t, Q_c, P0


def ekf_dr_state_covariance(
    poses_dr: ArrayLike,
    odometry: ArrayLike,
    t: ArrayLike,
    Q_c: ArrayLike,
    P0: ArrayLike | None = None,
    depth_attitude_std: Sequence[float] | None = None,
) -> NDArray[np.float64]:
    """EKF covariance ``P_k`` ``(T, 6, 6)`` of the Euler state ``[x, y, z, roll, pitch, yaw]`` (m, rad).

    Args:
        poses_dr: dead-reckoned poses ``(T, 6)`` (map frame), the linearisation points.
        odometry: measured odometry ``(T, 6)``; row ``k`` moves pose ``k-1`` to ``k``.
        t: ping times ``(T,)`` (s), strictly increasing.
        Q_c: per-step odometry noise covariance ``(6, 6)`` (or its 6 variances), see
            :func:`odometry_noise_covariance`.
        P0: covariance of the first pose ``(6, 6)`` (or 6 variances); zero by default.
        depth_attitude_std: ``(sigma_z m, sigma_roll rad, sigma_pitch rad)`` of absolute depth and
            attitude sensors; if given, every step is followed by a Kalman update on those three
            components (Joseph form). ``None``: prediction only, as in the paper.

    The time recursion is sequential by nature; all Jacobians are built batched beforehand so
    the loop does only three ``6x6`` products per step.
    """
    poses, odom, t, Q_c, P0 = _check_inputs(poses_dr, odometry, t, Q_c, P0)
    T = poses.shape[0]
    P = np.empty((T, 6, 6))
    P[0] = 0.5 * (P0 + P0.T)
    if T == 1:
        return P
    F, G = motion_jacobians(poses[:-1], odom[1:], np.diff(t))
    GQG = G @ Q_c @ np.swapaxes(G, -1, -2)
    if depth_attitude_std is not None:
        s = np.asarray(depth_attitude_std, dtype=np.float64).reshape(-1)
        if s.size != 3 or not np.all(np.isfinite(s)) or np.any(s <= 0):
            raise ValueError(f"depth_attitude_std must be 3 positive stds (z m, roll rad, pitch rad), got {s.tolist()}")
        idx = np.array([2, 3, 4])
        Rm = np.diag(s**2)
        eye = np.eye(6)
        H = eye[idx]
    Pk = P[0]
    for k in range(1, T):
        Pk = F[k - 1] @ Pk @ F[k - 1].T + GQG[k - 1]
        if depth_attitude_std is not None:
            S = Pk[np.ix_(idx, idx)] + Rm
            K = np.linalg.solve(S, Pk[idx]).T  # P H^T S^-1 (S symmetric)
            IKH = eye - K @ H
            Pk = IKH @ Pk @ IKH.T + K @ Rm @ K.T
        Pk = 0.5 * (Pk + Pk.T)
        P[k] = Pk
    return P


def ekf_dr_covariance(
    poses_dr: ArrayLike,
    odometry: ArrayLike,
    t: ArrayLike,
    Q_c: ArrayLike,
    P0: ArrayLike | None = None,
    depth_attitude_std: Sequence[float] | None = None,
) -> NDArray[np.float64]:
    """Covariance ``W_t`` ``(T, 6, 6)`` of the left SE(3) perturbation ``xi = [rho (m); phi (rad)]`` per ping.

    ``W_t = J_t P_t J_t^T`` with ``P_t`` from :func:`ekf_dr_state_covariance` (same arguments) and
    ``J_t`` = :func:`euler_to_twist_jacobian` at ``poses_dr[t]``; ``T_t = exp(xi^) T(poses_dr[t])``,
    ``xi ~ N(0, W_t)`` is the pose distribution the sigma-point propagation uses.
    """
    P = ekf_dr_state_covariance(poses_dr, odometry, t, Q_c, P0, depth_attitude_std)
    J = euler_to_twist_jacobian(np.asarray(poses_dr, dtype=np.float64))
    W = J @ P @ np.swapaxes(J, -1, -2)
    return 0.5 * (W + np.swapaxes(W, -1, -2))
