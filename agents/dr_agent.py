"""``DeadReckoningAgent``: the no-map baseline (the vehicle's own dead reckoning)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.base import Observation
from auvgp_env.sim.dead_reckoning import propagate_poses

__all__ = ["DeadReckoningAgent"]


class DeadReckoningAgent:
    """Reports dead reckoning, with no map and no uncertainty model.

    ``reset(pose)`` with a ``(6,)`` pose integrates the observed odometry from that pose (the
    baseline started from the same initial estimate as a filter); ``reset(observation)`` or
    ``reset()`` follows the observation's ``dr_pose`` (the vehicle's own DR). Depth, roll and
    pitch are taken from ``depth_attitude`` when integrating. ``covariance`` is all zeros: DR
    carries no uncertainty estimate here.
    """

    def __init__(self) -> None:
        self._pose = np.zeros(6)
        self._integrate = False

    def reset(self, initial: ArrayLike | Observation | None = None, seed: int | None = None) -> None:
        """Start from a pose ``(6,)`` (integrate odometry) or follow ``dr_pose`` (observation / None).

        ``seed`` is accepted for the Agent interface; the agent is deterministic.
        """
        if initial is None or isinstance(initial, dict):
            self._integrate = False
            self._pose = np.zeros(6) if initial is None else np.asarray(initial["dr_pose"], dtype=np.float64).copy()
            return
        p = np.asarray(initial, dtype=np.float64).reshape(-1)
        if p.shape != (6,) or not np.all(np.isfinite(p)):
            raise ValueError(f"initial pose must be 6 finite values [x, y, z, roll, pitch, yaw], got {p.tolist()}")
        self._pose = p.copy()
        self._integrate = True

    def act(self, observation: Observation) -> NDArray[np.float64]:
        """Advance one step; returns ``[x, y, yaw]`` (m, rad, map frame)."""
        if self._integrate:
            dt = float(np.asarray(observation["dt"]).reshape(-1)[0])
            p = propagate_poses(self._pose, np.asarray(observation["odometry"], dtype=np.float64), dt)
            da = np.asarray(observation.get("depth_attitude", p[2:5]), dtype=np.float64)
            if np.all(np.isfinite(da)):
                p[2:5] = da
            self._pose = p
        else:
            self._pose = np.asarray(observation["dr_pose"], dtype=np.float64).copy()
        return self._pose[[0, 1, 5]].copy()

    @property
    def estimate(self) -> NDArray[np.float64]:
        """Current DR pose ``(6,)`` (map frame)."""
        return self._pose.copy()

    @property
    def covariance(self) -> NDArray[np.float64]:
        """``(6, 6)`` zeros (no uncertainty model)."""
        return np.zeros((6, 6))
