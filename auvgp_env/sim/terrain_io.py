"""Loading real bathymetry grids into a :class:`~auvgp_env.sim.terrain.Terrain`.

Formats (chosen by file extension; the readers live in :mod:`auvgp_env.sim.terrain_readers`,
one registry keyed by extension):

- ``.npy``: a 2-D height array ``z[row=y, col=x]`` (row 0 at the lowest y); needs
  ``metres_per_cell``.
- ``.npz``: key ``z`` (or ``elevation``/``height``/``depth``) plus either 1-D ``x``/``y``
  (m) or ``lon``/``lat`` (degrees) cell-centre coordinates, or a scalar ``cell_size`` /
  ``metres_per_cell`` (m).
- ``.xyz``/``.txt``/``.csv``, plain or compressed (``.gz``/``.bz2``/``.xz``/single-member ``.zip``:
  ``soundings.csv.xz``): columns ``x y z`` (or ``lon lat z``), whitespace- or comma-
  separated, optional header line (names in any case, unit suffixes ignored; a mostly positive
  ``depth``/``bathymetry`` column is negated to z up). Points on a regular lattice (at least half its nodes
  present) are reshaped as a grid, missing nodes being holes; anything else is scattered
  and gridded with ``scipy.interpolate.griddata`` (linear) at ``resolution_m``, cells outside
  the convex hull of the points being holes.
- ``.tif``/``.tiff``: GeoTIFF band 1 (``rasterio``, extra ``geo``); nodata → holes.
- ``.nc``: NetCDF, GEBCO-style ``lat``/``lon``/``elevation`` (``netCDF4``, extra ``geo``).

Geographic grids (lon/lat degrees) are projected to a local metric ENU frame about the grid
centre: with pyproj (the ``geo`` extra) a local transverse Mercator (:mod:`auvgp_env.sim.crs`;
scattered points point by point, a grid resampled bilinearly onto a uniform metric grid of the
same shape), its CRS dict in ``metadata["projection"]``. Without pyproj, the fallback is a local
equirectangular projection about the grid centre on the WGS84 ellipsoid:
``x = N(lat0) cos(lat0) (lon - lon0)``, ``y = M(lat0) (lat - lat0)`` (radians), with ``M`` and
``N`` the meridional and prime-vertical radii of curvature at ``lat0``. A regular lon/lat grid
stays regular in metres. The neglected terms grow with latitude and with the distance from
the centre (meridian convergence): over a 1 km x 1 km grid, distances between any two cells
are off by at most 0.07 m at |lat0| = 45°, 0.12 m at 60° and 0.18 m at 70° (measured against
WGS84 ECEF chords; relative 1.3e-4 at 60°) and are exact near the equator, all far below a
2 m cell. Its error reaches 0.1 % above an extent of about 13 km at 45° latitude (7 km at 60°,
22 km at 30°; measured against WGS84 geodesics, pyproj's TM < 0.001 %): a warning says so.

Post-processing, in order: holes (NaN) are filled or rejected (``fill_holes``); geographic
grids are projected (centre → x = y = 0); irregular axes are resampled to a uniform
spacing; ``metres_per_cell`` overrides the cell size (keeping the lower-left cell centre);
``resolution_m`` resamples to that cell size; finally ``z = depth_scale * z + depth_offset``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.interpolate import RegularGridInterpolator, griddata

from auvgp_env.fileio import split_compression
from auvgp_env.sim.crs import EQUIRECT, crs_for_lonlat, lonlat_to_map, map_to_lonlat
from auvgp_env.sim.terrain import Terrain
from auvgp_env.sim.terrain_gen import make_terrain, terrain_names
from auvgp_env.sim.terrain_readers import MAX_CELLS, SUPPORTED_EXTENSIONS, RawTerrain, terrain_reader
from auvgp_env.sim.terrain_readers import _lattice as lattice

__all__ = ["load_terrain", "get_terrain", "project_lonlat", "unwrap_longitudes", "option_hint"]

FillMode = Literal["error", "nearest", "linear"]

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3
# Relative step tolerance below which an axis counts as uniform (same as Terrain's).
_UNIFORM_RTOL = 1e-6


# Terrain options that the terrain-loading commands expose as flags (``auvgp simulate``); the
# others are keywords of load_terrain/get_terrain only. Messages name what the user can pass.
_CLI_FLAGS = {"fill_holes": "--fill-holes", "metres_per_cell": "--metres-per-cell"}


def option_hint(keyword: str, example: str) -> str:
    """How to pass a terrain option: the Python keyword, and the CLI flag where one exists.

    ``option_hint("fill_holes", "nearest")`` →
    ``"fill_holes='nearest' (Python) or --fill-holes nearest (auvgp simulate)"``.
    """
    py = f"{keyword}={example!r}" if not example.startswith("<") else f"{keyword}={example}"
    flag = _CLI_FLAGS.get(keyword)
    if flag is None:
        return f"{py} (a load_terrain/get_terrain keyword)"
    return f"{py} (Python) or {flag} {example} (auvgp simulate)"


# ----------------------------------------------------------------------------- projection
def unwrap_longitudes(lon: NDArray[np.float64]) -> NDArray[np.float64]:
    """Longitudes (degrees) shifted by 360 where needed so they lie on the shortest arc that holds them.

    Data across the date line (179.9 and -179.9) otherwise has a midpoint near 0 and a
    ±10,000 km extent. Longitudes already within 180 degrees of each other are returned as is.
    """
    a = np.asarray(lon, dtype=np.float64)
    fin = a[np.isfinite(a)]
    if fin.size == 0 or float(fin.max() - fin.min()) <= 180.0:
        return a
    w = np.mod(a, 360.0)  # all in [0, 360): an arc across the date line becomes contiguous
    wf = w[np.isfinite(w)]
    if float(wf.max() - wf.min()) <= 180.0:
        return w
    return a  # genuinely spread over more than half the globe: leave it to the range checks


def project_lonlat(
    lon: NDArray[np.float64], lat: NDArray[np.float64], lon0: float, lat0: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Local equirectangular projection on WGS84 about ``(lon0, lat0)`` (degrees) → ``(x, y)`` (m).

    ``x`` east, ``y`` north, using the radii of curvature at ``lat0``; over a 1 km square
    distances are within 0.12 m of the true ones for ``|lat0|`` <= 60° (module docstring).
    Only the fallback without pyproj (:mod:`auvgp_env.sim.crs`): distances err by more than
    0.1 % above an extent of about 13 km at 45° latitude (7 km at 60°, 22 km at 30°, ~550 km at
    the equator; measured against pyproj's transverse Mercator and WGS84 geodesics), where
    :func:`auvgp_env.sim.crs.crs_for_lonlat` warns.
    """
    phi0 = np.radians(lat0)
    s2 = np.sin(phi0) ** 2
    n_rad = _WGS84_A / np.sqrt(1.0 - _WGS84_E2 * s2)
    m_rad = _WGS84_A * (1.0 - _WGS84_E2) / (1.0 - _WGS84_E2 * s2) ** 1.5
    dlon = (np.asarray(lon, dtype=np.float64) - lon0 + 180.0) % 360.0 - 180.0
    x = n_rad * np.cos(phi0) * np.radians(dlon)
    y = m_rad * np.radians(np.asarray(lat, dtype=np.float64) - lat0)
    return x, y


