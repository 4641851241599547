"""Prediction step of the SVGP particle filter (Algorithm 1, line 3): odometry plus process noise.

Every particle is moved by the project's one motion model
(:func:`auvgp_env.sim.dead_reckoning.propagate_poses`: body-frame velocity ``[u, v, w]`` and body
rate ``[p, q, r]`` held over ``dt``), then perturbed by zero-mean Gaussian noise per degree of
freedom. Depth, roll and pitch are then replaced by the vehicle's own pressure sensor and IMU
readings plus a small per-particle noise, as in the paper: only ``x, y, yaw`` are estimated.

Process noise is a random walk: the std given per DoF is per square-root second, so a step of
``dt`` seconds adds variance ``std**2 * dt``; a ``dt = 0`` step adds none. At the paper's 1 Hz
ping rate the default yaw std 0.01 rad/sqrt(s) is the paper's yaw noise variance 1e-4 per step.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.dead_reckoning import propagate_poses
from auvgp_env.sim.geometry import wrap_angle

__all__ = ["MotionModel", "OdometryMotionModel", "DEFAULT_PROCESS_NOISE_STD", "DEFAULT_ATTITUDE_NOISE_STD"]

# x, y, z (m/sqrt(s)), roll, pitch, yaw (rad/sqrt(s)); z/roll/pitch are overwritten by the sensors.
DEFAULT_PROCESS_NOISE_STD: tuple[float, ...] = (0.1, 0.1, 0.0, 0.0, 0.0, 0.01)
# Per-particle noise on the measured depth (m), roll and pitch (rad).
DEFAULT_ATTITUDE_NOISE_STD: tuple[float, float, float] = (0.02, 5e-4, 5e-4)


@runtime_checkable
class MotionModel(Protocol):
    """The prediction step :class:`agents.particle_filter.ParticleFilter` needs (swap in your own).

    ``propagate`` moves ``(J, 6)`` map-frame particle poses ``[x, y, z, roll, pitch, yaw]`` by one
    odometry row ``[u, v, w, p, q, r]`` (m/s, rad/s) over ``dt`` seconds, drawing any noise from
    ``rng``; ``noise_scale`` multiplies the process-noise std (the filter's runtime knob) and
    ``depth_attitude`` is the measured ``[z (m), roll, pitch (rad)]`` or None. Returns new
    ``(J, 6)`` poses (angles wrapped to ``[-pi, pi)``).
    """

    def propagate(
        self,
        particles: ArrayLike,
        odometry: ArrayLike,
        dt: float,
        rng: np.random.Generator,
        noise_scale: float = 1.0,
        depth_attitude: ArrayLike | None = None,
    ) -> NDArray[np.float64]: ...


def _std_vector(value: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    if a.size == 1:
        a = np.full(n, float(a[0]))
    if a.shape != (n,):
        raise ValueError(f"{name} needs {n} standard deviations (or one for all), got shape {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"{name} must be finite standard deviations >= 0, got {a.tolist()}")
    return a


class OdometryMotionModel:
    """Odometry-driven particle predictor with per-DoF Gaussian random-walk noise.

    Args:
        process_noise_std: ``(6,)`` noise std per sqrt-second for ``[x, y, z]`` (m/sqrt(s)) and
            ``[roll, pitch, yaw]`` (rad/sqrt(s)), added in the map frame after the motion.
        attitude_noise_std: ``(3,)`` std of the per-particle noise added to the measured depth (m),
            roll and pitch (rad) when a ``depth_attitude`` reading is given to :meth:`propagate`.
    """

    def __init__(
        self,
        process_noise_std: ArrayLike = DEFAULT_PROCESS_NOISE_STD,
        attitude_noise_std: ArrayLike = DEFAULT_ATTITUDE_NOISE_STD,
    ) -> None:
        self.process_noise_std = _std_vector(process_noise_std, 6, "process_noise_std")
        self.attitude_noise_std = _std_vector(attitude_noise_std, 3, "attitude_noise_std")

    def propagate(
        self,
        particles: ArrayLike,
        odometry: ArrayLike,
        dt: float,
        rng: np.random.Generator,
        noise_scale: float = 1.0,
        depth_attitude: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """Move ``(J, 6)`` map-frame particle poses by one odometry row ``(6,)`` over ``dt`` (s).

        ``noise_scale`` multiplies the process-noise std (the runtime knob of the filter).
        With ``depth_attitude`` ``[z (m), roll, pitch (rad)]`` those three states are set to the
        measurement plus per-particle noise instead of being integrated. Returns new ``(J, 6)``
        poses with yaw wrapped to ``[-pi, pi)``.
        """
        p = np.asarray(particles, dtype=np.float64)
        odom = np.asarray(odometry, dtype=np.float64).reshape(-1)
        dt = float(dt)
        if p.ndim != 2 or p.shape[1] != 6:
            raise ValueError(f"particles must have shape (J, 6), got {p.shape}")
        if odom.shape != (6,) or not np.all(np.isfinite(odom)):
            raise ValueError(f"odometry must be 6 finite values [u, v, w, p, q, r], got {odom.tolist()}")
        if not np.isfinite(dt) or dt < 0:
            raise ValueError(f"dt must be a finite time step >= 0 (s), got {dt}")
        out = propagate_poses(p, odom, dt)
        std = self.process_noise_std * (float(noise_scale) * np.sqrt(dt))
        nz = std > 0
        if np.any(nz):
            out[:, nz] += rng.standard_normal((p.shape[0], int(nz.sum()))) * std[nz]
        if depth_attitude is not None:
            da = np.asarray(depth_attitude, dtype=np.float64).reshape(-1)
            if da.shape != (3,):
                raise ValueError(f"depth_attitude must be [z, roll, pitch], got shape {da.shape}")
            if np.all(np.isfinite(da)):
                out[:, 2:5] = da + rng.standard_normal((p.shape[0], 3)) * self.attitude_noise_std
            # A non-finite sensor reading keeps the integrated states (documented fallback).
        out[:, 3:6] = wrap_angle(out[:, 3:6])
        return out

    @staticmethod
    def names() -> Sequence[str]:
        """State names in pose order."""
        return ("x", "y", "z", "roll", "pitch", "yaw")
