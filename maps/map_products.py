"""Map products: predictions of an SVGP map at a user's points, and gridded exports (``auvgp predict``).

Library:

* :func:`predict_points` ``(svgp_map, xy) -> (mean, std, std_with_noise)`` (m, map frame), through the
  compiled predictor (``maps.compiled.CompiledPredictor``, float64: the exact predictive), in chunks,
  with a progress bar for long inputs;
* :func:`predict_grid` ``(svgp_map, extent, resolution_m) -> (x, y, mean, std)``: cell centres ``x``
  ``(nx,)``, ``y`` ``(ny,)`` (ascending, m) and ``mean``/``std`` ``(ny, nx)`` (m);
* :func:`write_points_csv`, :func:`write_geotiff` (rasterio, the optional ``geo`` extra) and
  :func:`write_netcdf` (netCDF4, CF-1.8), each atomic under the output rule of ``auvgp_env.fileio``.

Coordinates: the map frame (metres) of the map's CRS (:func:`map_crs`, the CRS dict of
:mod:`auvgp_env.sim.crs` that ``train-map`` stores in ``metadata["data_source"]["projection"]``: a
local transverse Mercator for lon/lat data, the user's projected CRS for ``--crs`` data). Lon/lat
input (``--lonlat``, or a header naming lon/lat) and projected input (``--crs EPSG:xxxx``) are
transformed to that frame; a map trained on plain metres has no CRS and refuses both. The point
CSV gets lon/lat columns through the map's CRS whenever it has one; the GeoTIFF carries the CRS
(rasterio ``crs=``) and the NetCDF a CF ``grid_mapping`` with ``crs_wkt``, their coordinates in
the CRS's metres (map frame + its origin). Without a CRS: a local metric transform / x/y metres.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Iterable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from tqdm.auto import tqdm

from auvgp_env.fileio import add_force_argument, atomic_write, atomic_write_path, check_output
from auvgp_env.limits import check_memory, parse_size, real_array
from auvgp_env.sim.crs import EQUIRECT, lonlat_to_map, map_to_lonlat, raster_crs, to_map
from maps.compiled import CUDA_CHUNK, DEVICE_CHOICES, resolve_device
from maps.points_io import PointSet, load_points
from maps.svgp_map import SVGPMap

__all__ = [
    "predict_points", "predict_grid", "grid_axes", "map_crs", "map_origin", "local_to_lonlat", "read_prediction_points",
    "write_points_csv", "write_geotiff", "write_netcdf", "add_cli_arguments", "cli_main",
]

CHUNK = 65536  # queries per predictor call (one progress-bar step)
GRID_EXT = (".tif", ".tiff", ".nc")
_BYTES_PER_CELL = 8 * 8  # query xy, mean, var, std, and the writer's copies (float64)


# ---------------------------------------------------------------------------- prediction
def predict_points(svgp_map: SVGPMap, xy: ArrayLike, *, progress: bool = False, chunk: int | None = None,
                   device: str = "cpu") -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Posterior mean z (m), std (m) and std including the likelihood noise (m) at ``xy`` ``(N, 2)``.

    The std is the map's calibrated one (``metadata["calibration"]``, ``maps.calibration``; the
    latent std when the map has none), as every predictor returns it.

    Through the float64 compiled predictor in chunks of ``chunk`` queries (a tqdm bar with
    ``progress`` when there is more than one chunk). Non-finite rows give NaN. ``device``
    (``cpu``, ``cuda``, ``auto``) is where the predictor's torch backend runs.
    """
    q = real_array(xy, "xy", (None, 2), finite=False)
    if chunk is None:
        chunk = CHUNK  # read at call time (the test suite's portability check sets it)
    if int(chunk) < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    dev = resolve_device(device)
    pred = svgp_map.compiled(dtype=np.float64, device=dev, **({} if dev.type == "cpu" else {"chunk_size": CUDA_CHUNK}))
    n = q.shape[0]
    mean = np.full(n, np.nan)
    var = np.full(n, np.nan)
    starts = range(0, n, int(chunk))
    bar = tqdm(total=n, desc="predict", unit="pt", dynamic_ncols=True) if progress and n > chunk else None
    try:
        for s in starts:
            m, v = pred.predict(q[s:s + chunk])
            mean[s:s + chunk], var[s:s + chunk] = m, v
            if bar is not None:
                bar.update(min(chunk, n - s))
    finally:
        if bar is not None:
            bar.close()
    var = np.maximum(var, 0.0)
    return mean, np.sqrt(var), np.sqrt(var + float(pred.noise))


