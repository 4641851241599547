"""Loading real bathymetry grids into a :class:`~auvgp_env.sim.terrain.Terrain`.

Formats (chosen by file extension):

- ``.npy``: a 2-D height array ``z[row=y, col=x]`` (row 0 at the lowest y); needs
  ``metres_per_cell``.
- ``.npz``: key ``z`` (or ``elevation``/``height``/``depth``) plus either 1-D ``x``/``y``
  (m) or ``lon``/``lat`` (degrees) cell-centre coordinates, or a scalar ``cell_size`` /
  ``metres_per_cell`` (m).
- ``.xyz``/``.txt``/``.csv``: columns ``x y z`` (or ``lon lat z``), whitespace- or comma-
  separated, optional header line. Points on a regular lattice (at least half its nodes
  present) are reshaped as a grid, missing nodes being holes; anything else is scattered
  and gridded with ``scipy.interpolate.griddata`` (linear) at ``resolution_m``, cells outside
  the convex hull of the points being holes.
- ``.tif``/``.tiff``: GeoTIFF band 1 (``rasterio``, extra ``geo``); nodata → holes.
- ``.nc``: NetCDF, GEBCO-style ``lat``/``lon``/``elevation`` (``netCDF4``, extra ``geo``).

Geographic grids (lon/lat degrees) are projected to a local metric ENU frame with a local
equirectangular projection about the grid centre on the WGS84 ellipsoid:
``x = N(lat0) cos(lat0) (lon - lon0)``, ``y = M(lat0) (lat - lat0)`` (radians), with ``M`` and
``N`` the meridional and prime-vertical radii of curvature at ``lat0``. A regular lon/lat grid
stays regular in metres. The neglected terms grow with latitude and with the distance from
the centre (meridian convergence): over a 1 km x 1 km grid, distances between any two cells
are off by at most 0.07 m at |lat0| = 45°, 0.12 m at 60° and 0.18 m at 70° (measured against
WGS84 ECEF chords; relative 1.3e-4 at 60°) and are exact near the equator, all far below a
2 m cell. Grids many tens of km wide should be projected with a proper tool first.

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

from auvgp_env.sim.terrain import Terrain
from auvgp_env.sim.terrain_gen import make_terrain, terrain_names

__all__ = ["load_terrain", "get_terrain", "project_lonlat", "SUPPORTED_EXTENSIONS"]

SUPPORTED_EXTENSIONS = (".npy", ".npz", ".xyz", ".txt", ".csv", ".tif", ".tiff", ".nc")
FillMode = Literal["error", "nearest", "linear"]

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3
_GEO_HINT_NAMES = {"lon", "lat", "longitude", "latitude", "long"}
_Z_NAMES = ("z", "elevation", "height", "depth", "band1", "altitude")
# Relative step tolerance below which an axis counts as uniform (same as Terrain's).
_UNIFORM_RTOL = 1e-6
# Lattice-shaped XYZ files with at least this share of nodes present are read as grids.
_LATTICE_MIN_FILL = 0.5
# Largest off-lattice offset (fraction of a step) still snapped onto an XYZ lattice node.
_LATTICE_SNAP = 1e-3
_MAX_CELLS = 25_000_000


def _geo_extra_error(package: str, what: str) -> ImportError:
    return ImportError(
        f"reading {what} needs the optional package {package!r}: pip install auvgp-env[geo]"
    )


# ----------------------------------------------------------------------------- projection
def project_lonlat(
    lon: NDArray[np.float64], lat: NDArray[np.float64], lon0: float, lat0: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Local equirectangular projection on WGS84 about ``(lon0, lat0)`` (degrees) → ``(x, y)`` (m).

    ``x`` east, ``y`` north, using the radii of curvature at ``lat0``; over a 1 km square
    distances are within 0.12 m of the true ones for ``|lat0|`` <= 60° (module docstring).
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
            "degrees); pass geographic=False if the coordinates are metres"
        )
    if np.nanmax(np.abs(lat)) > 85.0:
        raise ValueError("grids beyond 85° latitude are not supported by the local projection")


def _looks_geographic(u: NDArray[np.float64], v: NDArray[np.float64]) -> bool:
    return bool(np.nanmax(np.abs(u)) <= 180.0 and np.nanmax(np.abs(v)) <= 90.0)


def _decide_geographic(
    geographic: bool | None, hinted: bool, u: NDArray[np.float64], v: NDArray[np.float64]
) -> bool:
    """``geographic`` forces the choice; ``None`` trusts the file's lon/lat hint if the values fit."""
    if geographic is not None:
        return bool(geographic)
    return hinted and _looks_geographic(u, v)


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
            "fill_holes='nearest' (copy the nearest valid cell) or fill_holes='linear' "
            "(interpolate across the hole) to fill them"
        )
    from scipy import ndimage

    out = z.copy()
    if mode == "linear":
        from scipy.interpolate import griddata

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
    from scipy.interpolate import RegularGridInterpolator

    nx = int(np.floor((x[-1] - x[0]) / dx + 1e-9)) + 1
    ny = int(np.floor((y[-1] - y[0]) / dy + 1e-9)) + 1
    if nx < 2 or ny < 2:
        raise ValueError(
            f"resolution ({dx:.6g}, {dy:.6g}) m is coarser than the grid extent "
            f"({x[-1] - x[0]:.6g} x {y[-1] - y[0]:.6g} m); choose a smaller resolution_m"
        )
    if nx * ny > _MAX_CELLS:
        raise ValueError(f"resampling to {nx} x {ny} cells exceeds {_MAX_CELLS}; use a coarser resolution_m")
    xn = x[0] + dx * np.arange(nx)
    yn = y[0] + dy * np.arange(ny)
    interp = RegularGridInterpolator((y, x), z, method="linear", bounds_error=False, fill_value=None)
    Yn, Xn = np.meshgrid(yn, xn, indexing="ij")
    return interp(np.stack([Yn, Xn], axis=-1)), xn, yn


