"""``EpisodeBudget``: makes ``gym.make``'s ``max_episode_steps`` and ``episode_steps`` one knob for the ``-v1`` ids.

``gym.make(id, max_episode_steps=n)`` wraps the env in a ``TimeLimit(n)`` and never tells the
env: the TimeLimit can only cut an episode short, so a replay env whose mission (or own budget)
ends at 200 steps still gave 200 steps. The ``-v1`` ids are registered without a TimeLimit and
with this wrapper as a spec ``additional_wrapper``, which ``gym.make`` applies *outside* the
TimeLimit: it reads the TimeLimit's step count and hands it to the env
(``AUVEnvBase.set_episode_steps``), which then sizes its budget and its default transect for it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from gymnasium.wrappers import TimeLimit

__all__ = ["EpisodeBudget", "time_limit_steps"]


def time_limit_steps(env: gym.Env[Any, Any]) -> int | None:
    """The step count of the outermost ``TimeLimit`` in ``env``'s wrapper chain, or None without one."""
    e: Any = env
    while isinstance(e, gym.Wrapper):
        if isinstance(e, TimeLimit):
            return int(e._max_episode_steps)  # gymnasium 1.x keeps it only under this name
        e = e.env
    return None


class EpisodeBudget(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Pass-through wrapper that gives the env ``gym.make``'s ``max_episode_steps`` (see the module docstring).

    Raises ValueError (from the env) when ``episode_steps`` was also passed with another value.
    """

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        steps = time_limit_steps(env)
        if steps is not None:
            env.unwrapped.set_episode_steps(steps)  # type: ignore[attr-defined]  # AUVEnvBase, -v1 entry points only