def _check_geo_range(lon: NDArray[np.float64], lat: NDArray[np.float64]) -> None:
    if np.nanmax(np.abs(lat)) > 90.0 or np.nanmin(lon) < -180.0 or np.nanmax(lon) > 360.0:
        raise ValueError(
            "geographic coordinates out of range (lon must be in [-180, 360], lat in [-90, 90] "
            "degrees); pass geographic=False (a load_terrain/get_terrain keyword) if the coordinates are metres"
        )
    if np.nanmax(np.abs(lat)) > 85.0:
        raise ValueError("grids beyond 85° latitude are not supported by the local projection")


def _looks_geographic(u: NDArray[np.float64], v: NDArray[np.float64]) -> bool:
    return bool(np.nanmax(np.abs(u)) <= 180.0 and np.nanmax(np.abs(v)) <= 90.0)


# A text table of at least this many points, unnamed as lon/lat, inside the degree ranges and spanning
# less than _GEO_SPAN_DEG on both axes looks like degrees: an error asks to choose (never silent metres).
_GEO_SPAN_DEG = 3.0
_GEO_MIN_POINTS = 20


def _decide_geographic(
    geographic: bool | None, hinted: bool, u: NDArray[np.float64], v: NDArray[np.float64], table: bool = False
) -> bool:
    """``geographic`` forces the choice; ``None`` trusts the file's lon/lat hint, and mismatches raise.

    With ``None``: lon/lat names (or a geographic CRS, degree units) whose values are outside
    [-180, 360] x [-90, 90] raise; so does a text ``table`` without such names whose values look
    like degrees (at least 20 points inside [-180, 180] x [-90, 90] spanning less than 3 on both axes).
    """
    if geographic is not None:
        return bool(geographic)
    fu, fv = u[np.isfinite(u)], v[np.isfinite(v)]
    if hinted:
        if fu.size and fv.size and (fu.min() < -180.0 or fu.max() > 360.0 or np.abs(fv).max() > 90.0):
            raise ValueError(
                "the file names its coordinates as longitude/latitude but their values are outside [-180, 360] x "
                "[-90, 90] degrees: are they metres? pass geographic=False (a load_terrain/get_terrain keyword)"
            )
        return True
    if (table and min(fu.size, fv.size) >= _GEO_MIN_POINTS and _looks_geographic(fu, fv)
            and 0.0 < float(np.ptp(fu)) < _GEO_SPAN_DEG and 0.0 < float(np.ptp(fv)) < _GEO_SPAN_DEG):
        raise ValueError(
            f"the x/y columns look like longitude/latitude degrees (inside [-180, 180] x [-90, 90], spanning less than "
            f"{_GEO_SPAN_DEG:g} on both axes) but are not named so: pass geographic=True to project them, or "
            "geographic=False if they are metres (or name the columns lon,lat / x,y)"
        )
    return False