# ----------------------------------------------------------------------------- readers
class _Raw:
    """What a reader found: a grid (``z`` with axes ``u``, ``v``) or scattered points."""

    def __init__(
        self,
        z: NDArray[np.float64] | None = None,
        u: NDArray[np.float64] | None = None,
        v: NDArray[np.float64] | None = None,
        points: NDArray[np.float64] | None = None,
        geo_hint: bool = False,
        cell_size: float | None = None,
        info: dict[str, Any] | None = None,
    ) -> None:
        self.z, self.u, self.v, self.points = z, u, v, points
        self.geo_hint = geo_hint
        self.cell_size = cell_size
        self.info = info or {}


def _read_npy(path: Path) -> _Raw:
    try:
        z = np.load(path, allow_pickle=False)
    except ValueError as exc:
        raise ValueError(f"{path}: not a plain numeric .npy array ({exc})") from None
    if z.ndim != 2:
        raise ValueError(f"{path}: a .npy terrain must be a 2-D height array, got shape {z.shape}")
    return _Raw(z=np.asarray(z, dtype=np.float64), info={"format": "npy"})


def _read_npz(path: Path) -> _Raw:
    with np.load(path, allow_pickle=False) as f:
        keys = {k.lower(): k for k in f.files}
        zkey = next((keys[k] for k in _Z_NAMES if k in keys), None)
        if zkey is None:
            raise ValueError(
                f"{path}: .npz needs a height array under key 'z' (or elevation/height/depth); "
                f"found keys {sorted(f.files)}"
            )
        z = np.asarray(f[zkey], dtype=np.float64)
        raw = _Raw(z=z, info={"format": "npz", "z_key": zkey})
        for ukey, vkey, geo in (("x", "y", False), ("lon", "lat", True), ("longitude", "latitude", True)):
            if ukey in keys and vkey in keys:
                raw.u = np.asarray(f[keys[ukey]], dtype=np.float64).ravel()
                raw.v = np.asarray(f[keys[vkey]], dtype=np.float64).ravel()
                raw.geo_hint = geo
                break
        for ckey in ("metres_per_cell", "cell_size", "resolution"):
            if ckey in keys:
                raw.cell_size = float(np.asarray(f[keys[ckey]]).reshape(-1)[0])
                break
    if z.ndim != 2:
        raise ValueError(f"{path}: z must be a 2-D (ny, nx) array, got shape {z.shape}")
    return raw


