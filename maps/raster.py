"""``RasterPredictor``: an SVGP map's posterior mean and latent variance precomputed on a regular
grid, answered by bilinear lookup (O(1) per query; the fast path of the particle filter).

Implements ``maps.predictor.MapPredictor`` (map frame, m; z up; variance in m²) and is registered
as ``"raster"`` in its registry.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from maps.compiled import CompiledPredictor
from maps.predictor import QueryCounters, as_queries, register_predictor
from maps.svgp_model import SVGPParameters

__all__ = ["RasterPredictor"]

# A raster larger than this many nodes is refused (it would take minutes and GBs to build).
_MAX_RASTER_NODES = 16_000_000


class RasterPredictor(QueryCounters):
    """Posterior mean and latent variance precomputed on a regular grid; bilinear lookup.

    The grid nodes run from ``extent − margin_m`` to ``extent + margin_m`` every
    ``resolution_m`` metres on both axes (the last node is placed at or beyond the upper
    bound). Lookup is vectorised and O(1) per query. Queries outside the grid (or NaN) are
    answered with the prior: ``prior_mean`` and ``prior_variance`` (``+ noise``); they are
    counted in ``n_outside`` (``n_nan`` for non-finite ones) out of ``n_queries``.

    Args:
        source: an ``SVGPMap`` (compiled internally in float64) or any ``CompiledPredictor``.
        resolution_m: grid spacing (m).
        margin_m: extension of the grid beyond the map extent on every side (m).
    """

    def __init__(
        self, source: SVGPParameters | CompiledPredictor, resolution_m: float = 1.0, margin_m: float = 0.0
    ) -> None:
        res = float(resolution_m)
        margin = float(margin_m)
        if not (math.isfinite(res) and res > 0):
            raise ValueError(f"raster resolution_m must be a positive number of metres, got {resolution_m}")
        if not (math.isfinite(margin) and margin >= 0):
            raise ValueError(f"raster margin_m must be >= 0 metres, got {margin_m}")
        if isinstance(source, CompiledPredictor):
            comp = source
        elif isinstance(source, SVGPParameters):  # an SVGPMap, checked structurally (no import of maps.svgp_map)
            comp = CompiledPredictor(source, dtype=np.float64)
        else:
            raise ValueError("RasterPredictor source must be an SVGPMap or a CompiledPredictor")
        self.extent = comp.extent
        x0, x1, y0, y1 = self.extent
        nx = int(math.ceil((x1 - x0 + 2 * margin) / res - 1e-9)) + 1
        ny = int(math.ceil((y1 - y0 + 2 * margin) / res - 1e-9)) + 1
        nx, ny = max(nx, 2), max(ny, 2)
        if nx * ny > _MAX_RASTER_NODES:
            raise ValueError(
                f"raster of {nx}×{ny} nodes at {res} m is too large (limit {_MAX_RASTER_NODES}); "
                "use a coarser resolution_m"
            )
        self.resolution_m = res
        self.margin_m = margin
        self.x = x0 - margin + res * np.arange(nx)
        self.y = y0 - margin + res * np.arange(ny)
        gx, gy = np.meshgrid(self.x, self.y)  # (ny, nx): row = y, column = x
        mean, var = comp.predict_latent(np.stack([gx, gy], axis=-1))
        self.mean_grid = mean
        self.var_grid = var
        self.noise = comp.noise
        self.prior_mean = comp.constant_mean
        self.prior_variance = comp.outputscale
        # Flattened (ny*nx,) copies: one gather per corner in the hot path.
        self._m = np.ascontiguousarray(mean.reshape(-1))
        self._v = np.ascontiguousarray(var.reshape(-1))
        self.reset_counters()

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)`` grid nodes."""
        return (self.y.size, self.x.size)

    def predict(self, xy: ArrayLike, include_noise: bool = False) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Bilinearly interpolated posterior mean z (m) and variance (m²) at ``xy`` ``(..., 2)``."""
        q, shape, ok = as_queries(xy)
        n = q.shape[0]
        nx, ny = self.x.size, self.y.size
        fx = (q[:, 0] - self.x[0]) / self.resolution_m
        fy = (q[:, 1] - self.y[0]) / self.resolution_m
        inside = ok & (fx >= 0) & (fx <= nx - 1) & (fy >= 0) & (fy <= ny - 1)
        fx = np.where(inside, fx, 0.0)
        fy = np.where(inside, fy, 0.0)
        i = np.minimum(fx.astype(np.intp), nx - 2)
        j = np.minimum(fy.astype(np.intp), ny - 2)
        tx = fx - i
        ty = fy - j
        k = j * nx + i
        w00 = (1 - tx) * (1 - ty)
        w10 = tx * (1 - ty)
        w01 = (1 - tx) * ty
        w11 = tx * ty
        m, v = self._m, self._v
        mean = w00 * m[k] + w10 * m[k + 1] + w01 * m[k + nx] + w11 * m[k + nx + 1]
        var = w00 * v[k] + w10 * v[k + 1] + w01 * v[k + nx] + w11 * v[k + nx + 1]
        out = ~inside
        mean[out] = self.prior_mean
        var[out] = self.prior_variance
        mean[~ok] = np.nan
        var[~ok] = np.nan
        if include_noise:
            var += self.noise
        self.n_queries += n
        self.n_nan += int(n - np.count_nonzero(ok))
        self.n_outside += int(np.count_nonzero(ok & ~inside))
        return mean.reshape(shape), var.reshape(shape)


def _make_raster(svgp_map: SVGPParameters, *, resolution_m: float = 1.0, **options: Any) -> RasterPredictor:
    """Registry factory ``"raster"``: a ``RasterPredictor`` every ``resolution_m`` m (``margin_m`` option)."""
    return RasterPredictor(svgp_map, resolution_m=resolution_m, **options)


register_predictor("raster", _make_raster)