# ----------------------------------------------------------------------------- holes
def _fill_holes(z: NDArray[np.float64], mode: str, source: str) -> tuple[NDArray[np.float64], int]:
    """Fill NaN cells of a 2-D grid; returns ``(filled, count)``."""
    holes = ~np.isfinite(z)
    n = int(np.count_nonzero(holes))
    if n == 0:
        return z, 0
    if n == z.size:
        raise ValueError(f"{source}: every cell is NaN/nodata; nothing to build a terrain from")
    if mode == "error":
        raise ValueError(
            f"{source}: {n} of {z.size} grid cells are holes (NaN/nodata); pass "
            f"{option_hint('fill_holes', 'nearest')} to copy the nearest valid cell, or "
            "'linear' to interpolate across the holes"
        )
    out = z.copy()
    if mode == "linear":
        # Interpolate from the valid ring around the holes only: a small triangulation.
        ring = ndimage.binary_dilation(holes, iterations=2) & ~holes
        rj, ri = np.nonzero(ring)
        hj, hi = np.nonzero(holes)
        if rj.size >= 3:
            try:
                vals = griddata(
                    np.column_stack([ri, rj]).astype(np.float64),
                    z[rj, ri],
                    np.column_stack([hi, hj]).astype(np.float64),
                    method="linear",
                )
            except Exception:  # degenerate (collinear) ring: nearest handles it below
                vals = np.full(hj.size, np.nan)
            out[hj, hi] = vals
    # Nearest fill: also the fallback for linear-fill cells outside the ring's convex hull.
    rest = ~np.isfinite(out)
    if rest.any():
        _, (nj, ni) = ndimage.distance_transform_edt(rest, return_indices=True)
        out = out[nj, ni]
    return out, n


