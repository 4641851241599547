"""The one interface through which the filter and the environments query a map, and the query
checks and counters every predictor shares."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["MapPredictor", "QueryCounters", "as_queries"]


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
    ok = np.isfinite(q).all(axis=1)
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
