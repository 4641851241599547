"""``RasterPredictor``: an SVGP map's posterior mean and latent variance precomputed on a regular
grid, answered by bilinear lookup (O(1) per query; the fast path of the particle filter).

Implements ``maps.predictor.MapPredictor`` (map frame, m; z up; variance in m²) and is registered
as ``"raster"`` in its registry. The grid holds the *latent* variance; ``predict`` applies the
map's calibration (``maps.calibration``) to it, and ``to_arrays``/``from_arrays`` carry that
calibration along (the environments' on-disk raster cache).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from maps.calibration import MapCalibration
from maps.compiled import CUDA_CHUNK, CompiledPredictor, resolve_device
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
    counted in ``n_outside`` (``n_nan`` for non-finite ones) out of ``n_queries``. Every
    returned variance (grid and prior) goes through ``calibration`` (the source's), as in
    ``CompiledPredictor.predict``; ``var_grid`` and ``prior_variance`` stay latent.

    Args:
        source: an ``SVGPMap`` (compiled internally in float64) or any ``CompiledPredictor``.
        resolution_m: grid spacing (m).
        margin_m: extension of the grid beyond the map extent on every side (m).
        device: where an ``SVGPMap`` source is evaluated (``"cpu"``, ``"cuda"``, ``"auto"``:
            ``maps.compiled.resolve_device``; a ``CompiledPredictor`` source keeps its own). The
            build is one batched float64 ``predict_latent`` over all nodes (mean and variance),
            in blocks of 512 queries on the CPU and ``CUDA_CHUNK`` on a GPU.
    """

    def __init__(
        self, source: SVGPParameters | CompiledPredictor, resolution_m: float = 1.0, margin_m: float = 0.0,
        device: str = "cpu",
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
            dev = resolve_device(device, flag="device")
            big: dict[str, Any] = {} if dev.type == "cpu" else {"chunk_size": CUDA_CHUNK}
            comp = CompiledPredictor(source, dtype=np.float64, device=dev, **big)
        else:
            raise ValueError("RasterPredictor source must be an SVGPMap or a CompiledPredictor")
        self.extent = comp.extent
        # The compiled map it was built from answers the joint covariance queries of the
        # correlated likelihood (a raster read back from arrays has none until attached).
        self.covariance_source: CompiledPredictor | None = comp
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
        self.calibration: MapCalibration = comp.calibration
        # Flattened (ny*nx,) copies: one gather per corner in the hot path.
        self._m = np.ascontiguousarray(mean.reshape(-1))
        self._v = np.ascontiguousarray(var.reshape(-1))
        self.reset_counters()

    def attach_covariance(self, source: SVGPParameters | CompiledPredictor) -> None:
        """Give a raster read back from arrays the map its joint covariances come from.

        ``source``: the ``SVGPMap`` the grid was built from (compiled here, float64) or its
        ``CompiledPredictor``. Needed by :meth:`predict_covariance` (the correlated likelihood).
        """
        if isinstance(source, CompiledPredictor):
            self.covariance_source = source
        elif isinstance(source, SVGPParameters):
            self.covariance_source = CompiledPredictor(source, dtype=np.float64)
        else:
            raise ValueError("attach_covariance needs an SVGPMap or a CompiledPredictor")

    def predict_covariance(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Latent posterior covariance ``(..., n, n)`` (m²) between the points of ``xy`` ``(..., n, 2)``.

        Exact, from the SVGP the raster was built from (``CompiledPredictor.predict_covariance``):
        a grid of variances has no covariances. A raster without a source (``from_arrays``) is a
        ValueError naming the fix (:meth:`attach_covariance`).
        """
        if self.covariance_source is None:
            raise ValueError("this raster has no SVGP map to take covariances from (it was read back from arrays); "
                             "call raster.attach_covariance(svgp_map) or build it with make_predictor('raster', svgp_map)")
        return self.covariance_source.predict_covariance(xy)

    # Array fields of ``to_arrays`` / ``from_arrays``: grids and axes, then the scalars.
    ARRAY_FIELDS = ("x", "y", "mean_grid", "var_grid")
    SCALAR_FIELDS = ("resolution_m", "margin_m", "noise", "prior_mean", "prior_variance")
    # The calibration as 0-d arrays; error_correlation_m 0 stands for None (white model error).
    CALIBRATION_FIELDS = ("calibration_variance_scale", "calibration_model_error_var_m2",
                          "calibration_error_correlation_m")

    def to_arrays(self) -> dict[str, NDArray[np.float64]]:
        """The predictor as plain float64 arrays (``extent`` (4,), grids, axes, 0-d scalars): an npz's members."""
        out = {k: np.asarray(getattr(self, k), dtype=np.float64) for k in (*self.ARRAY_FIELDS, *self.SCALAR_FIELDS)}
        out["extent"] = np.asarray(self.extent, dtype=np.float64)
        cal = self.calibration
        for k, v in zip(self.CALIBRATION_FIELDS, (cal.variance_scale, cal.model_error_var_m2,
                                                  cal.error_correlation_m or 0.0)):
            out[k] = np.asarray(v, dtype=np.float64)
        return out

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, ArrayLike]) -> RasterPredictor:
        """Rebuild a predictor from :meth:`to_arrays` output, checked (no SVGP evaluation).

        Raises ``ValueError`` naming the field when a value is missing, not real and finite, a
        grid is not ``(len(y), len(x))``, an axis is not spaced ``resolution_m`` apart from
        ``extent − margin_m``, a variance is negative or the extent is not ordered.
        """
        # The calibration fields are required too: an older array set (written before calibration
        # existed) is refused, so a cache entry is rebuilt rather than read without its calibration.
        fields = (*cls.ARRAY_FIELDS, *cls.SCALAR_FIELDS, *cls.CALIBRATION_FIELDS, "extent")
        missing = [k for k in fields if k not in arrays]
        if missing:
            raise ValueError(f"raster arrays lack {missing}")
        a: dict[str, NDArray[np.float64]] = {}
        for k in fields:
            v = np.asarray(arrays[k])
            if v.dtype.kind not in "fiu" or not np.all(np.isfinite(v)):
                raise ValueError(f"raster field {k!r} must be real and finite, got dtype {v.dtype}")
            a[k] = v.astype(np.float64)
        x, y, res, margin = a["x"], a["y"], float(a["resolution_m"]), float(a["margin_m"])
        ext = a["extent"]
        if ext.shape != (4,) or not (ext[0] < ext[1] and ext[2] < ext[3]):
            raise ValueError(f"raster extent must be (xmin < xmax, ymin < ymax), got {ext.tolist()}")
        if not (res > 0 and margin >= 0) or x.ndim != 1 or y.ndim != 1 or min(x.size, y.size) < 2:
            raise ValueError(f"raster axes must be 1-D with >= 2 nodes, resolution_m > 0 and margin_m >= 0; got "
                             f"x {x.shape}, y {y.shape}, resolution_m {res}, margin_m {margin}")
        for name, axis, lo in (("x", x, ext[0]), ("y", y, ext[2])):
            want = lo - margin + res * np.arange(axis.size)
            if not np.allclose(axis, want, rtol=0.0, atol=1e-9 * max(1.0, float(np.abs(want).max()))):
                raise ValueError(f"raster axis {name!r} is not spaced resolution_m={res} m from the extent")
        for name in ("mean_grid", "var_grid"):
            if a[name].shape != (y.size, x.size):
                raise ValueError(f"raster {name} must have shape {(y.size, x.size)}, got {a[name].shape}")
        if (a["var_grid"] < 0).any() or a["noise"] < 0 or a["prior_variance"] < 0:
            raise ValueError("raster variances (var_grid, noise, prior_variance) must be >= 0")
        r = cls.__new__(cls)
        r.extent = (float(ext[0]), float(ext[1]), float(ext[2]), float(ext[3]))
        r.resolution_m, r.margin_m = res, margin
        r.x, r.y, r.mean_grid, r.var_grid = x, y, a["mean_grid"], a["var_grid"]
        r.noise, r.prior_mean, r.prior_variance = float(a["noise"]), float(a["prior_mean"]), float(a["prior_variance"])
        ell = float(a["calibration_error_correlation_m"])
        r.calibration = MapCalibration(float(a["calibration_variance_scale"]),
                                       float(a["calibration_model_error_var_m2"]), ell if ell > 0 else None)
        r._m = np.ascontiguousarray(r.mean_grid.reshape(-1))
        r._v = np.ascontiguousarray(r.var_grid.reshape(-1))
        r.covariance_source = None
        r.reset_counters()
        return r

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)`` grid nodes."""
        return (self.y.size, self.x.size)

    def predict(self, xy: ArrayLike, include_noise: bool = False) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Bilinearly interpolated posterior mean z (m) and variance (m²) at ``xy`` ``(..., 2)``."""
        q, shape, ok = as_queries(xy)
        n = q.shape[0]
        nx, ny = self.x.size, self.y.size
        # A product with the reciprocal, not a division: the batched filter's compiled look-up does
        # the same (a division there sits on the load's critical path), so both give equal bits;
        # for a power-of-two resolution it is the quotient exactly.
        inv_res = 1.0 / self.resolution_m
        fx = (q[:, 0] - self.x[0]) * inv_res
        fy = (q[:, 1] - self.y[0]) * inv_res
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
        var = self.calibration.variance(var)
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