# ----------------------------------------------------------------------------- axes
def _orient(
    z: NDArray[np.float64], u: NDArray[np.float64], v: NDArray[np.float64], source: str, names: tuple[str, str]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Make both axes increasing (flipping z), or fail naming a non-monotonic axis."""
    for axis, coord, label in ((1, u, names[0]), (0, v, names[1])):
        d = np.diff(coord)
        if coord.size >= 2 and np.all(d < 0):
            z = np.flip(z, axis=axis)
            if axis == 1:
                u = u[::-1]
            else:
                v = v[::-1]
        elif coord.size >= 2 and not np.all(d > 0):
            raise ValueError(
                f"{source}: {label} coordinates are not monotonic (neither strictly increasing "
                "nor strictly decreasing); a grid needs sorted, distinct coordinates"
            )
    return z, u, v


def _is_uniform(a: NDArray[np.float64]) -> bool:
    if a.size < 2:
        return True
    d = np.diff(a)
    step = (a[-1] - a[0]) / (a.size - 1)
    return bool(np.max(np.abs(d - step)) <= _UNIFORM_RTOL * abs(step))


def _resample(
    z: NDArray[np.float64],
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    dx: float,
    dy: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Bilinear resampling onto uniform axes of steps ``dx``, ``dy`` (m) spanning the same extent."""
    nx = int(np.floor((x[-1] - x[0]) / dx + 1e-9)) + 1
    ny = int(np.floor((y[-1] - y[0]) / dy + 1e-9)) + 1
    if nx < 2 or ny < 2:
        raise ValueError(
            f"resolution ({dx:.6g}, {dy:.6g}) m is coarser than the grid extent "
            f"({x[-1] - x[0]:.6g} x {y[-1] - y[0]:.6g} m); choose a smaller {option_hint('resolution_m', '<cell m>')}"
        )
    if nx * ny > MAX_CELLS:
        raise ValueError(f"resampling to {nx} x {ny} cells exceeds {MAX_CELLS}; use a coarser {option_hint('resolution_m', '<cell m>')}")
    xn = x[0] + dx * np.arange(nx)
    yn = y[0] + dy * np.arange(ny)
    interp = RegularGridInterpolator((y, x), z, method="linear", bounds_error=False, fill_value=None)
    Yn, Xn = np.meshgrid(yn, xn, indexing="ij")
    return interp(np.stack([Yn, Xn], axis=-1)), xn, yn


def _grid_scattered(
    pts: NDArray[np.float64], resolution_m: float | None, source: str
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float]:
    if pts.shape[0] < 3:
        raise ValueError(f"{source}: need at least 3 finite points to grid scattered data, got {pts.shape[0]}")
    xmin, ymin = pts[:, 0].min(), pts[:, 1].min()
    xmax, ymax = pts[:, 0].max(), pts[:, 1].max()
    if xmax <= xmin or ymax <= ymin:
        raise ValueError(f"{source}: scattered points span no area (all on a line); cannot build a grid")
    if resolution_m is None:
        # Mean point spacing: one point per cell on average.
        resolution_m = float(np.sqrt((xmax - xmin) * (ymax - ymin) / pts.shape[0]))
    res = float(resolution_m)
    nx = int(np.floor((xmax - xmin) / res + 1e-9)) + 1
    ny = int(np.floor((ymax - ymin) / res + 1e-9)) + 1
    if nx < 2 or ny < 2:
        raise ValueError(f"{source}: resolution_m={res} m leaves fewer than 2x2 cells over the points")
    if nx * ny > MAX_CELLS:
        raise ValueError(f"{source}: gridding at {res} m gives {nx} x {ny} cells; use a coarser {option_hint('resolution_m', '<cell m>')}")
    x = xmin + res * np.arange(nx)
    y = ymin + res * np.arange(ny)
    X, Y = np.meshgrid(x, y)
    try:
        z = griddata(pts[:, :2], pts[:, 2], (X, Y), method="linear")
    except Exception as exc:
        raise ValueError(f"{source}: could not triangulate the scattered points ({exc})") from None
    return z, x, y, res


# ----------------------------------------------------------------------------- public API
def _check_options(
    resolution_m: float | None, metres_per_cell: float | None, depth_offset: float, depth_scale: float, fill_holes: str
) -> None:
    if fill_holes not in ("error", "nearest", "linear"):
        raise ValueError(f"fill_holes must be 'error', 'nearest' or 'linear', got {fill_holes!r}")
    for label, val in (("resolution_m", resolution_m), ("metres_per_cell", metres_per_cell)):
        if val is not None and not (np.isfinite(val) and val > 0):
            raise ValueError(f"{label} must be a positive number of metres, got {val!r}")
    if not (np.isfinite(depth_offset) and np.isfinite(depth_scale) and depth_scale != 0):
        raise ValueError("depth_offset must be finite and depth_scale finite and non-zero")


_Grid = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], int]  # z, x, y, filled cells


