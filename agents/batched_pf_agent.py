"""``BatchedPFAgent``: E SVGP-PF agents acting on a batch of observations at once.

The batched twin of :class:`agents.pf_agent.SVGPPFAgent` for the vector environments: row k is
``agents[k]`` (reset through the agent itself, so its initial cloud and generator are the single
agent's), and ``act`` steps every row through one :class:`agents.batched_particle_filter.BatchedParticleFilter`::

    agent = BatchedPFAgent([make_pf_agent(...) for _ in range(E)])
    agent.reset_rows(observations, seeds, rows)      # batched observations (E, ...) from a vector env
    estimates = agent.act(observations)              # (E, 3) [x, y, yaw] (m, rad), map frame

Observations are the :class:`agents.base.Observation` keys with a leading E axis; ``beams`` may be
``(E, B, 3)`` or flattened ``(E, 3B)`` (as TerrainLocalization's Box gives it); everything is taken
as float64, like ``auvgp_env.envs.terrain_localization.observation_for_agent`` does for one env.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.base import Observation
from agents.batched_particle_filter import BatchedParticleFilter
from agents.pf_agent import SVGPPFAgent

__all__ = ["BatchedPFAgent"]


class BatchedPFAgent:
    """E :class:`SVGPPFAgent` stepped together (module docstring).

    Args:
        agents: E agents built alike (one factory: same map, settings and sonar mount).
    """

    def __init__(self, agents: Sequence[SVGPPFAgent]) -> None:
        self.agents = list(agents)
        self.filter = BatchedParticleFilter([a.filter for a in self.agents])
        self.n_envs = len(self.agents)
        self._ready = np.zeros(self.n_envs, dtype=bool)

    @staticmethod
    def _row(observations: Mapping[str, Any], k: int) -> Observation:
        o = {key: np.asarray(v[k], dtype=np.float64) for key, v in observations.items()}
        o["beams"] = o["beams"].reshape(-1, 3)
        return cast(Observation, o)

    def reset_rows(self, observations: Mapping[str, Any], seeds: Sequence[int | None] | NDArray[Any],
                   rows: ArrayLike | None = None) -> None:
        """Reset the agents of ``rows`` (a ``(E,)`` bool mask; all by default) at their first
        observation, agent k with ``seeds[k]`` (e.g. the env's ``info["agent_seed"]``)."""
        idx = np.arange(self.n_envs) if rows is None else np.flatnonzero(np.asarray(rows, dtype=bool))
        for k in idx:  # a reset is rare: each agent resets itself, then its row is read in
            s = seeds[int(k)]
            self.agents[k].reset(self._row(observations, int(k)), seed=None if s is None else int(s))
            self.filter.load(int(k))
            self._ready[k] = True

    def act(self, observations: Mapping[str, Any], rows: ArrayLike | None = None) -> NDArray[np.float64]:
        """Predict with each row's odometry over its ``dt``, update with its ping; ``(E, 3)`` estimates
        ``[x, y, yaw]`` (rows outside ``rows`` are only read, not stepped)."""
        mask = np.ones(self.n_envs, dtype=bool) if rows is None else np.asarray(rows, dtype=bool)
        if not self._ready[mask].all():
            bad = np.flatnonzero(mask & ~self._ready).tolist()
            raise ValueError(f"rows {bad} were never reset: call reset_rows(observations, seeds) first")
        E = self.n_envs
        odo = np.asarray(observations["odometry"], dtype=np.float64).reshape(E, 6)
        dt = np.asarray(observations["dt"], dtype=np.float64).reshape(E, -1)[:, 0]
        da = observations.get("depth_attitude")
        da = None if da is None else np.asarray(da, dtype=np.float64).reshape(E, 3)
        beams = np.asarray(observations["beams"], dtype=np.float64).reshape(E, -1, 3)
        valid = np.asarray(observations["valid"], dtype=np.float64).reshape(E, -1) > 0.5
        self.filter.predict(odo, dt, da, rows=mask)
        self.filter.update(beams, valid, rows=mask)
        return self.filter.estimate[:, [0, 1, 5]]
