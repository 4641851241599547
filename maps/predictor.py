"""The one interface through which the filter and the environments query a map, the query
checks and counters every predictor shares, and the registry of predictors built from a map.

Registry: ``make_predictor(name, svgp_map, resolution_m=..., **options)`` builds the predictor
registered under ``name`` (``predictor_names()`` lists them, e.g. for CLI choices). Each
predictor module registers itself at import time with ``register_predictor``: its name and
factory sit next to the class. ``maps/__init__.py`` imports every predictor module, so the
registry is complete as soon as any ``maps`` module has been imported (importing
``maps.predictor`` runs the package ``__init__`` first). Adding a predictor: a module with its
class and ``register_predictor`` line, plus its name in the import line of ``maps/__init__``.
This module itself imports no other ``maps`` module: the predictors import it, never the
reverse, so there is no cycle.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "MapPredictor",
    "PredictorFactory",
    "QueryCounters",
    "as_queries",
    "make_predictor",
    "predictor_names",
    "register_predictor",
]


@runtime_checkable
class MapPredictor(Protocol):
    """A bathymetric map that answers batched depth queries.

    ``extent`` is ``(xmin, xmax, ymin, ymax)`` of the area the map was trained on (map frame, m).
    """

    extent: tuple[float, float, float, float]

    def predict(self, xy: ArrayLike, include_noise: bool = False) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Posterior mean z (m) and variance (m²) at ``xy`` ``(..., 2)`` (map frame, m).

        Returns arrays of shape ``xy.shape[:-1]``. With ``include_noise`` the likelihood
        (measurement) noise variance is added to the latent variance.
        """
        ...


def as_queries(xy: ArrayLike) -> tuple[NDArray[np.float64], tuple[int, ...], NDArray[np.bool_]]:
    """Validate map-frame queries ``(..., 2)`` (m) → ``(q (n, 2) float64, leading shape, finite rows)``."""
    try:
        a = np.asarray(xy)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"map queries must be a numeric array of shape (..., 2) in metres: {exc}") from None
    if a.dtype.kind == "c":
        raise ValueError(f"map queries must be real numbers (x, y in metres), got complex dtype {a.dtype}")
    if a.dtype.kind not in "iuf":
        raise ValueError(
            f"map queries must be a real numeric array (x, y in metres), got dtype {a.dtype}; "
            "convert with np.asarray(xy, dtype=float)"
        )
    if a.ndim == 0 or a.shape[-1] != 2:
        raise ValueError(f"map queries must have shape (..., 2) = (x, y) in metres, got shape {a.shape}")
    shape = a.shape[:-1]
    q = np.ascontiguousarray(a.reshape(-1, 2), dtype=np.float64)
    ok = np.asarray(np.isfinite(q).all(axis=1), dtype=np.bool_)
    return q, shape, ok


class QueryCounters:
    """Query counters shared by all predictors (reset with ``reset_counters``)."""

    n_queries: int
    n_nan: int
    n_outside: int

    def reset_counters(self) -> None:
        """Zero ``n_queries``, ``n_nan`` (non-finite queries) and ``n_outside``."""
        self.n_queries = 0
        self.n_nan = 0
        self.n_outside = 0


# factory(svgp_map, resolution_m=..., **options) -> predictor. ``svgp_map`` is a
# ``maps.svgp_map.SVGPMap``; typed ``Any`` here because svgp_map imports the predictor modules
# (which import this one), so naming it would close an import cycle.
PredictorFactory = Callable[..., MapPredictor]

_REGISTRY: dict[str, PredictorFactory] = {}


def register_predictor(name: str, factory: PredictorFactory) -> None:
    """Register ``factory(svgp_map, *, resolution_m, **options) -> MapPredictor`` under ``name``.

    ``resolution_m`` (m) is always passed; factories that have no grid ignore it. Registering
    an existing name again replaces it (so a module can be reloaded); an empty name or a
    non-callable factory is a ``ValueError``.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"predictor name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise ValueError(f"predictor factory for {name!r} must be callable, got {type(factory).__name__}")
    _REGISTRY[name] = factory


def predictor_names() -> tuple[str, ...]:
    """Names accepted by ``make_predictor``, sorted (e.g. ``("compiled", "raster")``)."""
    return tuple(sorted(_REGISTRY))


def make_predictor(name: str, svgp_map: Any, *, resolution_m: float = 1.0, **options: Any) -> MapPredictor:
    """The predictor registered as ``name`` built from ``svgp_map`` (a ``maps.svgp_map.SVGPMap``).

    ``"raster"``: a ``RasterPredictor`` grid every ``resolution_m`` metres over the map extent;
    ``"compiled"``: the exact float64 ``CompiledPredictor`` (``resolution_m`` ignored).
    ``options`` go to the factory (e.g. ``margin_m`` for the raster). Unknown ``name``:
    ``ValueError`` naming it and the registered ones.
    """
    factory = _REGISTRY.get(name)
    if factory is None:
        raise ValueError(f"unknown map predictor {name!r}; known predictors: {', '.join(predictor_names())}")
    return factory(svgp_map, resolution_m=resolution_m, **options)