def _read_table(path: Path) -> _Raw:
    # Find the first non-comment line (header or data) and the delimiter from a few lines.
    first: str | None = None
    first_idx = 0
    sample: list[str] = []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for idx, raw in enumerate(fh):
            ln = raw.strip()
            if not ln or ln.startswith("#"):
                continue
            if first is None:
                first, first_idx = ln, idx
            sample.append(ln)
            if len(sample) >= 3:
                break
    if first is None:
        raise ValueError(f"{path}: the file has no data rows (expected columns x y z)")
    delim = "," if any("," in ln for ln in sample) else None

    def split(ln: str) -> list[str]:
        return [c.strip() for c in (ln.split(",") if delim else ln.split())]

    header: list[str] | None = None
    skip = first_idx
    try:
        [float(c) for c in split(first)]
    except ValueError:
        header = [c.strip().strip('"').lower() for c in split(first)]
        skip = first_idx + 1
    try:
        # numpy's C parser: fast enough for million-row sounding files.
        data = np.loadtxt(path, delimiter=delim, skiprows=skip, comments="#", ndmin=2, dtype=np.float64)
    except ValueError as exc:
        raise ValueError(f"{path}: could not parse numeric x y z columns ({exc})") from None
    if data.shape[0] == 0:
        raise ValueError(f"{path}: the file has a header but no data rows")
    if data.shape[1] < 3:
        raise ValueError(f"{path}: need at least 3 columns (x y z), got {data.shape[1]}")
    cols = [0, 1, 2]
    geo_hint = False
    if header is not None and len(header) == data.shape[1]:
        def find(cands: tuple[str, ...]) -> int | None:
            return next((header.index(c) for c in cands if c in header), None)

        cu = find(("x", "easting", "lon", "longitude", "long"))
        cv = find(("y", "northing", "lat", "latitude"))
        cz = find(_Z_NAMES)
        if cu is not None and cv is not None and cz is not None:
            cols = [cu, cv, cz]
        geo_hint = bool({header[cols[0]], header[cols[1]]} & _GEO_HINT_NAMES)
    pts = data[:, cols]
    info = {"format": "xyz", "rows": int(pts.shape[0])}
    grid = _lattice(pts)
    if grid is not None:
        z, u, v = grid
        info["layout"] = "gridded"
        return _Raw(z=z, u=u, v=v, geo_hint=geo_hint, info=info)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    info["layout"] = "scattered"
    return _Raw(points=pts, geo_hint=geo_hint, info=info)


def _lattice_axis(vals: NDArray[np.float64]) -> tuple[float, float, int] | None:
    """``(start, step, n)`` of a regular lattice containing all ``vals``, else None.

    Text files round coordinates (e.g. 10 significant digits of a degree), so nodes may sit
    up to ``_LATTICE_SNAP`` of a step off the lattice; whole missing rows/columns are allowed.
    """
    u = np.unique(vals)
    if u.size < 2:
        return None
    d = np.diff(u)
    step = float(d.min())
    if step <= 0:
        return None
    k = d / step
    if np.max(np.abs(k - np.rint(k))) > _LATTICE_SNAP:
        return None
    n = int(np.rint((u[-1] - u[0]) / step)) + 1
    if n > 100_000:
        return None
    step = (u[-1] - u[0]) / (n - 1)  # refit the step over the whole span
    return float(u[0]), step, n


def _lattice(pts: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...] | None:
    """Reshape points lying on a regular lattice into a grid (missing nodes NaN), else None."""
    if not np.all(np.isfinite(pts[:, :2])):
        return None
    ax_u = _lattice_axis(pts[:, 0])
    ax_v = _lattice_axis(pts[:, 1])
    if ax_u is None or ax_v is None:
        return None
    (u0, du, nu), (v0, dv, nv) = ax_u, ax_v
    if nu * nv > _MAX_CELLS or pts.shape[0] < _LATTICE_MIN_FILL * nu * nv:
        return None
    fi = (pts[:, 0] - u0) / du
    fj = (pts[:, 1] - v0) / dv
    i = np.rint(fi).astype(np.intp)
    j = np.rint(fj).astype(np.intp)
    if max(np.max(np.abs(fi - i)), np.max(np.abs(fj - j))) > _LATTICE_SNAP:
        return None
    flat = j * nu + i
    if np.unique(flat).size != flat.size:
        return None  # duplicate nodes: treat as scattered and let griddata average them
    z = np.full(nu * nv, np.nan)
    z[flat] = pts[:, 2]
    u = u0 + du * np.arange(nu)
    v = v0 + dv * np.arange(nv)
    return z.reshape(nv, nu), u, v


