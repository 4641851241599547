"""Registration of the auvgp environments with Gymnasium (idempotent, string entry points only).

Nothing heavy is imported here: the entry points are ``"module:Class"`` strings, so
``import auvgp_env`` does not import torch, ``maps`` or ``agents``; they load when an
environment is constructed.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

__all__ = ["ENV_IDS", "register_envs"]

# id -> (entry point, max_episode_steps). The limits match the default ``episode_steps``.
ENV_IDS: dict[str, tuple[str, int]] = {
    "auvgp_env/TerrainLocalization-v0": ("auvgp_env.envs.terrain_localization:TerrainLocalizationEnv", 200),
    "auvgp_env/FilterTuning-v0": ("auvgp_env.envs.filter_tuning:FilterTuningEnv", 200),
    "auvgp_env/ActiveLocalization-v0": ("auvgp_env.envs.active_localization:ActiveLocalizationEnv", 200),
}


def register_envs() -> None:
    """Register every id in :data:`ENV_IDS` once (a second call, or a re-import, is a no-op)."""
    for env_id, (entry_point, steps) in ENV_IDS.items():
        if env_id in registry:
            continue
        register(id=env_id, entry_point=entry_point, max_episode_steps=steps)
