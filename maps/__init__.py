"""SVGP bathymetric maps: training (DI and MC-sampled UI), map files, fast prediction, evaluation.

Importing the package imports the predictor modules built from a map (``maps.compiled``,
``maps.raster``); each registers itself in ``maps.predictor``'s registry, so
``predictor_names()`` and ``make_predictor`` see every predictor whichever ``maps`` module was
imported first (CLI choices and config validators need the names before any map exists).
"""

from maps import compiled, raster  # noqa: F401  (imported for their registry entries)
from maps.predictor import MapPredictor

__all__ = ["MapPredictor"]
