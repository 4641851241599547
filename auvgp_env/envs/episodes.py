"""Episode set-up shared by the environments: child seeds, the default transect, mission options, DR replay, faults."""

from __future__ import annotations

import os

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.localize import initial_pose_offset
from auvgp_env.envs.config import SharedConfig
from auvgp_env.sim.dead_reckoning import integrate_odometry
from auvgp_env.sim.faults import FaultConfig, FaultCounts, inject_faults, repair_stamps
from auvgp_env.sim.geometry import wrap_angle
from auvgp_env.sim.mission import Mission
from auvgp_env.sim.simulate import simulate_transect
from auvgp_env.sim.sonar import SonarConfig
from auvgp_env.sim.terrain import Terrain

__all__ = ["apply_faults", "child_seeds", "default_transect", "initial_estimate", "load_mission_option",
           "redo_dead_reckoning", "transect_length_m"]


def child_seeds(rng: np.random.Generator, n: int) -> list[int]:
    """``n`` independent 63-bit seeds drawn from the env's ``np_random`` (for the PF, simulator ...)."""
    return [int(s) for s in rng.integers(0, 2**63 - 1, size=n)]


def transect_length_m(cfg: SharedConfig, steps: int) -> float:
    """Length (m) of a transect with ``steps + 1`` pings at ``cfg.speed``: ``steps`` scored steps in
    TerrainLocalization (the last ping is only shown) and in FilterTuning (300 m for the defaults)."""
    return float(steps) * cfg.speed * SonarConfig(n_beams=cfg.beams_per_ping).ping_period


def default_transect(cfg: SharedConfig, terrain: Terrain, rng: np.random.Generator) -> Mission:
    """A straight transect of ``cfg.mission_length_m`` through the centre of ``terrain``.

    The heading is uniform in [0, 2π) from ``rng``; the sonar has ``cfg.beams_per_ping`` beams
    (120° swath), so reset stays fast. All mission noise comes from one seed drawn from ``rng``.
    """
    heading = float(rng.uniform(0.0, 2.0 * np.pi))
    (seed,) = child_seeds(rng, 1)
    xmin, xmax, ymin, ymax = terrain.extent
    c = np.array([(xmin + xmax) / 2.0, (ymin + ymax) / 2.0])
    d = np.array([np.cos(heading), np.sin(heading)])
    start = c - 0.5 * cfg.mission_length_m * d
    return simulate_transect(
        terrain, start, heading, cfg.mission_length_m, seed=seed, yaw_rate_std=cfg.yaw_rate_std,
        speed=cfg.speed, altitude=cfg.altitude, sonar=SonarConfig(n_beams=cfg.beams_per_ping),
        max_memory=cfg.max_memory,  # the limit the config was checked against (gym.make's max_memory)
    )


def initial_estimate(pose_gt: ArrayLike, cfg: SharedConfig, rng: np.random.Generator) -> NDArray[np.float64]:
    """An episode's initial estimate ``(6,)`` (map frame): ``pose_gt`` moved ``cfg.init_offset_m`` in a
    random direction (one uniform draw, ``agents.localize.initial_pose_offset``) and, when
    ``cfg.init_heading_std_deg`` > 0, turned by a heading error from ``N(0, std²)`` (one more normal
    draw; none at 0, so those episodes are draw for draw those of before the option)."""
    init = initial_pose_offset(pose_gt, cfg.init_offset_m, rng)
    if cfg.init_heading_std_deg > 0.0:
        init[5] = wrap_angle(init[5] + np.deg2rad(cfg.init_heading_std_deg) * rng.standard_normal())
    return init


def load_mission_option(mission: Mission | str | os.PathLike[str]) -> Mission:
    """``options["mission"]``: a ``Mission`` or a path to a mission file."""
    if isinstance(mission, Mission):
        return mission
    if isinstance(mission, (str, os.PathLike)):
        return Mission.load(mission)
    raise ValueError(f"options['mission'] must be an auvgp_env.sim.mission.Mission or a mission file path, got {type(mission).__name__}")


def redo_dead_reckoning(mission: Mission, initial_pose: ArrayLike) -> NDArray[np.float64]:
    """DR poses ``(T, 6)`` of ``mission``'s measured odometry integrated from ``initial_pose`` (map frame)."""
    return integrate_odometry(np.asarray(initial_pose, dtype=np.float64), mission.odometry, mission.t)


def apply_faults(mission: Mission, faults: FaultConfig, rng: np.random.Generator) -> tuple[Mission, FaultCounts]:
    """The replay envs' ``faults=`` option: ``inject_faults`` then ``repair_stamps`` on an episode's
    mission, and the counts of both (``auvgp_env.sim.faults``).

    With no fault configured the mission is returned as it is and ``rng`` is not drawn from, so
    episodes without faults are identical to those of an env built without the option.
    """
    if not faults.any:
        return mission, FaultCounts()
    (seed,) = child_seeds(rng, 1)
    faulty, counts = inject_faults(mission, faults, np.random.default_rng(seed))
    # repair_stamps counts the same stamp faults it undoes: the injected counts are kept, not both.
    repaired, _ = repair_stamps(faulty)
    return repaired, counts
