"""Gymnasium environments of auvgp-env (see docs/environments.md).

``import auvgp_env`` registers ``auvgp_env/TerrainLocalization``, ``auvgp_env/FilterTuning`` and
``auvgp_env/ActiveLocalization``, each as ``-v0`` and ``-v1`` (the learning-friendly contract of
issue 13); the classes live in the submodules and are imported by Gymnasium from their string
entry points.
"""

from auvgp_env.envs.registration import ENV_IDS, register_envs

__all__ = ["ENV_IDS", "register_envs"]
