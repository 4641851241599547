"""The agent interface and the per-step observation shared by the localizers and the environments.

One observation is what the vehicle knows at ping ``k`` (``docs/architecture.md`` conventions):

========================  =======  ==========================================================
key                       shape    meaning
========================  =======  ==========================================================
``"odometry"``            (6,)     ``[u, v, w, p, q, r]`` measured body velocity (m/s) and rate
                                   (rad/s) that moved the vehicle from ping k-1 to ping k
``"dt"``                  (1,)     ``t[k] - t[k-1]`` (s); 0 at k = 0
``"beams"``               (B, 3)   beam end points in the sensor frame (m); invalid beams are 0
``"valid"``               (B,)     1.0 for a beam with a return, 0.0 otherwise
``"depth_attitude"``      (3,)     measured ``[z (m), roll (rad), pitch (rad)]``
``"dr_pose"``             (6,)     the vehicle's dead-reckoned pose (map frame)
========================  =======  ==========================================================

All arrays are float64 and finite, so they can be fed to a Gymnasium ``Dict`` space as is.
``act(observation)`` returns the agent's estimate ``[x (m), y (m), yaw (rad)]`` in the map frame.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Protocol, TypedDict, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.mission import Mission

__all__ = ["Observation", "Agent", "observations_from_mission", "swath_subsample", "OBSERVATION_KEYS"]

OBSERVATION_KEYS = ("odometry", "dt", "beams", "valid", "depth_attitude", "dr_pose")


class Observation(TypedDict):
    """One step's observation (see the module docstring for shapes, units and frames)."""

    odometry: NDArray[np.float64]
    dt: NDArray[np.float64]
    beams: NDArray[np.float64]
    valid: NDArray[np.float64]
    depth_attitude: NDArray[np.float64]
    dr_pose: NDArray[np.float64]


@runtime_checkable
class Agent(Protocol):
    """A localization agent stepped once per ping.

    ``reset(initial, seed)`` takes an initial pose estimate ``(6,)`` (map frame) or a first
    :class:`Observation`; ``act(observation)`` consumes one step and returns ``(3,)``
    ``[x, y, yaw]``. ``estimate`` is the full ``(6,)`` pose, ``covariance`` its ``(6, 6)``
    covariance (m², rad²).
    """

    def reset(self, initial: ArrayLike | Observation | None = None, seed: int | None = None) -> None: ...

    def act(self, observation: Observation) -> NDArray[np.float64]: ...

    @property
    def estimate(self) -> NDArray[np.float64]: ...

    @property
    def covariance(self) -> NDArray[np.float64]: ...


def swath_subsample(n_beams: int, beams_per_ping: int | None) -> NDArray[np.intp]:
    """Beam indices of a fixed-size, evenly spread subset of a ``n_beams`` swath (all if None)."""
    if beams_per_ping is None or beams_per_ping >= n_beams:
        return np.arange(n_beams, dtype=np.intp)
    if beams_per_ping < 1:
        raise ValueError(f"beams_per_ping must be >= 1 or None (all beams), got {beams_per_ping}")
    return np.round(np.linspace(0, n_beams - 1, int(beams_per_ping))).astype(np.intp)


def observations_from_mission(mission: Mission, beams_per_ping: int | None = None) -> Iterator[Observation]:
    """Yield the :class:`Observation` of every ping of ``mission`` (an ``auvgp_env.sim.mission.Mission``).

    ``beams_per_ping`` keeps a fixed, evenly spaced subset of the swath (fixed observation size).
    Missing ``poses_dr`` or ``depth_attitude`` are errors: they are part of every mission.
    """
    for name in ("t", "odometry", "beams", "valid", "depth_attitude", "poses_dr"):
        if not hasattr(mission, name):
            raise ValueError(f"mission lacks '{name}'; pass an auvgp_env.sim.mission.Mission (or one loaded with Mission.load)")
    t = np.asarray(mission.t, dtype=np.float64)
    odom = np.asarray(mission.odometry, dtype=np.float64)
    beams = np.asarray(mission.beams, dtype=np.float64)
    valid = np.asarray(mission.valid, dtype=bool)
    da = np.asarray(mission.depth_attitude, dtype=np.float64)
    dr = np.asarray(mission.poses_dr, dtype=np.float64)
    T = t.size
    if odom.shape != (T, 6) or beams.ndim != 3 or beams.shape[0] != T or beams.shape[2] != 3:
        raise ValueError(f"inconsistent mission arrays: t {t.shape}, odometry {odom.shape}, beams {beams.shape}")
    if valid.shape != beams.shape[:2] or da.shape != (T, 3) or dr.shape != (T, 6):
        raise ValueError(f"inconsistent mission arrays: valid {valid.shape}, depth_attitude {da.shape}, poses_dr {dr.shape}")
    sel = swath_subsample(beams.shape[1], beams_per_ping)
    b = beams[:, sel]
    v = valid[:, sel] & np.all(np.isfinite(b), axis=-1)
    b = np.where(v[..., None], b, 0.0)
    vf = v.astype(np.float64)
    dt = np.diff(t, prepend=t[:1])
    for k in range(T):
        yield Observation(
            odometry=odom[k].copy(),
            dt=np.array([dt[k]]),
            beams=b[k].copy(),
            valid=vf[k].copy(),
            depth_attitude=da[k].copy(),
            dr_pose=dr[k].copy(),
        )
