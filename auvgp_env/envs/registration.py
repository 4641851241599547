"""Registration of the auvgp environments with Gymnasium (idempotent, string entry points only).

Nothing heavy is imported here: the entry points are ``"module:Class"`` strings, so
``import auvgp_env`` does not import torch, ``maps`` or ``agents``; they load when an
environment is constructed.

The ``-v1`` ids also name a native vector env (``vector_entry_point``, string too), so
``gym.make_vec(id, num_envs=E)`` (mode ``"vector_entry_point"``, the default when one is
registered) builds ``E`` envs stepped as one batch (``auvgp_env.envs.vector_env``);
``vectorization_mode="sync"`` still gives ``SyncVectorEnv`` of ``gym.make`` envs.

Spawned and forkserver workers (``SubprocVecEnv``, ``AsyncVectorEnv``) start with Gymnasium's
bare registry; Gymnasium 1.x has no plugin hook that would import this package there. Name the
module in the id, ``"auvgp_env:auvgp_env/FilterTuning-v1"``, and ``gym.make`` imports it (and so
registers the ids) in the worker; see docs/environments.md ("Vectorised training").
"""

from __future__ import annotations

from gymnasium.envs.registration import WrapperSpec, register, registry

__all__ = ["ENV_IDS", "MODULE_PREFIX", "VECTOR_ENTRY_POINTS", "SingleEnvWrappers", "register_envs"]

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

# -v1 id -> its native vector env (gym.make_vec's vector_entry_point).
VECTOR_ENTRY_POINTS: dict[str, str] = {
    "auvgp_env/TerrainLocalization-v1": "auvgp_env.envs.terrain_localization_vector:TerrainLocalizationVectorEnv",
    "auvgp_env/FilterTuning-v1": "auvgp_env.envs.filter_tuning_vector:FilterTuningVectorEnv",
    "auvgp_env/ActiveLocalization-v1": "auvgp_env.envs.active_localization_vector:ActiveLocalizationVectorEnv",
}

# Applied by gym.make outside its TimeLimit, so it can read max_episode_steps (auvgp_env.envs.budget).
_BUDGET = WrapperSpec(name="EpisodeBudget", entry_point="auvgp_env.envs.budget:EpisodeBudget", kwargs={})


class SingleEnvWrappers(tuple[WrapperSpec, ...]):
    """A spec's ``additional_wrappers`` that apply to ``gym.make``'s single env only.

    ``gym.make_vec(..., vectorization_mode="vector_entry_point")`` refuses a spec whose
    ``additional_wrappers`` has a length (gymnasium 1.4: it cannot wrap a vector env's sub-envs).
    The -v1 ids' one wrapper, ``EpisodeBudget``, is built into the vector envs (their
    ``max_episode_steps`` argument), so this tuple reports a length of 0 to that check while
    ``gym.make`` -- which slices and iterates it -- still applies the wrapper (slicing and
    iteration read the stored items, not ``__len__``). tests/test_vector_env.py covers both paths.
    """

    __slots__ = ()

    def __len__(self) -> int:
        return 0


def register_envs() -> None:
    """Register every id in :data:`ENV_IDS` once (a second call, or a re-import, is a no-op)."""
    for env_id, (entry_point, steps) in ENV_IDS.items():
        if env_id in registry:
            continue
        wrappers = SingleEnvWrappers((_BUDGET,)) if env_id.endswith("-v1") else ()
        register(id=env_id, entry_point=entry_point, max_episode_steps=steps, additional_wrappers=wrappers,
                 vector_entry_point=VECTOR_ENTRY_POINTS.get(env_id))
