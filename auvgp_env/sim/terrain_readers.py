"""Terrain file readers, one per format, in one registry keyed by file extension.

Each reader turns a file into a :class:`RawTerrain` (a grid with its axes, or scattered
points) without any post-processing; :func:`auvgp_env.sim.terrain_io.load_terrain` does the rest
(holes, projection, resampling). To add a format, write a reader ``(Path) -> RawTerrain`` and add
its extensions to ``_READERS``; :data:`SUPPORTED_EXTENSIONS` and the error messages follow.
The formats are described in :mod:`auvgp_env.sim.terrain_io` and ``docs/terrain.md``.
"""

from __future__ import annotations

import io
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from auvgp_env.fileio import COMPRESSIONS, load_npy, open_npz, read_text, split_compression
from auvgp_env.limits import real_array
from auvgp_env.sim.crs import crs_for_projected, crs_kind, have_pyproj

__all__ = ["RawTerrain", "TerrainReader", "SUPPORTED_EXTENSIONS", "MAX_CELLS", "GEO_HINT_NAMES", "terrain_reader", "column_key"]

# Coordinate names that mark lon/lat degrees.
GEO_HINT_NAMES = frozenset({"lon", "lat", "longitude", "latitude", "long"})
_Z_NAMES = ("z", "elevation", "height", "depth", "band1", "altitude", "bathymetry")
# Height names of text tables whose values are positive-down depths when mostly positive.
_DEPTH_NAMES = ("depth", "bathymetry")
_UNIT_SUFFIX = re.compile(r"(\s*[(\[][^)\]]*[)\]]|_(m|metres|meters|deg|degrees))$")


def column_key(name: str) -> str:
    """A column name as the readers compare it: lower case, unit suffix (``_m``, ``(m)``, ``[m]``) and quotes removed."""
    key = name.strip().strip('"').strip("'").strip().lower()
    key = _UNIT_SUFFIX.sub("", key).strip()
    return re.sub(r"[^a-z0-9_]", "", key)
# Lattice-shaped XYZ files with at least this share of nodes present are read as grids.
_LATTICE_MIN_FILL = 0.5
# Largest off-lattice offset (fraction of a step) still snapped onto an XYZ lattice node.
_LATTICE_SNAP = 1e-3
# Largest grid (cells) a terrain file may produce, read or resampled: bounds the memory (~200 MB).
MAX_CELLS = 25_000_000

TerrainReader = Callable[[Path], "RawTerrain"]


def _geo_extra_error(package: str, what: str) -> ImportError:
    return ImportError(
        f"reading {what} needs the optional package {package!r}: pip install auvgp-env[geo]"
    )


class RawTerrain:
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


# How to make a readable numpy terrain grid (appended to every damaged-file message).
_NUMPY_HINT = "save the heights with numpy.save (a 2-D array) or numpy.savez (arrays 'z' and optionally 'x', 'y')"


def _read_npy(path: Path) -> RawTerrain:
    z = load_npy(path, what="terrain grid", hint=_NUMPY_HINT)
    if z.ndim != 2:
        raise ValueError(f"{path}: a .npy terrain must be a 2-D height array, got shape {z.shape}")
    # NaN cells are holes (filled or refused later); complex or non-numeric grids are refused here
    return RawTerrain(z=real_array(z, f"{path}: terrain heights", finite=False), info={"format": "npy"})


def _read_npz(path: Path) -> RawTerrain:
    with open_npz(path, what="terrain grid", hint=_NUMPY_HINT) as f:
        keys = {k.lower(): k for k in f.files}
        zkey = next((keys[k] for k in _Z_NAMES if k in keys), None)
        if zkey is None:
            raise ValueError(
                f"{path}: .npz needs a height array under key 'z' (or elevation/height/depth); "
                f"found keys {sorted(f.files)}"
            )
        z = real_array(f[zkey], f"{path}: terrain heights {zkey!r}", finite=False)
        raw = RawTerrain(z=z, info={"format": "npz", "z_key": zkey})
        for ukey, vkey, geo in (("x", "y", False), ("lon", "lat", True), ("longitude", "latitude", True)):
            if ukey in keys and vkey in keys:
                raw.u = real_array(f[keys[ukey]], f"{path}: coordinates {keys[ukey]!r}", finite=False).ravel()
                raw.v = real_array(f[keys[vkey]], f"{path}: coordinates {keys[vkey]!r}", finite=False).ravel()
                raw.geo_hint = geo
                break
        for ckey in ("metres_per_cell", "cell_size", "resolution"):
            if ckey in keys:
                raw.cell_size = float(np.asarray(f[keys[ckey]]).reshape(-1)[0])
                break
    if z.ndim != 2:
        raise ValueError(f"{path}: z must be a 2-D (ny, nx) array, got shape {z.shape}")
    return raw


