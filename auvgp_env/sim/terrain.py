"""Seabed height field on a regular grid: bilinear height/gradient queries (ray casting: :mod:`auvgp_env.sim.raycast`).

Conventions (``docs/architecture.md``): map frame ENU, z **up** (seabed heights are
negative), metres everywhere. The grid stores heights at cell centres; the interpolant
is bilinear between centres, so the queryable extent runs from the first to the last
cell centre on each axis.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.raycast import RayCaster, clip_fast

__all__ = ["Terrain"]

# Relative tolerance for "uniformly spaced" coordinates: loaders resample anything worse.
_SPACING_RTOL = 1e-6


def _as_axis(v: ArrayLike, axis: str) -> NDArray[np.float64]:
    """Validate one coordinate axis (strictly increasing, uniform) and return it exactly uniform."""
    a = np.asarray(v, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"terrain {axis} coordinates must be a 1-D array, got shape {a.shape}")
    if a.size < 2:
        raise ValueError(
            f"terrain needs at least 2 cells along {axis} (at least a 2x2 grid), got {a.size}"
        )
    if not np.all(np.isfinite(a)):
        raise ValueError(f"terrain {axis} coordinates contain NaN or inf")
    d = np.diff(a)
    if not np.all(d > 0):
        raise ValueError(
            f"terrain {axis} coordinates must be strictly increasing (monotonic); "
            f"first bad step at index {int(np.argmin(d > 0))}: sort the grid or flip the axis"
        )
    step = (a[-1] - a[0]) / (a.size - 1)
    if np.max(np.abs(d - step)) > _SPACING_RTOL * step:
        raise ValueError(
            f"terrain {axis} coordinates must be uniformly spaced (max deviation "
            f"{np.max(np.abs(d - step)):.3g} m from the mean step {step:.6g} m); "
            "resample the grid, e.g. with auvgp_env.sim.terrain_io.load_terrain"
        )
    # Rebuild from the end points so every query uses the same exact uniform lattice.
    out = a[0] + step * np.arange(a.size, dtype=np.float64)
    out[-1] = a[-1]
    return out


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a.setflags(write=False)
    return a


class Terrain(RayCaster):
    """A seabed height field ``z(x, y)`` on a regular grid in the map frame.

    Parameters
    ----------
    z:
        ``(ny, nx)`` seabed heights (m, z up, so negative below the sea surface); row ``j``
        is at ``y[j]``, column ``i`` at ``x[i]``. Must be finite: fill holes first
        (``auvgp_env.sim.terrain_io.load_terrain(..., fill_holes="nearest")``).
    x, y:
        ``(nx,)`` and ``(ny,)`` cell-centre coordinates (m, map frame), strictly increasing
        and uniformly spaced.
    name:
        Short label (e.g. the generator or file name).
    metadata:
        JSON-serialisable dict (source, seed, projection, filled cell count, ...).
    """

    def __init__(
        self,
        z: ArrayLike,
        x: ArrayLike,
        y: ArrayLike,
        name: str = "custom",
        metadata: Mapping[str, Any] | None = None,
    ) -> None:
        zz = np.array(z, dtype=np.float64, copy=True)
        if zz.ndim != 2:
            raise ValueError(f"terrain z must be a 2-D (ny, nx) array, got shape {zz.shape}")
        if zz.shape[0] < 2 or zz.shape[1] < 2:
            raise ValueError(
                f"terrain needs at least a 2x2 grid of cells, got shape {zz.shape} "
                "(empty or single-row/column grids cannot be interpolated)"
            )
        xx = _as_axis(x, "x")
        yy = _as_axis(y, "y")
        if zz.shape != (yy.size, xx.size):
            raise ValueError(
                f"terrain z has shape {zz.shape} but (len(y), len(x)) = {(yy.size, xx.size)}; "
                "z must be indexed [row=y, column=x]"
            )
        n_nan = int(np.count_nonzero(~np.isfinite(zz)))
        if n_nan:
            raise ValueError(
                f"terrain z has {n_nan} NaN/inf cells (holes); fill them before building a "
                "Terrain, e.g. auvgp_env.sim.terrain_io.load_terrain(path, fill_holes='nearest' "
                "or 'linear')"
            )
        md = dict(metadata) if metadata is not None else {}
        try:
            json.dumps(md)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"terrain metadata must be JSON-serialisable: {exc}") from None

        self._z = _readonly(zz)
        self._x = _readonly(xx)
        self._y = _readonly(yy)
        self._zflat = self._z.reshape(-1)
        self._name = str(name)
        self._metadata = md
        self._dx = (xx[-1] - xx[0]) / (xx.size - 1)
        self._dy = (yy[-1] - yy[0]) / (yy.size - 1)
        self._zmin = float(zz.min())
        self._zmax = float(zz.max())
        # Bound on the horizontal slope |grad h| of the bilinear interpolant: each gradient
        # component on a cell lies between its two parallel edge differences.
        lx = float(np.max(np.abs(np.diff(zz, axis=1)))) / self._dx
        ly = float(np.max(np.abs(np.diff(zz, axis=0)))) / self._dy
        self._slope_bound = float(np.hypot(lx, ly))
        # Slab where a hit is possible; the z range is padded so a flat (zmin == zmax) bed
        # still gives a non-empty interval and f(t0) > 0 > f(t1) holds strictly for rays
        # that cross the whole slab.
        pad = 1e-3 * (1.0 + self._zmax - self._zmin)
        self._slab_lo = _readonly(np.array([xx[0], yy[0], self._zmin - pad]))
        self._slab_hi = _readonly(np.array([xx[-1], yy[-1], self._zmax + pad]))
        self._inv_cell = _readonly(np.array([1.0 / self._dx, 1.0 / self._dy]))
        # Largest lower-left node index per axis, as floats for clipping.
        self._cell_hi = _readonly(np.array([xx.size - 2.0, yy.size - 2.0]))

    # ------------------------------------------------------------------ properties
    @property
    def x(self) -> NDArray[np.float64]:
        """``(nx,)`` cell-centre x coordinates (m, map frame, east), read-only."""
        return self._x

    @property
    def y(self) -> NDArray[np.float64]:
        """``(ny,)`` cell-centre y coordinates (m, map frame, north), read-only."""
        return self._y

    @property
    def z(self) -> NDArray[np.float64]:
        """``(ny, nx)`` seabed heights (m, z up), read-only."""
        return self._z

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` (m): the outermost cell centres, the queryable domain."""
        return (float(self._x[0]), float(self._x[-1]), float(self._y[0]), float(self._y[-1]))

    @property
    def resolution(self) -> tuple[float, float]:
        """``(dx, dy)`` cell size (m)."""
        return (float(self._dx), float(self._dy))

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)`` grid shape."""
        return (int(self._z.shape[0]), int(self._z.shape[1]))

    @property
    def name(self) -> str:
        """Short label of the terrain."""
        return self._name

    @property
    def metadata(self) -> dict[str, Any]:
        """JSON-serialisable metadata dict (source, seed, projection, filled cells, ...)."""
        return self._metadata

    @property
    def depth_range(self) -> tuple[float, float]:
        """``(zmin, zmax)`` (m, z up) over the grid."""
        return (self._zmin, self._zmax)

    def __repr__(self) -> str:
        x0, x1, y0, y1 = self.extent
        return (
            f"Terrain(name={self._name!r}, shape={self.shape}, extent=({x0:.1f}, {x1:.1f}, "
            f"{y0:.1f}, {y1:.1f}) m, resolution=({self._dx:.3g}, {self._dy:.3g}) m, "
            f"z=[{self._zmin:.1f}, {self._zmax:.1f}] m)"
        )

    # ------------------------------------------------------------------ queries
    def contains(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.bool_]:
        """Whether map-frame points ``(x, y)`` (m, broadcasting) lie inside the extent (inclusive)."""
        xa = np.asarray(x, dtype=np.float64)
        ya = np.asarray(y, dtype=np.float64)
        return (
            (xa >= self._x[0]) & (xa <= self._x[-1]) & (ya >= self._y[0]) & (ya <= self._y[-1])
        )

    def _cell(
        self, xa: NDArray[np.float64], ya: NDArray[np.float64]
    ) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.float64]]:
        """Flat index of the lower-left node and fractional offsets; inputs must be inside."""
        nx, ny = self._x.size, self._y.size
        u = (xa - self._x[0]) / self._dx
        v = (ya - self._y[0]) / self._dy
        fi = clip_fast(np.floor(u), 0.0, nx - 2.0)
        fj = clip_fast(np.floor(v), 0.0, ny - 2.0)
        idx = (fj * nx + fi).astype(np.intp)
        return idx, u - fi, v - fj

    def _corners(
        self, idx: NDArray[np.intp]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        nx = self._x.size
        zf = self._zflat
        return zf[idx], zf[idx + 1], zf[idx + nx], zf[idx + nx + 1]

    def _height_inside(self, xa: NDArray[np.float64], ya: NDArray[np.float64]) -> NDArray[np.float64]:
        """Bilinear height for points already clamped into the extent (no NaN handling)."""
        idx, fx, fy = self._cell(xa, ya)
        z00, z10, z01, z11 = self._corners(idx)
        a = z00 + fx * (z10 - z00)
        b = z01 + fx * (z11 - z01)
        return a + fy * (b - a)

    def _prepare(
        self, x: ArrayLike, y: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        xa, ya = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        inside = self.contains(xa, ya)
        # Replace outside/NaN points by the origin so index arithmetic never sees NaN.
        xs = np.where(inside, xa, self._x[0])
        ys = np.where(inside, ya, self._y[0])
        return xs, ys, inside

    def height(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.float64]:
        """Bilinear seabed height (m, z up) at map-frame ``(x, y)`` (m); broadcasts; NaN outside."""
        xs, ys, inside = self._prepare(x, y)
        h = self._height_inside(xs, ys)
        return np.where(inside, h, np.nan)

    def gradient(
        self, x: ArrayLike, y: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(dz/dx, dz/dy)`` (m/m) of the bilinear interpolant at ``(x, y)``; NaN outside.

        Exactly the derivative of :meth:`height` inside a cell; on a cell boundary the
        cell above/right is used (the last cell on the upper edge of the grid).
        """
        xs, ys, inside = self._prepare(x, y)
        idx, fx, fy = self._cell(xs, ys)
        z00, z10, z01, z11 = self._corners(idx)
        dzdx = ((z10 - z00) + fy * (z11 - z01 - z10 + z00)) / self._dx
        dzdy = ((z01 - z00) + fx * (z11 - z01 - z10 + z00)) / self._dy
        return np.where(inside, dzdx, np.nan), np.where(inside, dzdy, np.nan)

    def sample_grid(
        self, n: int = 100
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Regular ``n x n`` sampling of the extent: ``(X, Y, Z)`` each ``(n, n)`` (m), rows along y."""
        n = int(n)
        if n < 2:
            raise ValueError(f"sample_grid needs n >= 2, got {n}")
        x0, x1, y0, y1 = self.extent
        X, Y = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
        return X, Y, self.height(X, Y)
