"""auvgp-env: SVGP bathymetric maps, SVGP particle-filter localization and Gymnasium environments for AUVs."""

from auvgp_env.version import __version__

__all__ = ["__version__"]


def _register() -> None:
    # Idempotent; only strings reach the registry, so no torch/maps/agents import happens here.
    try:
        from auvgp_env.envs.registration import register_envs
    except ImportError:  # gymnasium missing: the simulation and map modules still work
        return
    register_envs()


_register()