def _from_points(
    raw: RawTerrain, src: str, resolution_m: float | None, metres_per_cell: float | None,
    fill_holes: FillMode, geographic: bool | None, md: dict[str, Any],
) -> _Grid:
    """Scattered points: project lon/lat if geographic, grid at ``resolution_m``, fill holes."""
    if metres_per_cell is not None:
        raise ValueError(
            f"{src}: metres_per_cell applies to gridded files; these are scattered points, "
            f"use {option_hint('resolution_m', '<cell m>')} to choose the grid cell size"
        )
    assert raw.points is not None
    pts = raw.points
    if pts.shape[0] == 0:
        raise ValueError(f"{src}: no finite x y z rows")
    if _decide_geographic(geographic, raw.geo_hint, pts[:, 0], pts[:, 1], raw.info.get("format") == "xyz"):
        _check_geo_range(pts[:, 0], pts[:, 1])
        pts = np.column_stack([unwrap_longitudes(pts[:, 0]), pts[:, 1:]])
        grid = lattice(pts)  # a lattice split by the date line is one once unwrapped: a grid, not scattered
        if grid is not None:
            gz, gu, gv = grid
            raw2 = RawTerrain(z=gz, u=gu, v=gv, geo_hint=True, info=dict(raw.info, layout="gridded"))
            return _from_grid(raw2, src, resolution_m, None, fill_holes, True, md)
        lon0 = 0.5 * (pts[:, 0].min() + pts[:, 0].max())
        lat0 = 0.5 * (pts[:, 1].min() + pts[:, 1].max())
        crs = crs_for_lonlat(pts[:, 0], pts[:, 1], (float(lon0), float(lat0)), where=src)
        pxy = lonlat_to_map(pts[:, 0], pts[:, 1], crs)
        pts = np.column_stack([pxy, pts[:, 2]])
        md["projection"] = _projection_md(crs)
    z, x, y, res = _grid_scattered(pts, resolution_m, src)
    md["gridded_at_m"] = res
    z, n_filled = _fill_holes(z, fill_holes, src)
    return z, x, y, n_filled


def _grid_axes(
    raw: RawTerrain, z: NDArray[np.float64], src: str, metres_per_cell: float | None, geographic: bool | None
) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
    """The file's axes ``(u, v)`` (or ``metres_per_cell`` spaced ones) and whether they are lon/lat."""
    if raw.u is None or raw.v is None:
        cell = metres_per_cell if metres_per_cell is not None else raw.cell_size
        if cell is None:
            raise ValueError(f"{src}: the file has no coordinates; pass {option_hint('metres_per_cell', '<cell m>')}")
        if geographic:
            raise ValueError(f"{src}: geographic=True but the file has no lon/lat coordinates")
        return np.arange(z.shape[1], dtype=np.float64) * cell, np.arange(z.shape[0], dtype=np.float64) * cell, False
    u, v = raw.u, raw.v
    if u.size != z.shape[1] or v.size != z.shape[0]:
        raise ValueError(
            f"{src}: z has shape {z.shape} but the coordinates have len(x)={u.size}, "
            f"len(y)={v.size}; z must be indexed [y, x]"
        )
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(v))):
        raise ValueError(f"{src}: coordinates contain NaN/inf")
    return u, v, _decide_geographic(geographic, raw.geo_hint, u, v, raw.info.get("format") == "xyz")


