"""The best constant FilterTuning-v1 knobs: a grid search over constant actions on *training* episodes.

Every action of the grid (the product of ``DEFAULT_GRID``'s per-knob values, in ``-v1``'s
action units: process-noise scale ``10**a0``, measurement-noise inflation ``10**a1``, ESS
threshold ``sigmoid(ln 19 · a2)``, roughening ``0.5 |a3|``) runs the same ``n_episodes``
episodes of the ``train`` split; the action with the highest mean return wins (ties: the first
in grid order). Validation and test episodes are not touched, so the winner is a fair baseline
on the test split.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from auvgp_env.experiments.rl_baselines import ConstantPolicy
from auvgp_env.experiments.rl_envs import SplitEnv, run_episodes

__all__ = ["DEFAULT_GRID", "KNOB_SEARCH_START", "grid_actions", "search_constant_knobs"]

# Per-knob values: process noise 0.1x .. 3.2x, inflation 1x / 3.2x, ESS J/2, roughening 0 / 0.2.
DEFAULT_GRID: tuple[tuple[float, ...], ...] = ((-1.0, -0.5, 0.0, 0.5), (0.0, 0.5), (0.0,), (0.0, 0.4))
# The search scores training episodes from this index on (training runs start at seed · 1e5).
KNOB_SEARCH_START = 900_000


def grid_actions(grid: tuple[tuple[float, ...], ...] = DEFAULT_GRID) -> list[np.ndarray]:
    """Every constant action of ``grid`` (one tuple of values per action component), in product order."""
    if not grid or any(len(v) == 0 for v in grid):
        raise ValueError("the knob grid needs at least one value per action component")
    return [np.array(a, dtype=np.float32) for a in itertools.product(*grid)]


def search_constant_knobs(env_id: str, maps: str, env_kwargs: dict[str, Any], n_episodes: int = 6,
                          grid: tuple[tuple[float, ...], ...] = DEFAULT_GRID) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """``(best action, table)``: each grid action's mean return (m) over ``n_episodes`` training episodes."""
    env = SplitEnv(env_id, "train", maps, env_kwargs, start=KNOB_SEARCH_START, n_episodes=n_episodes)
    if env.action_space.shape != (len(grid),):
        raise ValueError(f"the knob grid has {len(grid)} components but {env_id}'s action has shape {env.action_space.shape}")
    table = []
    for a in grid_actions(grid):
        env.rewind()
        recs = run_episodes(ConstantPolicy(a), env, n_episodes)
        table.append({"action": a.tolist(), "mean_return_m": float(np.mean([r["return_m"] for r in recs])),
                      "mean_final_error_m": float(np.mean([r["final_error_m"] for r in recs]))})
    env.close()
    best = max(range(len(table)), key=lambda i: (table[i]["mean_return_m"], -i))
    return np.array(table[best]["action"], dtype=np.float32), table