def _read_geotiff(path: Path) -> _Raw:
    try:
        import rasterio
    except ImportError:
        raise _geo_extra_error("rasterio", "GeoTIFF files") from None
    with rasterio.open(path) as ds:
        band = ds.read(1, masked=True).astype(np.float64)
        z = np.ma.filled(band, np.nan)
        tr = ds.transform
        if tr.b != 0 or tr.d != 0:
            raise ValueError(f"{path}: rotated/sheared GeoTIFF transforms are not supported; warp it north-up first")
        u = tr.c + (np.arange(ds.width) + 0.5) * tr.a
        v = tr.f + (np.arange(ds.height) + 0.5) * tr.e
        crs = ds.crs
        geo_hint = bool(crs is not None and crs.is_geographic)
        info: dict[str, Any] = {"format": "geotiff", "crs": crs.to_string() if crs is not None else None}
        if crs is not None and crs.is_projected and (crs.linear_units or "").lower() not in ("metre", "meter", "m"):
            raise ValueError(f"{path}: projected CRS with units {crs.linear_units!r}; only metres are supported")
    return _Raw(z=z, u=u, v=v, geo_hint=geo_hint, info=info)


def _read_netcdf(path: Path) -> _Raw:
    try:
        import netCDF4
    except ImportError:
        raise _geo_extra_error("netCDF4", "NetCDF files") from None
    with netCDF4.Dataset(path) as ds:
        ds.set_auto_maskandscale(True)
        names = {k.lower(): k for k in ds.variables}
        zname = next((names[k] for k in _Z_NAMES if k in names and ds.variables[names[k]].ndim == 2), None)
        if zname is None:
            zname = next((k for k, var in ds.variables.items() if var.ndim == 2), None)
        if zname is None:
            raise ValueError(f"{path}: no 2-D height variable (elevation/z/depth) found in {sorted(ds.variables)}")
        var = ds.variables[zname]
        z = np.ma.filled(np.ma.asarray(var[:], dtype=np.float64), np.nan)
        dims = var.dimensions
        coord = []
        for dim in dims:
            if dim in ds.variables:
                coord.append((dim, np.asarray(ds.variables[dim][:], dtype=np.float64).ravel()))
            else:
                coord.append((dim, None))
        (vname, v), (uname, u) = coord
        if vname.lower() in ("lon", "longitude", "x", "long") and uname.lower() in ("lat", "latitude", "y"):
            # Stored [x, y]: transpose to the [y, x] layout.
            z = z.T
            (uname, u), (vname, v) = coord
        if u is None or v is None:
            raise ValueError(f"{path}: variable {zname!r} has no coordinate variables for dimensions {dims}")
        units = " ".join(
            str(getattr(ds.variables[n], "units", "")).lower() for n in (uname, vname)
        )
        geo_hint = bool({uname.lower(), vname.lower()} & _GEO_HINT_NAMES) or "degree" in units
        positive = str(getattr(var, "positive", "up")).lower()
        if positive == "down":
            z = -z  # depth positive down → height z up
        info = {"format": "netcdf", "variable": zname, "positive": positive}
    return _Raw(z=z, u=u, v=v, geo_hint=geo_hint, info=info)


_READERS = {
    ".npy": _read_npy,
    ".npz": _read_npz,
    ".xyz": _read_table,
    ".txt": _read_table,
    ".csv": _read_table,
    ".tif": _read_geotiff,
    ".tiff": _read_geotiff,
    ".nc": _read_netcdf,
}


def _grid_scattered(
    pts: NDArray[np.float64], resolution_m: float | None, source: str
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float]:
    from scipy.interpolate import griddata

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
    if nx * ny > _MAX_CELLS:
        raise ValueError(f"{source}: gridding at {res} m gives {nx} x {ny} cells; use a coarser resolution_m")
    x = xmin + res * np.arange(nx)
    y = ymin + res * np.arange(ny)
    X, Y = np.meshgrid(x, y)
    try:
        z = griddata(pts[:, :2], pts[:, 2], (X, Y), method="linear")
    except Exception as exc:
        raise ValueError(f"{source}: could not triangulate the scattered points ({exc})") from None
    return z, x, y, res