def _from_grid(
    raw: RawTerrain, src: str, resolution_m: float | None, metres_per_cell: float | None,
    fill_holes: FillMode, geographic: bool | None, md: dict[str, Any],
) -> _Grid:
    """A gridded file: orient the axes, fill holes, project lon/lat, rescale cells, make the axes uniform."""
    z = raw.z
    assert z is not None
    if z.ndim != 2 or z.shape[0] < 2 or z.shape[1] < 2:
        raise ValueError(f"{src}: terrain needs at least a 2x2 grid of cells, got shape {z.shape}")
    md["source_shape"] = [int(s) for s in z.shape]
    u, v, geo = _grid_axes(raw, z, src, metres_per_cell, geographic)
    if geo:
        _check_geo_range(u, v)
        u = unwrap_longitudes(u)  # a grid across the date line: 179.5 ... 180, -179.5 ... is one axis
    z, u, v = _orient(z, u, v, src, ("lon", "lat") if geo else ("x", "y"))
    z, n_filled = _fill_holes(z, fill_holes, src)
    if geo:
        lon0, lat0 = 0.5 * (u[0] + u[-1]), 0.5 * (v[0] + v[-1])
        crs = crs_for_lonlat(u, v, (float(lon0), float(lat0)), where=src)
        md["projection"] = _projection_md(crs)
        if crs["type"] == EQUIRECT:  # separable: a regular lon/lat grid stays regular
            u, _ = project_lonlat(u, np.full_like(u, lat0), lon0, lat0)
            _, v = project_lonlat(np.full_like(v, lon0), v, lon0, lat0)
        else:
            z, u, v = _regrid_to_map(z, u, v, crs)
    if metres_per_cell is not None and raw.u is not None:
        md["original_cell_m"] = [float(np.mean(np.diff(u))), float(np.mean(np.diff(v)))]
        u = u[0] + metres_per_cell * np.arange(u.size)
        v = v[0] + metres_per_cell * np.arange(v.size)
    x, y = u, v
    if not (_is_uniform(x) and _is_uniform(y)):
        dx = resolution_m or float(np.median(np.diff(x)))
        dy = resolution_m or float(np.median(np.diff(y)))
        z, x, y = _resample(z, x, y, dx, dy)
        md["resampled_irregular_to_m"] = [dx, dy]
    if resolution_m is not None:
        z, x, y = _resample_uniform(z, x, y, resolution_m, md)
    return z, x, y, n_filled


def _projection_md(crs: dict[str, Any]) -> dict[str, Any]:
    """The terrain's ``metadata["projection"]``: the CRS dict of :mod:`auvgp_env.sim.crs` (missions copy it)."""
    return {"method": crs["type"], "lon0": crs["origin_lon_deg"], "lat0": crs["origin_lat_deg"], **crs}


