"""``BatchedEstimateToAction``: the SVGP-PF as a batched policy of ``TerrainLocalizationVectorEnv``.

The vector twin of :class:`auvgp_env.envs.terrain_localization.EstimateToAction`: E PF agents (one
per row, each the single env's own ``make_pf_agent``) step as one
:class:`agents.batched_pf_agent.BatchedPFAgent`, and their ``[x, y, yaw]`` estimates become the
``-v1`` actions ``a = offset / (range + |offset|)`` of every row at once::

    venv = gym.make_vec("auvgp_env/TerrainLocalization-v1", num_envs=64,
                        vectorization_mode="vector_entry_point")
    obs, infos = venv.reset(seed=0)
    policy = BatchedEstimateToAction.svgp_pf(venv)
    policy.reset(obs, infos)
    ended = np.zeros(64, bool)
    for _ in range(1000):
        obs, reward, terminated, truncated, infos = venv.step(policy.act(obs))
        if ended.any():                 # NEXT_STEP: these rows were just reset
            policy.reset(obs, infos, rows=ended)
        ended = terminated | truncated

Row k then acts exactly as ``EstimateToAction.svgp_pf`` on the single env k (to rounding).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.batched_pf_agent import BatchedPFAgent
from auvgp_env.envs.terrain_localization import TerrainLocalizationV1Env
from auvgp_env.sim.geometry import wrap_angle

__all__ = ["BatchedEstimateToAction"]


def _rows(env: Any) -> list[TerrainLocalizationV1Env]:
    """The single envs (rows) of a TerrainLocalization-v1 native vector env, else a ValueError."""
    envs = getattr(env, "envs", None)
    if not envs or not all(isinstance(e, TerrainLocalizationV1Env) for e in envs):
        raise ValueError("BatchedEstimateToAction needs a TerrainLocalization-v1 native vector env "
                         "(gym.make_vec('auvgp_env/TerrainLocalization-v1', vectorization_mode='vector_entry_point'); "
                         "its .envs are the rows)")
    return list(envs)


class BatchedEstimateToAction:
    """E SVGP-PF agents acting in a ``TerrainLocalization-v1`` vector env (module docstring)."""

    def __init__(self, agent: BatchedPFAgent, env: Any) -> None:
        envs = _rows(env)
        if agent.n_envs != len(envs):
            raise ValueError(f"the agent has {agent.n_envs} rows, the env {len(envs)}")
        self.agent, self.env = agent, env
        self._scale = np.stack([e.action_scale for e in envs])  # (E, 3): m, m, rad

    @classmethod
    def svgp_pf(cls, env: gym.vector.VectorEnv) -> BatchedEstimateToAction:
        """The adapter around each row's own SVGP-PF agent (``TerrainLocalizationEnv.make_pf_agent``)."""
        return cls(BatchedPFAgent([e.make_pf_agent() for e in _rows(env)]), env)

    def reset(self, observations: Any, infos: dict[str, Any], rows: ArrayLike | None = None) -> None:
        """Reset the agents of ``rows`` (default: every row whose ``infos`` carry an ``agent_seed``)
        at their first observation, each with its episode's ``infos["agent_seed"]``."""
        seeds = np.asarray(infos["agent_seed"])
        mask = np.asarray(infos.get("_agent_seed", np.ones(len(seeds), bool)), dtype=bool)
        if rows is not None:
            mask = mask & np.asarray(rows, dtype=bool)
        self.agent.reset_rows(observations, [int(s) for s in seeds], rows=mask)

    def act(self, observations: Any) -> NDArray[np.float32]:
        """Every row's estimate for its observation as a ``-v1`` action ``(E, 3)`` in (-1, 1)."""
        est = self.agent.act(observations)
        dr = np.asarray(observations["dr_pose"], dtype=np.float64)[:, [0, 1, 5]]
        off = est - dr
        off[:, 2] = wrap_angle(off[:, 2])
        a = off / (self._scale + np.abs(off))
        return np.where(np.isfinite(a), a, 0.0).astype(np.float32)
