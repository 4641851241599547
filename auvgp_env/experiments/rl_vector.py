"""The training runner's vector envs: the native batched env where it applies, ``DummyVecEnv`` otherwise.

``auvgp train-agent --vec-env auto`` (the default) trains on the id's native vector env
(``gym.make_vec(..., vectorization_mode="vector_entry_point")`` under
:class:`auvgp_env.envs.sb3_vec_env.SB3VecEnv`) when the id has one and the split has a single
seabed (``maps="ui"`` / ``"di"``: the bundled maps' terrain); a split over several terrains
(``"oracle"``) needs one map per row, which one batched filter cannot serve, so it runs
``DummyVecEnv`` of :class:`auvgp_env.experiments.rl_envs.SplitEnv`. ``"native"`` asks for the
batched env (a ValueError when it does not apply), ``"dummy"`` for the per-env one.

Either way row ``i`` of ``n`` plays the split's episodes ``start + i``, ``start + i + n``, ...:
:class:`SplitVectorEnv` resets each row of the native env with its next episode's seed, as
``SplitEnv`` worker ``i`` does, so both give the same episodes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from auvgp_env.experiments.rl_envs import SplitEnv, split_env_kwargs
from auvgp_env.experiments.splits import split_episode, split_terrains

__all__ = ["VEC_ENVS", "SplitVectorEnv", "resolve_vec_env", "make_training_vec_env"]

VEC_ENVS = ("auto", "native", "dummy")


def _has_vector_entry_point(env_id: str) -> bool:
    try:
        return gym.spec(env_id).vector_entry_point is not None
    except gym.error.Error:
        return False


def resolve_vec_env(vec_env: str, env_id: str, maps: str) -> str:
    """``"native"`` or ``"dummy"`` for a requested ``vec_env`` (``VEC_ENVS``), the id and the map setting."""
    if vec_env not in VEC_ENVS:
        raise ValueError(f"vec_env must be one of {list(VEC_ENVS)}, got {vec_env!r}")
    has_native = _has_vector_entry_point(env_id)
    ok = has_native and len(split_terrains("train", maps)) == 1
    if vec_env == "native" and not ok:
        why = "it has no native vector env" if not has_native else \
            f"maps={maps!r} spans several terrains (one batched filter serves one map); use maps='ui' or 'di'"
        raise ValueError(f"vec_env='native' is not available for {env_id}: {why}; use vec_env='auto' or 'dummy'")
    if vec_env == "dummy":
        return "dummy"
    return "native" if ok else "dummy"


class SplitVectorEnv:
    """A native vector env whose row ``i`` plays episodes ``start + i + k·n`` of a split.

    Forwards everything to ``venv`` but ``reset``: the seeds passed are ignored (the split fixes
    every episode, as in ``SplitEnv``) and each reset row gets its next episode's seed; the infos
    gain ``episode_seed``.
    """

    def __init__(self, venv: Any, split: str, maps: str, start: int) -> None:
        self.venv = venv
        self.split, self.maps, self.start = split, maps, int(start)
        self._count = np.zeros(venv.num_envs, dtype=np.int64)

    def __getattr__(self, name: str) -> Any:  # spaces, metadata, envs, num_envs, step, close ...
        return getattr(self.venv, name)

    def next_seeds(self, rows: np.ndarray) -> list[int | None]:
        """The episode seed of each row in ``rows`` (a bool mask), advancing their streams."""
        n = self.venv.num_envs
        seeds: list[int | None] = [None] * n
        for k in np.flatnonzero(rows):
            seeds[k] = split_episode(self.split, self.start + int(k) + int(self._count[k]) * n, self.maps).seed
            self._count[k] += 1
        return seeds

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset the rows of ``options["reset_mask"]`` (all by default) at their next episodes."""
        opts = dict(options or {})
        mask = np.asarray(opts.get("reset_mask", np.ones(self.venv.num_envs, dtype=bool)), dtype=bool)
        seeds = self.next_seeds(mask)
        return self.venv.reset(seed=seeds, options=opts or None)


def make_training_vec_env(env_id: str, maps: str, env_kwargs: dict[str, Any], n: int, start: int,
                          vec_env: str = "auto") -> tuple[Any, str]:
    """The training vec env of ``n`` rows on the ``train`` split and which kind it is (``"native"`` /
    ``"dummy"``), episode statistics recorded (``VecMonitor`` / ``Monitor``)."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from auvgp_env.envs.sb3_vec_env import SB3VecEnv

    kind = resolve_vec_env(vec_env, env_id, maps)
    kw = split_env_kwargs(env_kwargs)
    if kind == "native":
        first = split_episode("train", start, maps)
        venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw, **first.env_kwargs())
        split_venv: Any = SplitVectorEnv(venv, "train", maps, start)  # duck-types the vector env SB3VecEnv wraps
        return VecMonitor(SB3VecEnv(split_venv)), kind

    def make(i: int) -> Callable[[], gym.Env]:
        return lambda: Monitor(SplitEnv(env_id, "train", maps, kw, start=start + i, stride=n))

    return DummyVecEnv([make(i) for i in range(n)]), kind