# ----------------------------------------------------------------------------- public API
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
        ``.npy``, ``.npz``, ``.xyz``/``.txt``/``.csv``, ``.tif``/``.tiff`` or ``.nc`` file.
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
    ext = p.suffix.lower()
    if ext not in _READERS:
        raise ValueError(
            f"{p}: unsupported terrain file extension {ext!r}; supported: {', '.join(SUPPORTED_EXTENSIONS)}"
        )
    if not p.is_file():
        raise FileNotFoundError(f"terrain file not found: {p}")
    if fill_holes not in ("error", "nearest", "linear"):
        raise ValueError(f"fill_holes must be 'error', 'nearest' or 'linear', got {fill_holes!r}")
    for label, val in (("resolution_m", resolution_m), ("metres_per_cell", metres_per_cell)):
        if val is not None and not (np.isfinite(val) and val > 0):
            raise ValueError(f"{label} must be a positive number of metres, got {val!r}")
    if not (np.isfinite(depth_offset) and np.isfinite(depth_scale) and depth_scale != 0):
        raise ValueError("depth_offset must be finite and depth_scale finite and non-zero")

    src = str(p)
    raw = _READERS[ext](p)
    md: dict[str, Any] = {"source": src, **raw.info}

    if raw.points is not None:
        if metres_per_cell is not None:
            raise ValueError(
                f"{src}: metres_per_cell applies to gridded files; these are scattered points, "
                "use resolution_m to choose the grid cell size"
            )
        pts = raw.points
        if pts.shape[0] == 0:
            raise ValueError(f"{src}: no finite x y z rows")
        geo = _decide_geographic(geographic, raw.geo_hint, pts[:, 0], pts[:, 1])
        if geo:
            _check_geo_range(pts[:, 0], pts[:, 1])
            lon0 = 0.5 * (pts[:, 0].min() + pts[:, 0].max())
            lat0 = 0.5 * (pts[:, 1].min() + pts[:, 1].max())
            px, py = project_lonlat(pts[:, 0], pts[:, 1], lon0, lat0)
            pts = np.column_stack([px, py, pts[:, 2]])
            md["projection"] = {"method": "local_equirectangular_wgs84", "lon0": float(lon0), "lat0": float(lat0)}
        z, x, y, res = _grid_scattered(pts, resolution_m, src)
        md["gridded_at_m"] = res
        z, n_filled = _fill_holes(z, fill_holes, src)
        resample_to = None  # already at resolution_m
    else:
        z = raw.z
        if z.ndim != 2 or z.shape[0] < 2 or z.shape[1] < 2:
            raise ValueError(f"{src}: terrain needs at least a 2x2 grid of cells, got shape {z.shape}")
        md["source_shape"] = [int(s) for s in z.shape]
        if raw.u is None or raw.v is None:
            cell = metres_per_cell if metres_per_cell is not None else raw.cell_size
            if cell is None:
                raise ValueError(
                    f"{src}: the file has no coordinates; pass metres_per_cell=<cell size in m>"
                )
            if geographic:
                raise ValueError(f"{src}: geographic=True but the file has no lon/lat coordinates")
            u = np.arange(z.shape[1], dtype=np.float64) * cell
            v = np.arange(z.shape[0], dtype=np.float64) * cell
            geo = False
        else:
            u, v = raw.u, raw.v
            if u.size != z.shape[1] or v.size != z.shape[0]:
                raise ValueError(
                    f"{src}: z has shape {z.shape} but the coordinates have len(x)={u.size}, "
                    f"len(y)={v.size}; z must be indexed [y, x]"
                )
            if not (np.all(np.isfinite(u)) and np.all(np.isfinite(v))):
                raise ValueError(f"{src}: coordinates contain NaN/inf")
            geo = _decide_geographic(geographic, raw.geo_hint, u, v)
        names = ("lon", "lat") if geo else ("x", "y")
        z, u, v = _orient(z, u, v, src, names)
        z, n_filled = _fill_holes(z, fill_holes, src)
        if geo:
            _check_geo_range(u, v)
            lon0, lat0 = 0.5 * (u[0] + u[-1]), 0.5 * (v[0] + v[-1])
            u, _ = project_lonlat(u, np.full_like(u, lat0), lon0, lat0)
            _, v = project_lonlat(np.full_like(v, lon0), v, lon0, lat0)
            md["projection"] = {"method": "local_equirectangular_wgs84", "lon0": float(lon0), "lat0": float(lat0)}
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
        resample_to = resolution_m

    if resample_to is not None:
        dx0 = (x[-1] - x[0]) / (x.size - 1)
        dy0 = (y[-1] - y[0]) / (y.size - 1)
        if abs(dx0 - resample_to) > 1e-9 * resample_to or abs(dy0 - resample_to) > 1e-9 * resample_to:
            z, x, y = _resample(z, x, y, resample_to, resample_to)
            md["resampled_to_m"] = float(resample_to)

    md["filled_cells"] = int(n_filled)
    md["fill_holes"] = fill_holes
    md["depth_offset"] = float(depth_offset)
    md["depth_scale"] = float(depth_scale)
    z = depth_scale * np.asarray(z, dtype=np.float64) + depth_offset
    return Terrain(z, x, y, name=name or p.stem, metadata=md)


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
