"""The package version, in a module of its own so that any layer may read it without importing
``auvgp_env/__init__`` (which registers the environments)."""

__version__ = "0.1.0"