def _read_table(path: Path) -> RawTerrain:
    # Find the first non-comment line (header or data) and the delimiter from a few lines.
    first: str | None = None
    first_idx = 0
    sample: list[str] = []
    text = read_text(path, what="terrain file")
    for idx, raw in enumerate(text.splitlines()):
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
        header = [column_key(c) for c in split(first)]
        skip = first_idx + 1
    try:
        # numpy's C parser: fast enough for million-row sounding files.
        data = np.loadtxt(io.StringIO(text), delimiter=delim, skiprows=skip, comments="#", ndmin=2, dtype=np.float64)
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
        geo_hint = bool({header[cols[0]], header[cols[1]]} & GEO_HINT_NAMES)
    pts = data[:, cols]
    info: dict[str, Any] = {"format": "xyz", "rows": int(pts.shape[0]), "z_convention": "z up (as read)"}
    if header is not None and len(header) == data.shape[1] and header[cols[2]] in _DEPTH_NAMES:
        zf = pts[:, 2][np.isfinite(pts[:, 2])]
        if zf.size and np.count_nonzero(zf > 0) > 0.5 * zf.size:  # mostly positive: depths, positive down
            pts = pts.copy()
            pts[:, 2] = -pts[:, 2]
            info["z_convention"] = f"positive-down depth (column {header[cols[2]]!r}), negated to z up"
    grid = _lattice(pts)
    if grid is not None:
        z, u, v = grid
        info["layout"] = "gridded"
        return RawTerrain(z=z, u=u, v=v, geo_hint=geo_hint, info=info)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    info["layout"] = "scattered"
    return RawTerrain(points=pts, geo_hint=geo_hint, info=info)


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


