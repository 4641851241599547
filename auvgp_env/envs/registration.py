"""Registration of the auvgp environments with Gymnasium (idempotent, string entry points only).

Nothing heavy is imported here: the entry points are ``"module:Class"`` strings, so
``import auvgp_env`` does not import torch, ``maps`` or ``agents``; they load when an
environment is constructed.

Spawned and forkserver workers (``SubprocVecEnv``, ``AsyncVectorEnv``) start with Gymnasium's
bare registry; Gymnasium 1.x has no plugin hook that would import this package there. Name the
module in the id, ``"auvgp_env:auvgp_env/FilterTuning-v1"``, and ``gym.make`` imports it (and so
registers the ids) in the worker; see docs/environments.md ("Vectorised training").
"""

from __future__ import annotations

from gymnasium.envs.registration import WrapperSpec, register, registry

__all__ = ["ENV_IDS", "MODULE_PREFIX", "register_envs"]

# Prefix that makes an id importable in a fresh process: gym.make("auvgp_env:" + id).
MODULE_PREFIX = "auvgp_env:"

# id -> (entry point, max_episode_steps). -v0: a TimeLimit matching the default episode_steps;
# -v1: none, episode_steps is the one episode-length knob (EpisodeBudget hands gym.make's
# max_episode_steps to the env).
ENV_IDS: dict[str, tuple[str, int | None]] = {
    "auvgp_env/TerrainLocalization-v0": ("auvgp_env.envs.terrain_localization:TerrainLocalizationEnv", 200),
    "auvgp_env/FilterTuning-v0": ("auvgp_env.envs.filter_tuning:FilterTuningEnv", 200),
    "auvgp_env/ActiveLocalization-v0": ("auvgp_env.envs.active_localization:ActiveLocalizationEnv", 200),
    "auvgp_env/TerrainLocalization-v1": ("auvgp_env.envs.terrain_localization:TerrainLocalizationV1Env", None),
    "auvgp_env/FilterTuning-v1": ("auvgp_env.envs.filter_tuning:FilterTuningV1Env", None),
    "auvgp_env/ActiveLocalization-v1": ("auvgp_env.envs.active_localization:ActiveLocalizationV1Env", None),
}

# Applied by gym.make outside its TimeLimit, so it can read max_episode_steps (auvgp_env.envs.budget).
_BUDGET = WrapperSpec(name="EpisodeBudget", entry_point="auvgp_env.envs.budget:EpisodeBudget", kwargs={})


def register_envs() -> None:
    """Register every id in :data:`ENV_IDS` once (a second call, or a re-import, is a no-op)."""
    for env_id, (entry_point, steps) in ENV_IDS.items():
        if env_id in registry:
            continue
        wrappers = (_BUDGET,) if env_id.endswith("-v1") else ()
        register(id=env_id, entry_point=entry_point, max_episode_steps=steps, additional_wrappers=wrappers)