def grid_axes(extent: Iterable[float], resolution_m: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Cell centres ``x`` ``(nx,)`` and ``y`` ``(ny,)`` (ascending, m) of ``extent`` ``(xmin, xmax, ymin, ymax)``.

    Cells are ``resolution_m`` squares from ``(xmin, ymin)``; the last column/row may reach past
    ``xmax``/``ymax`` by less than one cell so that the whole extent is covered.
    """
    ext = tuple(float(v) for v in extent)
    if len(ext) != 4 or not all(math.isfinite(v) for v in ext):
        raise ValueError(f"extent must be 4 finite numbers xmin xmax ymin ymax (m), got {ext}")
    x0, x1, y0, y1 = ext
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"extent must have xmin < xmax and ymin < ymax, got {ext}")
    r = float(resolution_m)
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"grid resolution must be a positive number of metres, got {resolution_m}")
    nx = max(1, math.ceil((x1 - x0) / r - 1e-9))
    ny = max(1, math.ceil((y1 - y0) / r - 1e-9))
    xs = x0 + (np.arange(nx, dtype=np.float64) + 0.5) * r
    ys = y0 + (np.arange(ny, dtype=np.float64) + 0.5) * r
    return xs, ys


def predict_grid(svgp_map: SVGPMap, extent: Iterable[float] | None, resolution_m: float, *, progress: bool = False,
                 max_memory: int | str | None = None, device: str = "cpu",
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Mean and std (m) on a regular grid: ``(x (nx,), y (ny,), mean (ny, nx), std (ny, nx))``.

    ``extent`` ``(xmin, xmax, ymin, ymax)`` (m, map frame) defaults to the map's extent; it must
    overlap the map's extent (elsewhere the GP only gives its prior). The grid's memory is
    checked against the memory limit (``auvgp_env.limits.check_memory``).
    """
    mx0, mx1, my0, my1 = svgp_map.extent
    ext = (mx0, mx1, my0, my1) if extent is None else tuple(float(v) for v in extent)
    x, y = grid_axes(ext, resolution_m)
    x0, x1, y0, y1 = ext
    if x1 <= mx0 or x0 >= mx1 or y1 <= my0 or y0 >= my1:
        raise ValueError(f"extent {tuple(ext)} lies outside the map's extent "
                         f"({mx0:g}, {mx1:g}, {my0:g}, {my1:g}) m: choose an extent that overlaps it")
    check_memory(float(x.size) * float(y.size) * _BYTES_PER_CELL,
                 f"a {x.size} x {y.size} prediction grid at {float(resolution_m):g} m (--grid-resolution)", max_memory)
    gx, gy = np.meshgrid(x, y)
    mean, std, _ = predict_points(svgp_map, np.column_stack([gx.ravel(), gy.ravel()]), progress=progress,
                                  device=device)
    return x, y, mean.reshape(gy.shape), std.reshape(gy.shape)


# ---------------------------------------------------------------------------- lon/lat
def map_crs(svgp_map: SVGPMap) -> dict[str, Any] | None:
    """The map's CRS dict (:mod:`auvgp_env.sim.crs`, stored by ``train-map`` in ``data_source["projection"]``), or None.

    Maps trained on plain metres have none; maps from before the CRS support (an equirectangular
    origin only) get the fallback's dict.
    """
    src = svgp_map.metadata.get("data_source")
    proj = src.get("projection") if isinstance(src, dict) else None
    if not isinstance(proj, dict) or "origin_lon_deg" not in proj:
        return None
    out = dict(proj)
    out.setdefault("type", EQUIRECT)
    out.setdefault("wkt", None)
    out.setdefault("origin", [0.0, 0.0])
    return out


def map_origin(svgp_map: SVGPMap) -> tuple[float, float] | None:
    """The map's projection origin ``(lon, lat)`` (degrees, the centre of its data), or None (plain metres)."""
    crs = map_crs(svgp_map)
    return None if crs is None else (float(crs["origin_lon_deg"]), float(crs["origin_lat_deg"]))


def local_to_lonlat(xy: ArrayLike, origin: tuple[float, float] | dict[str, Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Map frame to ``(lon, lat)`` (degrees): through the CRS dict ``origin`` (:func:`map_crs`), or the
    equirectangular fallback about an ``(lon, lat)`` origin (maps without a CRS dict)."""
    if isinstance(origin, dict):
        return map_to_lonlat(xy, origin)
    lon0, lat0 = float(origin[0]), float(origin[1])
    return map_to_lonlat(xy, {"type": EQUIRECT, "wkt": None, "origin": [0.0, 0.0],
                              "origin_lon_deg": lon0, "origin_lat_deg": lat0})


# ---------------------------------------------------------------------------- reading points
def _xy_only_text(path: str, columns: str | None) -> tuple[NDArray[np.float64], bool]:
    """``(xy, header_says_lonlat)`` of a text file with x/y (lon/lat) columns and no depth column."""
    with open(path, encoding="utf-8", errors="replace") as f:
        lines = [ln for ln in f.read().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ValueError(f"point file {path!r} holds no data lines")
    delim = next((d for d in (",", ";", "\t") if d in lines[-1]), None)
    first = [t.strip().strip('"') for t in (lines[0].split(delim) if delim else lines[0].split())]
    header = None
    try:
        [float(t) for t in first]
    except ValueError:
        header, lines = [h.lower() for h in first], lines[1:]
    names = [c.strip() for c in columns.split(",")][:2] if columns else None
    idx: list[int]
    lonlat = False
    if names is not None:
        idx = [int(n) if n.isdigit() else (header.index(n.lower()) if header and n.lower() in header else -1)
               for n in names]
        if len(idx) != 2 or min(idx) < 0:
            raise ValueError(f"point file {path!r}: --columns {columns!r} does not name two columns of {header or 'the file'}")
        lonlat = header is not None and all(header[i] in ("lon", "long", "longitude", "lat", "latitude") for i in idx)
    elif header is not None:
        keys = [re.sub(r"[^a-z]", "", h) for h in header]
        xs = [i for i, k in enumerate(keys) if k in ("x", "east", "easting", "e", "lon", "long", "longitude")]
        ys = [i for i, k in enumerate(keys) if k in ("y", "north", "northing", "n", "lat", "latitude")]
        if not xs or not ys:
            raise ValueError(f"point file {path!r}: header {header} names no x/y (lon/lat) columns")
        idx = [xs[0], ys[0]]
        lonlat = keys[xs[0]] in ("lon", "long", "longitude")
    else:
        idx = [0, 1]
    try:
        data = np.loadtxt(lines, delimiter=delim, dtype=np.float64, ndmin=2, usecols=idx)
    except (ValueError, IndexError) as exc:
        raise ValueError(f"point file {path!r}: cannot parse numbers ({exc})") from None
    return data, lonlat


def read_prediction_points(path: str, *, columns: str | None = None, lonlat: bool | None = None,
                           origin: tuple[float, float] | dict[str, Any] | None = None,
                           crs: str | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Prediction points in the map frame: ``(xy (N, 2) m, lonlat (N, 2) degrees or None)``.

    Read with :func:`maps.points_io.load_points` (the options of ``train-map``); a text file
    without a depth column (``x y`` or ``lon lat``) is read here. ``origin`` is the map's CRS dict
    (:func:`map_crs`; an ``(lon, lat)`` tuple for the fallback): lon/lat is put in its frame, and
    ``crs`` (``"EPSG:32633"``) says the points are projected metres in that CRS, transformed to the
    map's. The lon/lat returned is that of every point whenever the map has a CRS.
    """
    mcrs = origin if isinstance(origin, dict) or origin is None else {
        "type": EQUIRECT, "wkt": None, "origin": [0.0, 0.0], "origin_lon_deg": float(origin[0]),
        "origin_lat_deg": float(origin[1])}
    if crs is not None and lonlat:
        raise ValueError("--crs is for projected points in metres; with --lonlat give no --crs")
    ll: NDArray[np.float64] | None = None
    try:
        ps: PointSet = load_points(path, kind="points", columns=columns, lonlat=False if crs else lonlat)
        xy = ps.xy
        proj = ps.metadata.get("projection")
        if isinstance(proj, dict):  # projected about the data's own centre: back to degrees
            lon, lat = map_to_lonlat(xy, proj)
            ll = np.column_stack([lon, lat])
    except (ValueError, KeyError, IndexError) as exc:
        if os.path.splitext(path)[1].lower() not in (".csv", ".txt", ".xyz", ".dat", ".asc", ".pts"):
            raise
        try:
            xy, hint = _xy_only_text(path, columns)
        except ValueError:
            raise ValueError(str(exc).strip("'\"")) from None
        if crs is None and (hint if lonlat is None else lonlat):
            ll = xy
    if crs is not None:
        if mcrs is None:
            raise ValueError(f"--crs {crs!r}: the map has no CRS (it was trained on plain metres): "
                             "give the points in map metres without --crs")
        xy = to_map(xy[:, 0], xy[:, 1], mcrs, crs)
    elif ll is not None:
        if mcrs is None:
            raise ValueError(f"{path!r} holds lon/lat but the map has no projection origin (it was trained on "
                             "metric coordinates): give the points in map metres (--no-lonlat)")
        xy = lonlat_to_map(ll[:, 0], ll[:, 1], mcrs)
    if mcrs is not None and (ll is None or crs is not None):
        lon, lat = map_to_lonlat(xy, mcrs)
        ll = np.column_stack([lon, lat])
    return xy, ll


# ---------------------------------------------------------------------------- writers
def write_points_csv(path: str | os.PathLike[str], xy: NDArray[np.float64], mean: NDArray[np.float64],
                     std: NDArray[np.float64], std_noise: NDArray[np.float64], lonlat: NDArray[np.float64] | None = None,
                     **kwargs: Any) -> None:
    """CSV ``x,y[,lon,lat],mean,std,std_with_noise`` (m, degrees); ``kwargs`` as ``fileio.atomic_write``."""
    cols = [xy[:, 0], xy[:, 1]] + ([lonlat[:, 0], lonlat[:, 1]] if lonlat is not None else []) + [mean, std, std_noise]
    names = ["x", "y"] + (["lon", "lat"] if lonlat is not None else []) + ["mean", "std", "std_with_noise"]
    table = np.column_stack(cols)
    kwargs.setdefault("what", "prediction file")
    atomic_write(path, lambda f: np.savetxt(f, table, delimiter=",", header=",".join(names), comments="", fmt="%.17g"),
                 **kwargs)


def write_geotiff(path: str | os.PathLike[str], x: NDArray[np.float64], y: NDArray[np.float64],
                  mean: NDArray[np.float64], std: NDArray[np.float64], crs: dict[str, Any] | None = None,
                  **kwargs: Any) -> None:
    """GeoTIFF with bands 1 = mean, 2 = std (m, float64, nodata NaN), north up.

    With the map's CRS dict ``crs`` (:func:`map_crs`) the file carries that CRS (its WKT) and the
    transform is in its metres (map frame + the CRS's origin); without, a local metric transform.
    """
    # Optional dependency (the ``geo`` extra), imported only when a GeoTIFF is written.
    import rasterio
    from rasterio.transform import Affine

    wkt, (ox, oy) = raster_crs(crs)
    r = float(x[1] - x[0]) if x.size > 1 else float(y[1] - y[0]) if y.size > 1 else 1.0
    transform = Affine(r, 0.0, float(x[0]) + ox - r / 2, 0.0, -r, float(y[-1]) + oy + r / 2)  # north-up, m
    kwargs.setdefault("what", "GeoTIFF")
    extra: dict[str, Any] = {} if wkt is None else {"crs": rasterio.crs.CRS.from_wkt(wkt)}
    with atomic_write_path(path, **kwargs) as tmp:
        with rasterio.open(tmp, "w", driver="GTiff", width=x.size, height=y.size, count=2, dtype="float64",
                           transform=transform, nodata=np.nan, **extra) as dst:
            dst.write(mean[::-1], 1)  # rows from north to south
            dst.write(std[::-1], 2)
            dst.set_band_description(1, "mean")
            dst.set_band_description(2, "std")
            frame = "local map frame (m), no CRS" if wkt is None else f"map CRS ({crs and crs['type']}), m"
            dst.update_tags(units="m", z="up (depths negative)", frame=frame)


def write_netcdf(path: str | os.PathLike[str], x: NDArray[np.float64], y: NDArray[np.float64],
                 mean: NDArray[np.float64], std: NDArray[np.float64], crs: dict[str, Any] | None = None,
                 **kwargs: Any) -> None:
    """NetCDF-4, CF-1.8: coordinates ``x``, ``y`` (m), variables ``mean``, ``std`` ``(y, x)`` (m, fill NaN).

    With the map's CRS dict ``crs`` the coordinates are in its metres (map frame + origin) and a CF
    ``grid_mapping`` variable ``crs`` (pyproj's CF attributes, with ``crs_wkt``) is referenced by both.
    """
    # Optional dependency (the ``geo`` extra), imported only when a NetCDF file is written.
    import netCDF4

    wkt, (ox, oy) = raster_crs(crs)
    x, y = x + ox, y + oy

    kwargs.setdefault("what", "NetCDF file")
    with atomic_write_path(path, **kwargs) as tmp, netCDF4.Dataset(tmp, "w", format="NETCDF4") as ds:
        ds.Conventions = "CF-1.8"
        ds.title = "SVGP map prediction"
        ds.source = "auvgp predict"
        ds.createDimension("x", x.size)
        ds.createDimension("y", y.size)
        for name, vals, axis, std_name in (("x", x, "X", "projection_x_coordinate"),
                                           ("y", y, "Y", "projection_y_coordinate")):
            v = ds.createVariable(name, "f8", (name,))
            v.units, v.axis, v.standard_name = "m", axis, std_name
            v.long_name = f"{'east' if name == 'x' else 'north'}ing in the {'local map frame' if wkt is None else 'map CRS'}"
            v[:] = vals
        if wkt is not None:
            import pyproj  # optional (geo extra), as netCDF4: the CRS's CF attributes

            gm = ds.createVariable("crs", "i4")
            for k, val in pyproj.CRS.from_wkt(wkt).to_cf().items():
                gm.setncattr(k, val)
            gm.crs_wkt = wkt
        for name, vals, long_name in (("mean", mean, "posterior mean of the seabed elevation (z up)"),
                                      ("std", std, "posterior standard deviation of the seabed elevation")):
            v = ds.createVariable(name, "f8", ("y", "x"), fill_value=np.nan)
            v.units, v.long_name = "m", long_name
            if name == "mean":
                v.positive = "up"
            if wkt is not None:
                v.grid_mapping = "crs"
            v[:] = vals


# ---------------------------------------------------------------------------- CLI
def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``auvgp predict``."""
    parser.add_argument("map", help="map file (SVGPMap format, from auvgp train-map)")
    parser.add_argument("points", nargs="?", default=None,
                        help="points to predict at: .csv/.xyz/.txt (x y [z], or lon lat with --lonlat), .npy, .npz; "
                        "without it, a grid (--grid-resolution)")
    parser.add_argument("--out", "-o", required=True,
                        help="output: a CSV for points; .tif/.tiff (GeoTIFF) or .nc (NetCDF) for a grid")
    add_force_argument(parser)
    parser.add_argument("--columns", default=None, help="points: comma-separated column names or 0-based indices of x,y[,z]")
    parser.add_argument("--lonlat", action=argparse.BooleanOptionalAction, default=None,
                        help="points: x/y columns are longitude/latitude (degrees), projected about the map's own "
                        "origin (when omitted: only if the header names lon/lat)")
    parser.add_argument("--crs", default=None, metavar="CRS",
                        help="points: x/y are projected metres in this CRS (e.g. EPSG:32633, pyproj), transformed "
                        "to the map's CRS")
    parser.add_argument("--grid-resolution", type=float, default=None, metavar="R", help="grid cell size (m)")
    parser.add_argument("--extent", type=float, nargs=4, default=None, metavar=("XMIN", "XMAX", "YMIN", "YMAX"),
                        help="grid extent in the map frame (m); the map's extent when omitted")
    parser.add_argument("--max-memory", type=parse_size, default=None, metavar="SIZE",
                        help="memory limit such as 8G (default: $AUVGP_MAX_MEMORY or half the RAM)")
    parser.add_argument("--device", choices=DEVICE_CHOICES, default="cpu",
                        help="where the predictor runs: cpu (default), cuda, or auto (cuda when available)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def cli_main(args: argparse.Namespace) -> int:
    """Run ``auvgp predict``: points to CSV, or a grid to GeoTIFF/NetCDF."""
    inputs = [args.map, args.points]
    out = os.fspath(args.out)
    ext = os.path.splitext(out)[1].lower()
    if args.points is None:
        if args.grid_resolution is None:
            raise ValueError("give POINTS to predict at, or --grid-resolution R for a grid")
        if getattr(args, "crs", None) is not None:
            raise ValueError(f"--crs {args.crs!r} applies to POINTS; a grid is written in the map's own CRS")
        if ext not in GRID_EXT:
            raise ValueError(f"--out {out!r}: a grid is written as .tif/.tiff (GeoTIFF) or .nc (NetCDF), not {ext!r}")
        if not (math.isfinite(args.grid_resolution) and args.grid_resolution > 0):
            raise ValueError(f"--grid-resolution must be a positive number of metres, got {args.grid_resolution}")
    elif args.grid_resolution is not None or args.extent is not None:
        raise ValueError("--grid-resolution/--extent make a grid: give either POINTS or a grid, not both")
    elif ext in GRID_EXT:
        raise ValueError(f"--out {out!r}: points are written as CSV (.csv), not {ext!r}")
    resolution = math.nan if args.grid_resolution is None else float(args.grid_resolution)
    device = str(resolve_device(getattr(args, "device", "cpu")))  # a clear error before the work
    check_output(out, inputs=inputs, force=args.force, what="prediction file")  # before the work
    smap = SVGPMap.load(args.map)
    write_kw: dict[str, Any] = {"inputs": inputs, "force": args.force}
    if args.points is not None:
        xy, ll = read_prediction_points(args.points, columns=args.columns, lonlat=args.lonlat, origin=map_crs(smap),
                                        crs=getattr(args, "crs", None))
        mean, std, std_n = predict_points(smap, xy, progress=not args.quiet, device=device)
        write_points_csv(out, xy, mean, std, std_n, ll, **write_kw)
        print(f"wrote {out}: {xy.shape[0]} points (x, y{', lon, lat' if ll is not None else ''}, mean, std, "
              "std_with_noise; m)")
        return 0
    x, y, mean, std = predict_grid(smap, args.extent, resolution, progress=not args.quiet,
                                   max_memory=args.max_memory, device=device)
    (write_netcdf if ext == ".nc" else write_geotiff)(out, x, y, mean, std, crs=map_crs(smap), **write_kw)
    print(f"wrote {out}: {x.size} x {y.size} grid at {resolution:g} m, mean and std (m)")
    return 0
