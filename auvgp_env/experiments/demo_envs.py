"""The demo's environment stage: a few steps of each Gymnasium environment with its baseline agent."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from tqdm.auto import tqdm

import auvgp_env  # noqa: F401  (registers the environment ids)
from auvgp_env.envs.active_localization import ActiveLocalizationEnv
from auvgp_env.envs.filter_tuning import FilterTuningEnv
from auvgp_env.envs.terrain_localization import EstimateToAction
from auvgp_env.experiments.demo_config import DemoConfig
from auvgp_env.fileio import atomic_write
from auvgp_env.sim.terrain import Terrain

__all__ = ["ENV_SPECS", "save_terrain_npz", "run_envs"]

# (environment id, baseline agent named in the report, whether it takes the demo's mission length)
ENV_SPECS: tuple[tuple[str, str, bool], ...] = (
    ("auvgp_env/TerrainLocalization-v0", "SVGP-PF via EstimateToAction", True),
    ("auvgp_env/FilterTuning-v0", "baseline_action() (the baseline SVGP-PF)", True),
    ("auvgp_env/ActiveLocalization-v0", "straight_action() (straight line)", False),
)


def save_terrain_npz(terrain: Terrain, path: Path) -> Path:
    """Write ``terrain`` as the ``.npz`` grid ``auvgp_env.sim.terrain_io`` reads (z, x, y in m) for the envs.

    Atomically, into an existing folder, replacing the demo's earlier file.
    """
    z, x, y = np.asarray(terrain.z), np.asarray(terrain.x), np.asarray(terrain.y)
    atomic_write(path, lambda f: np.savez_compressed(f, z=z, x=x, y=y), force=True, what="terrain grid")
    return path


def _policy(env_id: str, env: gym.Env[Any, Any], obs: dict[str, Any], info: dict[str, Any]) -> Callable[[Any], Any]:
    """The baseline agent of ``env_id`` as ``act(obs) -> action``, reset from the first observation."""
    if env_id.endswith("TerrainLocalization-v0"):
        policy = EstimateToAction.svgp_pf(env)
        policy.reset(obs, info)
        return policy.act
    a = FilterTuningEnv.baseline_action() if env_id.endswith("FilterTuning-v0") else ActiveLocalizationEnv.straight_action()

    def constant(_obs: Any) -> NDArray[np.float32]:
        return a

    return constant


def _episode(env_id: str, env: gym.Env[Any, Any], seed: int, n: int, progress: bool) -> dict[str, Any]:
    """Reset with ``seed`` and step up to ``n`` times → rewards, position errors (m) and how it ended."""
    obs, info = env.reset(seed=int(seed))
    act = _policy(env_id, env, obs, info)
    rewards: list[float] = []
    pos_err: list[float] = []
    dr_err: list[float] = []
    reason = "step budget"
    bar = tqdm(total=n, desc=env_id.split("/")[1], unit="step", disable=not progress, leave=True, dynamic_ncols=True)
    for _ in range(n):
        obs, reward, terminated, truncated, info = env.step(act(obs))
        rewards.append(float(reward))
        pos_err.append(float(info.get("position_error", float("nan"))))
        dr_err.append(float(info.get("dr_position_error", float("nan"))))
        bar.update(1)
        if terminated or truncated:
            reason = "terminated (left the map)" if terminated else "truncated (mission/step budget)"
            break
    bar.close()
    return {"rewards": rewards, "pos_err": pos_err, "dr_err": dr_err, "end": reason}


def run_envs(cfg: DemoConfig, seed: int, map_path: Path, terrain_arg: str, measurement_noise: float,
             progress: bool) -> tuple[list[dict[str, Any]], list[tuple[str, NDArray[np.uint8]]]]:
    """A few steps of each environment with its baseline agent on the demo's UI map → (rows, frames).

    Args:
        cfg: the demo settings (``env_steps``, particles, beams, raster resolution, offsets).
        seed: the environments' reset seed.
        map_path: the demo's UI map file.
        terrain_arg: the environments' ``terrain`` (a name or a grid file).
        measurement_noise: sqrt(Q_z) of the filters (m), the one Table II kept.
        progress: tqdm bars.
    Rows hold ``env``, ``agent``, ``steps``, ``end``, ``return``, ``mean_reward``,
    ``final_position_error_m``, ``final_dr_position_error_m`` (m) and ``seconds``.
    """
    n = int(cfg.env_steps)
    common: dict[str, Any] = dict(
        map_path=str(map_path), terrain=terrain_arg, terrain_seed=0, n_particles=int(cfg.particles),
        beams_per_ping=int(cfg.pf_beams), raster_resolution_m=float(cfg.raster_resolution_m),
        init_offset_m=float(cfg.init_offset_m), yaw_rate_std=float(cfg.yaw_noise),
        measurement_noise_std=float(measurement_noise), episode_steps=n, max_episode_steps=n, render_mode="rgb_array")
    rows: list[dict[str, Any]] = []
    frames: list[tuple[str, NDArray[np.uint8]]] = []
    for env_id, agent_name, with_length in ENV_SPECS:
        t0 = time.perf_counter()
        extra: dict[str, Any] = {"mission_length_m": cfg.env_mission_length_m} if with_length else {}
        env = gym.make(env_id, **common, **extra)
        try:
            ep = _episode(env_id, env, seed, n, progress)
            frames.append((f"{env_id.split('/')[1]}, step {len(ep['rewards'])}", np.asarray(env.render())))
        finally:
            env.close()
        rewards, pos_err, dr_err = ep["rewards"], ep["pos_err"], ep["dr_err"]
        rows.append({
            "env": env_id, "agent": agent_name, "steps": len(rewards), "end": ep["end"],
            "return": float(np.sum(rewards)), "mean_reward": float(np.mean(rewards)) if rewards else float("nan"),
            "final_position_error_m": pos_err[-1] if pos_err else float("nan"),
            "final_dr_position_error_m": dr_err[-1] if dr_err else float("nan"),
            "seconds": time.perf_counter() - t0,
        })
    return rows, frames