def _regrid_to_map(z: NDArray[np.float64], lon: NDArray[np.float64], lat: NDArray[np.float64],
                   crs: dict[str, Any]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """A lon/lat grid (ascending axes) resampled (bilinear) on a uniform grid of the map CRS.

    The cell size is the metric spacing along the central row/column and the shape is the file's,
    centred on the data (the edge cells, where a transverse Mercator bends the grid's edges by a
    fraction of a cell, are extrapolated linearly).
    """
    mid_lat = np.full_like(lon, lat[lat.size // 2])
    mid_lon = np.full_like(lat, lon[lon.size // 2])
    ex = lonlat_to_map(lon, mid_lat, crs)[:, 0]
    ny_ = lonlat_to_map(mid_lon, lat, crs)[:, 1]
    dx, dy = float((ex[-1] - ex[0]) / (ex.size - 1)), float((ny_[-1] - ny_[0]) / (ny_.size - 1))
    c = lonlat_to_map(np.array([lon[lon.size // 2], 0.5 * (lon[0] + lon[-1])]),
                      np.array([lat[lat.size // 2], 0.5 * (lat[0] + lat[-1])]), crs)[1]
    x = c[0] + dx * (np.arange(lon.size) - 0.5 * (lon.size - 1))
    y = c[1] + dy * (np.arange(lat.size) - 0.5 * (lat.size - 1))
    gx, gy = np.meshgrid(x, y)
    glon, glat = map_to_lonlat(np.column_stack([gx.ravel(), gy.ravel()]), crs)
    glon = lon[0] + (glon - lon[0] + 180.0) % 360.0 - 180.0  # back on the (unwrapped) axis of the file
    interp = RegularGridInterpolator((lat, lon), z, bounds_error=False, fill_value=None)
    zz = np.asarray(interp(np.column_stack([glat, glon])), dtype=np.float64).reshape(gy.shape)
    return zz, np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)


def _resample_uniform(
    z: NDArray[np.float64], x: NDArray[np.float64], y: NDArray[np.float64], res: float, md: dict[str, Any]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Uniform axes resampled to cell size ``res`` (m) unless already at it."""
    dx0 = (x[-1] - x[0]) / (x.size - 1)
    dy0 = (y[-1] - y[0]) / (y.size - 1)
    if abs(dx0 - res) > 1e-9 * res or abs(dy0 - res) > 1e-9 * res:
        z, x, y = _resample(z, x, y, res, res)
        md["resampled_to_m"] = float(res)
    return z, x, y


def load_terrain(
    path: str | os.PathLike[str],
    *,
    resolution_m: float | None = None,
    metres_per_cell: float | None = None,
    depth_offset: float = 0.0,
    depth_scale: float = 1.0,
    fill_holes: FillMode = "error",
    geographic: bool | None = None,
    name: str | None = None,
) -> Terrain:
    """Load a bathymetry grid file as a :class:`Terrain` (metres, map frame, z up).

    Parameters
    ----------
    path:
        ``.npy``, ``.npz``, ``.xyz``/``.txt``/``.csv``, ``.tif``/``.tiff`` or ``.nc`` file
        (:data:`auvgp_env.sim.terrain_readers.SUPPORTED_EXTENSIONS`).
    resolution_m:
        Cell size (m) to grid scattered points at (default: the mean point spacing), or to
        resample a gridded file to.
    metres_per_cell:
        Override the cell size (m) of a gridded file, e.g. to use a coarse real grid as an
        AUV-scale seabed; required for ``.npy``.
    depth_offset, depth_scale:
        Heights become ``depth_scale * z + depth_offset`` (m); use ``depth_scale=-1`` for
        files storing depth positive down.
    fill_holes:
        ``"error"`` (ValueError with the hole count), ``"nearest"`` or ``"linear"``; the
        number filled is stored in ``terrain.metadata["filled_cells"]``.
    geographic:
        ``True``: coordinates are lon/lat degrees; ``False``: metres; ``None``: decide from
        the file (lon/lat names, geographic CRS or degree units) and the value ranges.
    name:
        Terrain name (default: the file stem).
    """
    p = Path(path)
    reader = terrain_reader(p)
    _check_options(resolution_m, metres_per_cell, depth_offset, depth_scale, fill_holes)
    src = str(p)
    raw = reader(p)
    md: dict[str, Any] = {"source": src, **raw.info}
    build = _from_points if raw.points is not None else _from_grid
    z, x, y, n_filled = build(raw, src, resolution_m, metres_per_cell, fill_holes, geographic, md)
    md["filled_cells"] = int(n_filled)
    md["fill_holes"] = fill_holes
    md["depth_offset"] = float(depth_offset)
    md["depth_scale"] = float(depth_scale)
    z = depth_scale * np.asarray(z, dtype=np.float64) + depth_offset
    stem = Path(p.stem).stem if split_compression(p)[1] else p.stem  # grid.csv.xz -> grid
    return Terrain(z, x, y, name=name or stem, metadata=md)


def get_terrain(name_or_path: str | os.PathLike[str], seed: int = 0, **kwargs: Any) -> Terrain:
    """A terrain by generator name (``terrain_gen.make_terrain``) or by file (``load_terrain``).

    ``kwargs`` go to the generator (``size_m``, ``resolution_m``, ``depth_range``, ``origin``)
    or to :func:`load_terrain`; ``seed`` only matters for generators.
    """
    key = os.fspath(name_or_path)
    if key in terrain_names():
        return make_terrain(key, seed=seed, **kwargs)
    if Path(key).is_file():
        return load_terrain(key, **kwargs)
    raise ValueError(
        f"{key!r} is neither a terrain name nor an existing file (path not found); "
        f"valid names: {', '.join(terrain_names())}; files: {', '.join(SUPPORTED_EXTENSIONS)}"
    )
