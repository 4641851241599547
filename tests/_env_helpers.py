"""Test-only helpers shared by the tests/test_env_*.py files: rollouts, warning capture, checkers."""

from __future__ import annotations

import pickle
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

IDS = ("auvgp_env/TerrainLocalization-v0", "auvgp_env/FilterTuning-v0", "auvgp_env/ActiveLocalization-v0")
IDS_V1 = tuple(i.replace("-v0", "-v1") for i in IDS)  # issue 13: learning-friendly contracts, one step knob
FAST = {"map_path": "oracle"}  # the true terrain as the map: no raster to build, same code paths


def equal(a: Any, b: Any) -> bool:
    """Exact structural equality of observations / infos (arrays bitwise, dicts recursively)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(equal(a[k], b[k]) for k in a)
    if isinstance(a, (np.ndarray, np.generic)) or isinstance(b, (np.ndarray, np.generic)):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(equal(x, y) for x, y in zip(a, b))
    return a == b and type(a) is type(b)


def rollout(env: Any, seed: int, actions: list[np.ndarray] | Callable[[Any], np.ndarray], n: int) -> list[tuple]:
    """``n`` steps (or until the episode ends) from ``reset(seed)``; the list of (obs, r, term, trunc, info)."""
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, False, False, info)]
    for k in range(n):
        a = actions(obs) if callable(actions) else actions[k]
        obs, r, te, tr, info = env.step(a)
        out.append((obs, r, te, tr, info))
        if te or tr:
            break
    return out


def run_checkers(env_id: str, **kwargs: Any) -> list[str]:
    """Gymnasium's and SB3's env checkers on ``gym.make(env_id).unwrapped`` (which has a spec, so the
    render modes get checked too); returns every warning message they emitted."""
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, **kwargs).unwrapped

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
        sb3_check_env(env, warn=True)
    return [f"{w.category.__name__}: {w.message}" for w in caught]


def pickle_roundtrip_continues(env: Any, action: np.ndarray, steps: int = 5) -> None:
    """Pickle ``env`` mid-episode; the copy and the original must continue identically."""
    env.reset(seed=3)
    for _ in range(3):
        env.step(action)
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(steps):
        a = env.step(action)
        b = clone.step(action)
        assert equal(a[0], b[0]) and a[1:4] == b[1:4] and equal(a[4], b[4])