def _lattice(
    pts: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None:
    """Reshape points lying on a regular lattice into a grid (missing nodes NaN), else None."""
    if not np.all(np.isfinite(pts[:, :2])):
        return None
    ax_u = _lattice_axis(pts[:, 0])
    ax_v = _lattice_axis(pts[:, 1])
    if ax_u is None or ax_v is None:
        return None
    (u0, du, nu), (v0, dv, nv) = ax_u, ax_v
    if nu * nv > MAX_CELLS or pts.shape[0] < _LATTICE_MIN_FILL * nu * nv:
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
    u: NDArray[np.float64] = u0 + du * np.arange(nu, dtype=np.float64)
    v: NDArray[np.float64] = v0 + dv * np.arange(nv, dtype=np.float64)
    return z.reshape(nv, nu), u, v


def _read_geotiff(path: Path) -> RawTerrain:
    try:  # optional heavy dependency (extra "geo"): imported only when a GeoTIFF is read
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
        if crs is not None and crs.is_projected:
            if (crs.linear_units or "").lower() not in ("metre", "meter", "m"):
                raise ValueError(f"{path}: projected CRS with units {crs.linear_units!r}; only metres are supported "
                                 "(reproject it first, e.g. gdalwarp -t_srs EPSG:326xx)")
            _add_projection(info, crs.to_wkt(), u, v, path)
    return RawTerrain(z=z, u=u, v=v, geo_hint=geo_hint, info=info)


def _add_projection(info: dict[str, Any], wkt: str, u: NDArray[np.float64], v: NDArray[np.float64],
                    path: Path) -> None:
    """``info["projection"]``: the CRS dict of a projected grid kept in the CRS's own metres (origin 0, 0).

    ``load_terrain`` copies ``info`` into the terrain's metadata, and missions copy that, so the
    grid's CRS travels as a lon/lat one does (:mod:`auvgp_env.sim.crs`). Without pyproj only the
    CRS string is kept (``info["crs"]``): the grid is read the same.
    """
    if not have_pyproj():
        return
    try:
        # The axes' end points: their centre names the grid in lon/lat (u and v differ in length).
        crs = crs_for_projected(wkt, np.array([u.min(), u.max()]), np.array([v.min(), v.max()]), origin=(0.0, 0.0))
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    info["projection"] = {"method": crs["type"], "lon0": crs["origin_lon_deg"], "lat0": crs["origin_lat_deg"], **crs}
    info["crs"] = crs["input"]


def _netcdf_crs(ds: Any, var: Any) -> tuple[str | None, str | None]:
    """``(WKT or EPSG string, grid-mapping variable name)`` of a CF ``grid_mapping``, or ``(None, None)``.

    CF-1.7 ``crs_wkt``, GDAL's ``spatial_ref`` and the common ``epsg_code`` / ``EPSG`` attributes
    are read; a grid mapping with none of them (CF parameters only) is left to the coordinate names.
    """
    gm = getattr(var, "grid_mapping", None)
    if not gm or str(gm).split(":")[0].strip() not in ds.variables:
        return None, None
    name = str(gm).split(":")[0].strip()
    g = ds.variables[name]
    for attr in ("crs_wkt", "spatial_ref"):
        val = getattr(g, attr, None)
        if isinstance(val, str) and val.strip():
            return val, name
    for attr in ("epsg_code", "EPSG", "epsg"):
        val = getattr(g, attr, None)
        if val is not None and str(val).strip():
            code = str(val).strip()
            return code if code.upper().startswith("EPSG:") else f"EPSG:{code}", name
    return None, name


def _read_netcdf(path: Path) -> RawTerrain:
    try:  # optional heavy dependency (extra "geo"): imported only when a NetCDF file is read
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
        coord: list[tuple[str, NDArray[np.float64] | None]] = []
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
        geo_hint = bool({uname.lower(), vname.lower()} & GEO_HINT_NAMES) or "degree" in units
        positive = str(getattr(var, "positive", "up")).lower()
        if positive == "down":
            z = -z  # depth positive down → height z up
        info: dict[str, Any] = {"format": "netcdf", "variable": zname, "positive": positive}
        crs_text, gm_name = _netcdf_crs(ds, var)
    if gm_name is not None:
        info["grid_mapping"] = gm_name
    if crs_text is not None:
        try:
            kind, info["crs"] = crs_kind(crs_text)
        except ValueError as e:
            raise ValueError(f"{path}: grid mapping {gm_name!r}: {e}") from None
        if kind == "geographic":
            geo_hint = True
        elif kind == "projected":
            if geo_hint:
                raise ValueError(f"{path}: grid mapping {gm_name!r} is a projected CRS but the coordinates "
                                 f"{uname!r}, {vname!r} look like lon/lat degrees: fix the file's grid_mapping")
            _add_projection(info, crs_text, u, v, path)
    return RawTerrain(z=z, u=u, v=v, geo_hint=geo_hint, info=info)



# The registry: extension (lower case, with the dot) -> reader. The one place to add a format.
_READERS: dict[str, TerrainReader] = {
    ".npy": _read_npy,
    ".npz": _read_npz,
    ".xyz": _read_table,
    ".txt": _read_table,
    ".csv": _read_table,
    ".tif": _read_geotiff,
    ".tiff": _read_geotiff,
    ".nc": _read_netcdf,
}
# Compressed text tables (soundings.csv.xz): the same reader, decompressed by auvgp_env.fileio.open_text.
_READERS.update({ext + comp: _read_table for ext in (".xyz", ".txt", ".csv") for comp in COMPRESSIONS})
SUPPORTED_EXTENSIONS: tuple[str, ...] = tuple(_READERS)


def terrain_reader(path: Path) -> TerrainReader:
    """The reader registered for ``path``'s extension (case-insensitive), once the file is known to exist.

    Raises:
        ValueError: an unsupported extension (the message lists :data:`SUPPORTED_EXTENSIONS`).
        FileNotFoundError: no such file.
    """
    inner, comp = split_compression(path)
    ext = inner + comp if comp is not None else inner
    if ext not in _READERS:
        raise ValueError(
            f"{path}: unsupported terrain file extension {ext!r}; supported: {', '.join(SUPPORTED_EXTENSIONS)}"
        )
    if not path.is_file():
        raise FileNotFoundError(f"terrain file not found: {path}")
    return _READERS[ext]
