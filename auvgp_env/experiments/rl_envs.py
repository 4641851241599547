"""``SplitEnv``: one Gymnasium env that walks through the episodes of a held-out split.

Each ``reset`` starts the next episode of the split (``auvgp_env.experiments.splits``): the
env of its terrain and map (made once per terrain with ``gym.make(env_id, **env_kwargs,
**terrain kwargs)``) reset with the episode's seed. The seed passed to ``reset`` is ignored:
the split fixes every episode, so a training or evaluation run sees the same episodes whatever
SB3 passes. ``rewind()`` returns to the first episode (the validation callback calls it before
every evaluation so that every evaluation scores the same episodes).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from auvgp_env.experiments.split_maps import SPLIT_MAP_SETTINGS, ensure_split_maps
from auvgp_env.experiments.splits import Episode, split_episode

__all__ = ["SplitEnv", "SPLIT_KEYS", "split_env_kwargs"]

# Env kwargs that the split sets; a user's env_kwargs may not set them too.
SPLIT_KEYS = ("terrain", "terrain_seed", "map_path", "map_kind")


def split_env_kwargs(env_kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """A copy of the ``gym.make`` arguments a split env adds its episodes' to; ValueError when one of
    them is a split's own (``SPLIT_KEYS``: the seabed and its map come from the map setting)."""
    kw = dict(env_kwargs or {})
    clash = sorted(set(kw) & set(SPLIT_KEYS))
    if clash:
        raise ValueError(f"env_kwargs {clash} are set by the split; choose the map setting with maps= "
                         "(splits.MAP_SETTINGS) instead")
    return kw


class SplitEnv(gym.Env):
    """Episodes ``start, start + stride, ...`` of ``split`` (cycling after ``n_episodes`` if given).

    Args:
        env_id: a registered id (``"auvgp_env/FilterTuning-v1"``).
        split: ``"train"``, ``"validation"`` or ``"test"``.
        maps: the split's map setting (``splits.MAP_SETTINGS``: ``"oracle"``, ``"ui"``, ``"di"``,
            ``"terrain-ui"``, ``"terrain-di"``).
        env_kwargs: the other ``gym.make`` arguments (not terrain/map: the split sets those).
        start, stride: the first episode index and the step between episodes (vector env
            worker ``i`` of ``n`` uses ``start + i``, stride ``n``, so workers never share an episode).
        n_episodes: cycle length in episodes of this env (None: an endless stream).
    """

    def __init__(self, env_id: str, split: str, maps: str = "oracle", env_kwargs: dict[str, Any] | None = None,
                 start: int = 0, stride: int = 1, n_episodes: int | None = None) -> None:
        kw = split_env_kwargs(env_kwargs)
        if stride < 1 or start < 0 or (n_episodes is not None and n_episodes < 1):
            raise ValueError(f"need start >= 0, stride >= 1, n_episodes >= 1 or None; got {start}, {stride}, {n_episodes}")
        self.env_id, self.split, self.maps, self.kwargs = env_id, split, maps, kw
        self.start, self.stride, self.n_episodes = int(start), int(stride), n_episodes
        self._envs: dict[tuple[str, int], gym.Env] = {}
        self._count = 0
        self.episode: Episode = split_episode(split, self.start, maps)  # validates split and maps
        first = self._env_for(self.episode)
        self.observation_space = first.observation_space
        self.action_space = first.action_space
        self._current = first

    def _env_for(self, ep: Episode) -> gym.Env:
        key = (ep.terrain, ep.terrain_seed)
        if key not in self._envs:
            if self.maps in SPLIT_MAP_SETTINGS:  # the seabed's learned maps, built on first use
                ensure_split_maps(ep.terrain, ep.terrain_seed, platform=SPLIT_MAP_SETTINGS[self.maps][1])
            self._envs[key] = gym.make(self.env_id, **self.kwargs, **ep.env_kwargs())
        return self._envs[key]

    def rewind(self) -> None:
        """Restart at the first episode."""
        self._count = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """The next episode of the split (``seed`` is ignored: the split fixes it); ``info["episode_seed"]``."""
        super().reset(seed=seed)
        k = self._count if self.n_episodes is None else self._count % self.n_episodes
        self._count += 1
        self.episode = split_episode(self.split, self.start + k * self.stride, self.maps)
        self._current = self._env_for(self.episode)
        obs, info = self._current.reset(seed=self.episode.seed, options=options)
        info = {**info, "episode_seed": self.episode.seed, "terrain": self.episode.terrain,
                "terrain_seed": self.episode.terrain_seed}
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Step the current episode's env."""
        obs, r, term, trunc, info = self._current.step(np.asarray(action))
        return obs, float(r), bool(term), bool(trunc), info

    def close(self) -> None:
        """Close every terrain's env."""
        for e in self._envs.values():
            e.close()


def _batched(obs: Any) -> Any:
    if isinstance(obs, dict):
        return {k: np.asarray(v)[None] for k, v in obs.items()}
    return np.asarray(obs)[None]


def run_episodes(policy: Any, env: SplitEnv, n_episodes: int, deterministic: bool = True) -> list[dict[str, Any]]:
    """Run ``policy`` (anything with SB3's ``predict``) for the next ``n_episodes`` of ``env``.

    Returns one record per episode: ``episode_seed``, ``terrain``, ``terrain_seed``, ``return_m``
    (the sum of ``info["reward_m"]``, m), ``mean_error_m`` / ``final_error_m`` (position error
    over the episode's steps and at its last step, m), ``steps`` and ``terminated`` (left the
    map, ActiveLocalization). The policy gets a batch of one env, so stateful policies work.
    """
    out = []
    for _ in range(int(n_episodes)):
        obs, info = env.reset()
        ep = env.episode
        state, start = None, np.ones(1, dtype=bool)
        ret, errs, term = 0.0, [], False
        while True:
            action, state = policy.predict(_batched(obs), state=state, episode_start=start, deterministic=deterministic)
            start = np.zeros(1, dtype=bool)
            obs, _, term, trunc, info = env.step(np.asarray(action)[0])
            ret += float(info["reward_m"])
            errs.append(float(info["position_error"]))
            if term or trunc:
                break
        out.append({"episode_seed": ep.seed, "terrain": ep.terrain, "terrain_seed": ep.terrain_seed,
                    "return_m": ret, "mean_error_m": float(np.mean(errs)), "final_error_m": errs[-1],
                    "steps": len(errs), "terminated": bool(term)})
    return out
