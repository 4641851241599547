"""``AUVEnvBase``: the machinery the auvgp environments share (config, terrain, map, tracks, rendering, counters)."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.envs.assets import get_predictor, get_terrain_cached
from auvgp_env.envs.config import SharedConfig
from auvgp_env.envs.episodes import transect_length_m
from auvgp_env.envs.rendering import TrackRenderer
from auvgp_env.envs.scoring import clip_into
from auvgp_env.limits import check_count
from maps.predictor import MapPredictor

__all__ = ["AUVEnvBase"]


class AUVEnvBase(gym.Env):
    """Shared machinery of the auvgp environments (not registered itself).

    Holds the :class:`SharedConfig`, the ground-truth terrain, the map predictor and its extent,
    the per-episode tracks for rendering and the clipping counters. Subclasses implement
    ``reset``/``step`` and call :meth:`_begin_episode` / :meth:`_record`.

    ``-v1`` subclasses set ``one_step_knob``: ``episode_steps`` and ``gym.make``'s
    ``max_episode_steps`` (through :class:`auvgp_env.envs.budget.EpisodeBudget`) are then one
    budget, and a replay env (``replays_missions``) sizes its default transect for it.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}
    one_step_knob = False  # -v1: episode_steps == max_episode_steps, one budget
    replays_missions = False  # TerrainLocalization, FilterTuning: the default transect follows the budget (-v1)

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self._explicit_kwargs = frozenset(kwargs)  # which shared arguments the user set (-v1 budget rules)
        self.cfg = SharedConfig.from_kwargs(kwargs)  # unknown kwargs: a ValueError naming the valid ones
        if self.one_step_knob:
            self._apply_budget(self.cfg.episode_steps)
        self.terrain = get_terrain_cached(self.cfg.terrain, self.cfg.terrain_seed)
        self.predictor: MapPredictor
        self.predictor, self.map_extent = get_predictor(self.cfg, self.terrain)
        self._renderer: TrackRenderer | None = None
        self._gt_track: list[NDArray[np.float64]] = []
        self._dr_track: list[NDArray[np.float64]] = []
        self._est_track: list[NDArray[np.float64]] = []
        self._particles: NDArray[np.float64] | None = None
        self.n_action_clipped = 0
        self.n_obs_clipped = 0
        self._steps = 0

    # -- episode budget and reward scale
    def set_episode_steps(self, steps: int) -> None:
        """Make ``steps`` the episode length (``-v1``; ``gym.make``'s ``max_episode_steps`` calls this).

        Takes effect at the next ``reset``. ValueError on a ``-v0`` env (its registered
        ``TimeLimit`` is a second knob there) or when ``episode_steps`` was passed with another value.
        """
        if not self.one_step_knob:
            raise ValueError(f"{type(self).__name__} is a -v0 environment: its episode length is episode_steps "
                             "capped by the registered TimeLimit; use the -v1 id for one episode-length knob")
        steps = check_count(steps, "max_episode_steps", 1)
        if "episode_steps" in self._explicit_kwargs and steps != self.cfg.episode_steps:
            raise ValueError(f"episode_steps={self.cfg.episode_steps} and max_episode_steps={steps} disagree; they "
                             "are one knob in -v1: pass one of them (or both with the same value)")
        self._apply_budget(steps)
        self._on_budget()

    def _apply_budget(self, steps: int) -> None:
        """``cfg`` with ``episode_steps = steps`` and, for a replay without an explicit
        ``mission_length_m``, a default transect of exactly ``steps`` scored pings (re-validated,
        memory check included)."""
        changes: dict[str, Any] = {"episode_steps": steps}
        if self.replays_missions and "mission_length_m" not in self._explicit_kwargs:
            changes["mission_length_m"] = transect_length_m(self.cfg, steps)
        self.cfg = replace(self.cfg, **changes)

    def _on_budget(self) -> None:
        """Hook for what depends on the budget (ActiveLocalization's reward bound)."""

    def _scaled(self, reward_m: float) -> float:
        """The reward returned by ``step``: ``reward_scale`` times the reward in metres."""
        return float(reward_m) * self.cfg.reward_scale

    # -- episode bookkeeping
    def _begin_episode(self) -> None:
        self._gt_track, self._dr_track, self._est_track = [], [], []
        self._particles = None
        self.n_action_clipped = 0
        self.n_obs_clipped = 0
        self._steps = 0

    def _record(self, gt: ArrayLike | None, dr: ArrayLike | None, est: ArrayLike | None,
                particles: ArrayLike | None = None) -> None:
        """Append xy of the true, DR and estimated poses (m) for rendering (bounded memory)."""
        if self.render_mode is None:
            return
        for track, p in ((self._gt_track, gt), (self._dr_track, dr), (self._est_track, est)):
            if p is not None:
                track.append(np.asarray(p, dtype=np.float64)[:2].copy())
        if particles is not None:
            self._particles = np.asarray(particles, dtype=np.float64)[:, :2].copy()

    # -- rendering
    def render(self) -> NDArray[np.uint8] | None:
        """``rgb_array``: ``(H, W, 3)`` uint8 frame; ``human``: draw in a window; None: nothing."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human' to gym.make")
            return None
        if self._renderer is None:
            self._renderer = TrackRenderer(self.predictor, self.map_extent, self.render_mode,
                                           title=type(self).__name__)
        stack = lambda t: np.array(t) if t else None  # noqa: E731
        err = ""
        if self._gt_track and self._est_track:
            e = float(np.hypot(*(self._est_track[-1] - self._gt_track[-1])))
            err = f"{type(self).__name__}  step {self._steps}  position error {e:.1f} m"
        return self._renderer.draw(stack(self._gt_track), stack(self._dr_track), stack(self._est_track),
                                   self._particles, err)

    def close(self) -> None:
        """Release the rendering figure."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- pickling: the matplotlib figure is rebuilt on demand
    def __getstate__(self) -> dict[str, Any]:
        s = self.__dict__.copy()
        s["_renderer"] = None
        return s

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    # -- helpers
    def _clip_obs(self, x: NDArray[Any], space: Any) -> NDArray[np.float32]:
        """``x`` clipped into the Box ``space`` (typed Any: ``observation_space`` is declared as a
        general ``Space`` by gym.Env, the subclasses make it a Box or a Dict of Boxes)."""
        out, n = clip_into(x, space.low.astype(np.float64), space.high.astype(np.float64))
        self.n_obs_clipped += n
        return out

    def _counters(self) -> dict[str, Any]:
        return {"n_action_clipped": int(self.n_action_clipped), "n_obs_clipped": int(self.n_obs_clipped),
                "step": int(self._steps)}
