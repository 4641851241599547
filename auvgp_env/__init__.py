"""auvgp-env: SVGP bathymetric maps, SVGP particle-filter localization and Gymnasium environments for AUVs.

Importing the package registers the environment ids with Gymnasium and nothing else: the
registry holds string entry points, so no torch, ``maps`` or ``agents`` module is loaded here
(an import-linter contract in pyproject.toml keeps it so).
"""

from auvgp_env.envs.registration import register_envs
from auvgp_env.version import __version__

__all__ = ["__version__"]

register_envs()  # idempotent
