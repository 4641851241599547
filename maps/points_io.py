"""Training point sets for SVGP maps: missions, uncertain-input datasets and users' own point clouds.

``load_points(path)`` returns a :class:`PointSet` — inputs ``xy`` ``(N, 2)`` in the map frame (m),
targets ``z`` ``(N,)`` (m, up: depths negative) and optionally per-point input covariances
``cov_xy`` ``(N, 2, 2)`` (m²) for uncertain-input (UI) training.

Accepted files:

* a mission ``.npz`` (``auvgp_env.sim.mission.Mission``): the dead-reckoned point cloud of the training
  section (``mission.point_cloud(source="dr", subset="train")``), no covariances;
* an uncertain-input dataset (``auvgp_env.uncertainty.propagate.UncertainInputs``): the propagated means and
  their xy covariances; with ``prefer="dr"`` the DR points instead (the paper's DI baseline);
* a point cloud of a user's survey: text (``.xyz``/``.txt``/``.csv``/``.dat``, comma, semicolon,
  tab or space separated, with or without a header line), plain or compressed (``.gz``, ``.bz2``,
  ``.xz``, single-member ``.zip`` around the text extension: ``soundings.csv.xz``), ``.npy``
  ``(N, 3)`` or ``(N, 6)``, or ``.npz`` with ``xy``+``z`` (+``cov_xy``) or ``points`` arrays.
  Columns are ``x y z`` optionally followed by ``sxx sxy syy`` (input covariance, m²). A header may
  name them, in any case and with a unit suffix (``_m``, ``(m)``, ``[m]``); recognised names:
  x/east/easting/lon/longitude, y/north/northing/lat/latitude,
  z/elevation/height/depth/bathymetry, sxx/var_x, sxy/cov_xy, syy/var_y.
* depth sign: a z column named ``depth``/``bathymetry`` whose values are mostly positive (or
  ``z_positive_down=True``) holds positive-down depths and is negated to the z-up convention;
  ``metadata["z_convention"]`` says which was applied.
* lon/lat: longitude/latitude in degrees (x/y columns named lon/lat, also when picked with
  ``columns=``, or ``lonlat=True``) is projected to local east/north metres with
  a local transverse Mercator about the centre of the data (:mod:`auvgp_env.sim.crs`; without pyproj
  the equirectangular fallback, with a warning above ~13 km at 45°); the CRS dict is
  ``metadata["projection"]``. Projected x/y in metres with ``crs="EPSG:xxxx"`` keep that CRS.
  Mismatches are errors: lon/lat names with ``lonlat=False``; degree-range values for lon/lat
  asked or named; and, with ``lonlat`` unset, unnamed columns whose values look like degrees
  (at least 20 points inside [-180, 180] x [-90, 90] spanning less than 3 on both axes).

A UI dataset covers every beam of its mission; pass ``mission=`` (the mission file it was
propagated from) to keep only the training section (outer loops), as the paper trains.

Missions and UI datasets carry the CRS of the terrain they were simulated over (a projected
GeoTIFF/NetCDF, or a lon/lat grid projected by ``terrain_io``; :attr:`Mission.crs`,
:func:`ui_crs`): it is the point set's ``metadata["projection"]``, as for a user's lon/lat or
``crs=`` points, so the map trained on them can give its outputs back in lon/lat. Procedural
terrains have none (plain metres).
"""

from __future__ import annotations

import io
import os
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.fileio import COMPRESSIONS, atomic_write, load_npy, open_npz, read_text, split_compression
from auvgp_env.limits import real_array
from auvgp_env.sim.crs import crs_for_lonlat, crs_for_projected, lonlat_to_map
from auvgp_env.sim.mission import SECTION_OUTER, Mission, metadata_crs
from auvgp_env.sim.terrain_io import unwrap_longitudes
from auvgp_env.sim.terrain_readers import column_key
from auvgp_env.uncertainty.inputs import UncertainInputs

__all__ = ["PointSet", "load_points", "lonlat_to_local", "lonlat_to_map_crs", "save_points_csv", "ui_crs"]

_TEXT_EXT = (".xyz", ".txt", ".csv", ".dat", ".asc", ".pts")

_NAMES: dict[str, tuple[str, ...]] = {
    "x": ("x", "east", "easting", "e", "lon", "long", "longitude"),
    "y": ("y", "north", "northing", "n", "lat", "latitude"),
    "z": ("z", "elevation", "height", "depth", "bathymetry", "bathy", "h", "zup"),
    "sxx": ("sxx", "var_x", "varx", "cxx", "sigma_xx"),
    "sxy": ("sxy", "cov_xy", "covxy", "cxy", "sigma_xy"),
    "syy": ("syy", "var_y", "vary", "cyy", "sigma_yy"),
}
_LONLAT_NAMES = ("lon", "long", "longitude", "lat", "latitude")
# z columns holding positive-down depths when their values are mostly positive.
_DEPTH_NAMES = ("depth", "bathymetry", "bathy")
# x/y spanning less than this (both) while inside the degree ranges look like lon/lat, not metres.
_GEO_SPAN_DEG = 3.0
_GEO_MIN_POINTS = 20  # fewer points (a handful to predict at, a degenerate cloud) are never guessed to be degrees


@dataclass
class PointSet:
    """Training data of one map: ``xy`` ``(N, 2)`` (m, map frame), ``z`` ``(N,)`` (m, up), optional ``cov_xy``.

    ``cov_xy`` ``(N, 2, 2)`` is the covariance of each input's xy position (m²), or None for
    deterministic inputs. ``metadata`` records the source (path, kind, projection origin, ...).
    """

    xy: NDArray[np.float64]
    z: NDArray[np.float64]
    cov_xy: NDArray[np.float64] | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # NaN rows are allowed (training drops and counts them); complex or non-numeric are not.
        self.xy = real_array(self.xy, "PointSet.xy", (None, 2), finite=False)
        self.z = real_array(self.z, "PointSet.z", finite=False)
        if self.z.shape != (self.xy.shape[0],):
            raise ValueError(f"PointSet.z must have shape ({self.xy.shape[0]},), got {self.z.shape}")
        if self.cov_xy is not None:
            self.cov_xy = real_array(self.cov_xy, "PointSet.cov_xy", finite=False)
            if self.cov_xy.shape != (self.xy.shape[0], 2, 2):
                raise ValueError(f"PointSet.cov_xy must have shape ({self.xy.shape[0]}, 2, 2), got {self.cov_xy.shape}")

    def __len__(self) -> int:
        return int(self.xy.shape[0])


# ---------------------------------------------------------------------------- projection
def lonlat_to_local(
    lon_deg: ArrayLike, lat_deg: ArrayLike, origin: tuple[float, float] | None = None
) -> tuple[NDArray[np.float64], tuple[float, float]]:
    """Project longitude/latitude (degrees, WGS-84) to local east/north metres: ``(xy (N, 2) m, origin)``.

    :func:`lonlat_to_map_crs` without the CRS dict (``origin`` ``(lon, lat)`` degrees defaults to
    the centre of the bounding box of the finite points).
    """
    xy, crs = lonlat_to_map_crs(lon_deg, lat_deg, origin)
    return xy, (float(crs["origin_lon_deg"]), float(crs["origin_lat_deg"]))


def lonlat_to_map_crs(
    lon_deg: ArrayLike, lat_deg: ArrayLike, origin: tuple[float, float] | None = None, *, where: str = "lon/lat data"
) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """Project longitude/latitude (degrees, WGS-84) to the map frame: ``(xy (N, 2) m, CRS dict)``.

    The CRS is :func:`auvgp_env.sim.crs.crs_for_lonlat`'s: a local transverse Mercator about
    ``origin`` (default: the centre of the data) with pyproj, else the equirectangular fallback
    (a warning above the extent where it errs by more than 0.1 %). The dict goes in metadata.
    """
    lon = np.asarray(lon_deg, dtype=np.float64).reshape(-1)
    lat = np.asarray(lat_deg, dtype=np.float64).reshape(-1)
    if lon.shape != lat.shape:
        raise ValueError(f"lon and lat must have the same length, got {lon.shape} and {lat.shape}")
    ok = np.isfinite(lon) & np.isfinite(lat)
    if np.any(ok & ((np.abs(lat) > 85.0) | (lon < -180.0) | (lon > 360.0))):
        raise ValueError(
            "lon/lat out of range (lon in [-180, 360], |lat| <= 85 degrees for the local projection): "
            "are these columns really degrees? (pass lonlat=False / --no-lonlat for metres)"
        )
    if origin is None:
        if not np.any(ok):
            raise ValueError("no finite lon/lat to choose a projection origin from")
        ulon = unwrap_longitudes(lon[ok])  # across the date line the centre is near 180, not 0
        lon0 = 0.5 * (ulon.min() + ulon.max())
        origin = ((lon0 + 180.0) % 360.0 - 180.0, 0.5 * (lat[ok].min() + lat[ok].max()))
    crs = crs_for_lonlat(lon[ok], lat[ok], (float(origin[0]), float(origin[1])), where=where)
    return lonlat_to_map(lon, lat, crs), crs


# ---------------------------------------------------------------------------- text / npy point clouds
def _canonical(name: str) -> str | None:
    key = column_key(name)
    for canon, aliases in _NAMES.items():
        if key in aliases:
            return canon
    return None


def _read_text(path: str) -> tuple[NDArray[np.float64], list[str] | None]:
    text = read_text(path, what="point file")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ValueError(f"point file {path!r} holds no data lines")
    sample = lines[0] if len(lines) == 1 else lines[1]
    delim: str | None = None
    for d in (",", ";", "\t"):
        if d in sample:
            delim = d
            break
    first = [t for t in (lines[0].split(delim) if delim else lines[0].split())]
    header: list[str] | None = None
    try:
        [float(t) for t in first]
    except ValueError:
        header = [t.strip().strip('"') for t in first]
        lines = lines[1:]
    if not lines:
        raise ValueError(f"point file {path!r} has a header but no data lines")
    try:
        data = np.loadtxt(io.StringIO("\n".join(lines)), delimiter=delim, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise ValueError(f"point file {path!r}: cannot parse numbers ({exc}); expected columns x y z [sxx sxy syy]") from None
    return data, header


def _columns_from(
    ncol: int, header: list[str] | None, columns: str | None, path: str
) -> tuple[dict[str, int], bool, bool]:
    """Map canonical names to column indices; also say whether header implied lon/lat or depth-down."""
    lonlat_hint = depth_hint = False
    if columns is not None:
        names = [c.strip() for c in columns.split(",")]
        if header is not None:
            idx = {}
            low = [h.lower() for h in header]
            for canon, n in zip(("x", "y", "z", "sxx", "sxy", "syy"), names):
                if n.isdigit():
                    idx[canon] = int(n)
                elif n.lower() in low:
                    idx[canon] = low.index(n.lower())
                else:
                    raise ValueError(f"point file {path!r}: column {n!r} not in header {header}")
            lonlat_hint, depth_hint = _name_hints(header, idx)
        else:
            idx = {canon: int(n) for canon, n in zip(("x", "y", "z", "sxx", "sxy", "syy"), names)}
    elif header is not None:
        idx = {}
        for i, h in enumerate(header):
            found = _canonical(h)
            if found is not None and found not in idx:
                idx[found] = i
        lonlat_hint, depth_hint = _name_hints(header, idx)
        missing = [c for c in ("x", "y", "z") if c not in idx]
        if missing:
            raise ValueError(
                f"point file {path!r}: header {header} names no {'/'.join(missing)} column; "
                "name them x,y,z (or lon,lat,depth; any case, unit suffixes such as _m allowed) or pass "
                "columns='i,j,k' (--columns)"
            )
    else:
        # Without a header the layout must be exact: a 4th column used to be dropped silently.
        if ncol == 3:
            idx = {"x": 0, "y": 1, "z": 2}
        elif ncol == 6:
            idx = {"x": 0, "y": 1, "z": 2, "sxx": 3, "sxy": 4, "syy": 5}
        else:
            raise ValueError(f"point file {path!r} has {ncol} columns without a header; expected 3 (x y z) or 6 "
                             "(x y z sxx sxy syy): add a header naming them or pick columns with --columns x,y,z "
                             "(columns= in Python)")
    for k, v in idx.items():
        if not 0 <= v < ncol:
            raise ValueError(f"point file {path!r}: column {v} for {k} is out of range (file has {ncol} columns)")
    cov_cols = [c for c in ("sxx", "sxy", "syy") if c in idx]
    if cov_cols and len(cov_cols) != 3:
        raise ValueError(f"point file {path!r}: covariance needs all of sxx, sxy, syy columns, found only {cov_cols}")
    return idx, lonlat_hint, depth_hint


def _name_hints(header: list[str], idx: dict[str, int]) -> tuple[bool, bool]:
    """Whether the header names of the x/y columns say lon/lat, and the z column's a depth name."""
    def key(canon: str) -> str:
        return column_key(header[idx[canon]]) if canon in idx and 0 <= idx[canon] < len(header) else ""

    lonlat = key("x") in _LONLAT_NAMES or key("y") in _LONLAT_NAMES
    return lonlat, key("z") in _DEPTH_NAMES


def _looks_lonlat(x: NDArray[np.float64], y: NDArray[np.float64]) -> bool:
    """At least :data:`_GEO_MIN_POINTS` distinct values inside [-180, 180] x [-90, 90] spanning less than
    :data:`_GEO_SPAN_DEG` on both axes (a real survey in metres is wider than that)."""
    ok = np.isfinite(x) & np.isfinite(y)
    if np.count_nonzero(ok) < _GEO_MIN_POINTS:
        return False
    x, y = x[ok], y[ok]
    inside = bool(np.all(np.abs(x) <= 180.0) and np.all(np.abs(y) <= 90.0))
    return inside and 0.0 < float(np.ptp(x)) < _GEO_SPAN_DEG and 0.0 < float(np.ptp(y)) < _GEO_SPAN_DEG


def _decide_lonlat(x: NDArray[np.float64], y: NDArray[np.float64], lonlat: bool | None, hint: bool,
                   path: str, names: str) -> bool:
    """lon/lat or metres, from ``lonlat`` (the caller's choice), the column names and the values; mismatches raise."""
    ok = np.isfinite(x) & np.isfinite(y)
    in_range = bool(np.all(np.abs(x[ok]) <= 360.0) and np.all(np.abs(y[ok]) <= 90.0))
    if lonlat is False and hint:
        raise ValueError(f"point file {path!r}: columns {names} are named as longitude/latitude but lonlat=False "
                         "(--no-lonlat) says metres: drop --no-lonlat to project the degrees, or rename the columns "
                         "x,y if they really are metres")
    if (lonlat or hint) and not in_range:
        how = "lonlat=True (--lonlat)" if lonlat else "their names"
        raise ValueError(f"point file {path!r}: columns {names} are lon/lat by {how} but their values are outside "
                         "[-180, 360] x [-90, 90] degrees: are they metres? (pass lonlat=False / --no-lonlat)")
    if lonlat is None and not hint and _looks_lonlat(x, y):
        raise ValueError(f"point file {path!r}: columns {names} look like longitude/latitude degrees (inside "
                         f"[-180, 180] x [-90, 90], spanning less than {_GEO_SPAN_DEG:g} on both axes) but nothing says "
                         "so: pass lonlat=True (--lonlat) to project them, or lonlat=False (--no-lonlat) if they are "
                         "metres")
    return bool(hint if lonlat is None else lonlat)


def _from_table(
    data: NDArray[np.float64],
    header: list[str] | None,
    path: str,
    columns: str | None,
    lonlat: bool | None,
    z_positive_down: bool | None,
    fmt: str,
    crs: str | None = None,
) -> PointSet:
    if data.ndim != 2:
        raise ValueError(f"point file {path!r}: expected a 2-D table (N, 3) or (N, 6), got shape {data.shape}")
    if data.shape[0] == 0:
        raise ValueError(f"point file {path!r} holds no points (0 rows)")
    idx, lonlat_hint, depth_hint = _columns_from(data.shape[1], header, columns, path)
    x, y, z = data[:, idx["x"]], data[:, idx["y"]], data[:, idx["z"]]
    names = (f"{header[idx['x']]!r}, {header[idx['y']]!r}" if header is not None
             else f"{idx['x']}, {idx['y']} (x, y)")
    is_lonlat = _decide_lonlat(x, y, lonlat, lonlat_hint, path, names)
    zf = z[np.isfinite(z)]
    mostly_positive = bool(zf.size) and np.count_nonzero(zf > 0) > 0.5 * zf.size
    down = (depth_hint and mostly_positive) if z_positive_down is None else bool(z_positive_down)
    md: dict[str, Any] = {"source": os.path.abspath(path), "kind": "points", "format": fmt, "columns": idx}
    zname = repr(header[idx["z"]]) if header is not None else f"{idx['z']}"
    if down:
        why = "--depth-positive-down" if z_positive_down else "a depth name with mostly positive values"
        md["z_convention"] = f"positive-down depth (column {zname}, {why}), negated to z up"
    else:
        md["z_convention"] = f"z up (column {zname}, as read)"
    md["lonlat"] = is_lonlat
    if is_lonlat and crs is not None:
        raise ValueError(f"point file {path!r}: crs={crs!r} (--crs) is for projected x/y in metres but the columns "
                         f"{names} are lon/lat degrees: drop --crs (lon/lat goes to a local transverse Mercator)")
    if is_lonlat:
        xy, md["projection"] = lonlat_to_map_crs(x, y, where=f"point file {path!r}")
    elif crs is not None:
        md["projection"] = crs_for_projected(crs, x, y)
        xy = np.stack([x - md["projection"]["origin"][0], y - md["projection"]["origin"][1]], axis=-1)
    else:
        xy = np.stack([x, y], axis=-1)
    if down:
        z = -z
        md["z_negated"] = True
    cov = None
    if "sxx" in idx:
        sxx, sxy, syy = data[:, idx["sxx"]], data[:, idx["sxy"]], data[:, idx["syy"]]
        cov = np.stack([np.stack([sxx, sxy], -1), np.stack([sxy, syy], -1)], -2)
    return PointSet(xy=xy, z=np.ascontiguousarray(z, dtype=np.float64), cov_xy=cov, metadata=md)


def _from_npz_points(z: np.lib.npyio.NpzFile, path: str, lonlat: bool | None, z_positive_down: bool | None,
                     crs: str | None = None) -> PointSet | None:
    keys = set(z.files)
    if {"xy", "z"} <= keys:
        xy = real_array(z["xy"], f"{path!r}: array 'xy'", finite=False)
        zz = real_array(z["z"], f"{path!r}: array 'z'", finite=False).reshape(-1)
        cov = real_array(z["cov_xy"], f"{path!r}: array 'cov_xy'", finite=False) if "cov_xy" in keys else None
        if xy.ndim != 2 or xy.shape[1] != 2 or zz.shape[0] != xy.shape[0]:
            raise ValueError(f"{path!r}: arrays 'xy' (N, 2) and 'z' (N,) expected, got {xy.shape} and {zz.shape}")
        table = np.column_stack([xy, zz])
        ps = _from_table(table, None, path, None, lonlat, z_positive_down, "npz", crs)
        if cov is not None:
            ps = PointSet(ps.xy, ps.z, cov, ps.metadata)
        return ps
    if "points" in keys:
        pts = real_array(z["points"], f"{path!r}: array 'points'", finite=False)
        return _from_table(pts, None, path, None, lonlat, z_positive_down, "npz", crs)
    return None


# ---------------------------------------------------------------------------- missions and UI datasets
def _from_mission(path: str) -> PointSet:
    mission = Mission.load(path)
    pts = np.asarray(mission.point_cloud(source="dr", subset="train"), dtype=np.float64)
    if pts.shape[0] == 0:
        train, _ = mission.split()
        why = "it has no pings there" if not train.any() else "none of its beams there returned"
        raise ValueError(f"mission {path!r} has no training rows in section {SECTION_OUTER} (outer loops): {why}; "
                         f"a --transect mission is all validation section, train on a survey mission")
    md: dict[str, Any] = {"source": os.path.abspath(path), "kind": "mission", "subset": "train", "points": "dr"}
    if mission.crs is not None:  # the frame of the terrain it was flown over: the map's CRS
        md["projection"] = mission.crs
    return PointSet(xy=pts[:, :2], z=pts[:, 2], cov_xy=None, metadata=md)


def ui_crs(ui: UncertainInputs) -> dict[str, Any] | None:
    """The CRS dict of a UI dataset's map frame: its ``metadata["projection"]`` (``propagate``), or, for a
    dataset propagated before that was written, its mission's (``metadata["mission_metadata"]``); None without one."""
    own = ui.metadata.get("projection")
    if isinstance(own, dict):
        return metadata_crs({"projection": own})
    return metadata_crs(ui.metadata.get("mission_metadata"))


def _check_same_crs(a: dict[str, Any] | None, b: dict[str, Any] | None, path: str, mission: Any) -> None:
    """A UI dataset and the mission given with it must be in one frame (or neither have a CRS)."""
    if a is None or b is None:
        return
    key = ("type", "wkt", "origin")
    if any(a.get(k) != b.get(k) for k in key):
        raise ValueError(f"UI dataset {path!r} and mission {os.fspath(mission)!r} are in different CRS frames "
                         f"({a.get('type')}, origin {a.get('origin')} vs {b.get('type')}, origin {b.get('origin')}): "
                         "not the mission it was propagated from")


def _from_ui(path: str, prefer: str, mission: str | os.PathLike | None = None) -> PointSet:
    ui = UncertainInputs.load(path)
    md: dict[str, Any] = {"source": os.path.abspath(path), "kind": "ui", "subset": "all"}
    keep = np.ones(len(ui), dtype=bool)
    crs = ui_crs(ui)
    if mission is not None:
        m = Mission.load(mission)
        train, _ = m.split()
        if ui.ping_index.size and int(ui.ping_index.max()) >= train.shape[0]:
            raise ValueError(
                f"UI dataset {path!r} has ping indices up to {int(ui.ping_index.max())} but mission {mission!r} has "
                f"{train.shape[0]} pings: not the mission it was propagated from"
            )
        keep = train[ui.ping_index]
        md.update(subset="train", mission=os.path.abspath(os.fspath(mission)))
        _check_same_crs(crs, m.crs, path, mission)
        crs = crs or m.crs
    if crs is not None:  # the frame of the mission it was propagated from: the map's CRS
        md["projection"] = crs
    pts = np.asarray(ui.dr_points if prefer == "dr" else ui.mean, dtype=np.float64)[keep]
    md["points"] = "dr" if prefer == "dr" else "mean"
    cov = np.asarray(ui.cov_xy, dtype=np.float64)[keep]
    return PointSet(xy=pts[:, :2], z=pts[:, 2], cov_xy=cov, metadata=md)


def load_points(
    path: str | os.PathLike,
    kind: Literal["auto", "mission", "ui", "points"] = "auto",
    prefer: Literal["mean", "dr"] = "mean",
    columns: str | None = None,
    lonlat: bool | None = None,
    crs: str | None = None,
    z_positive_down: bool | None = None,
    mission: str | os.PathLike | None = None,
) -> PointSet:
    """Load the training points of a map from a mission, UI dataset or point-cloud file.

    Args:
        path: the file.
        kind: ``"auto"`` detects missions and UI datasets (``.npz``) and point clouds by content.
        prefer: for a UI dataset, ``"mean"`` (propagated means, for UI training) or ``"dr"``
            (the dead-reckoned points, the paper's DI baseline); covariances come along either way.
        columns: comma-separated column names (with a header) or 0-based indices for
            ``x,y,z[,sxx,sxy,syy]``; default: from the header, else ``x y z [sxx sxy syy]``.
        lonlat: the x/y columns are longitude/latitude (degrees); None: only if the header says so
            (values that look like degrees without such names are an error asking to choose).
        crs: the CRS of projected x/y in metres (``"EPSG:32633"``, pyproj): the map frame is that CRS
            less a stored origin (``metadata["projection"]``, :mod:`auvgp_env.sim.crs`).
        z_positive_down: z is a positive-down depth (negated on load); None: only for a
            ``depth``/``bathymetry`` column with mostly positive values.
        mission: for a UI dataset, the mission file it was propagated from: keep only the beams of
            the training section (outer loops). Without it every beam is kept.

    Raises:
        FileNotFoundError: no such file.
        ValueError: unknown format, unparsable content or inconsistent columns (message says which).
    """
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise FileNotFoundError(f"point file {p!r} does not exist")
    ext, comp = split_compression(p)
    if comp is not None and ext not in _TEXT_EXT:
        raise ValueError(f"point file {p!r}: {comp} compression is read around a text point file only "
                         f"({', '.join(e + comp for e in _TEXT_EXT)}), not {ext or 'no extension'!r}")
    if kind == "mission":
        return _from_mission(p)
    if kind == "ui":
        return _from_ui(p, prefer, mission)
    if kind not in ("auto", "points"):
        raise ValueError(f"kind must be 'auto', 'mission', 'ui' or 'points', got {kind!r}")
    if ext in _TEXT_EXT:  # plain or compressed (.gz/.bz2/.xz/.zip around it)
        data, header = _read_text(p)
        return _from_table(data, header, p, columns, lonlat, z_positive_down, "text", crs)
    if ext in (".npy", ".npz"):
        if not zipfile.is_zipfile(p):  # by content: a plain .npy named .npz is read as one
            loaded = load_npy(p, what="point file", hint="a text point cloud needs the extension .xyz, .csv or .txt")
            if loaded.dtype.names:  # structured array: use field names as the header
                header = list(loaded.dtype.names)
                data = np.column_stack([real_array(loaded[n], f"{p!r}: field {n!r}", finite=False) for n in header])
                return _from_table(data, header, p, columns, lonlat, z_positive_down, "npy", crs)
            data = real_array(loaded, f"point file {p!r}", finite=False)
            return _from_table(data, None, p, columns, lonlat, z_positive_down, "npy", crs)
        with open_npz(p, what="point file", hint="save the points with numpy.savez (arrays 'xy' and 'z')") as z:
            keys = set(z.files)
            if kind == "auto" and "mission_json" in keys:
                is_mission = True
            else:
                is_mission = False
                ps = _from_npz_points(z, p, lonlat, z_positive_down, crs)
                if ps is not None:
                    return ps
        if is_mission:
            return _from_mission(p)
        if kind == "auto":
            try:
                return _from_ui(p, prefer, mission)
            except (ValueError, KeyError, AttributeError) as exc:
                raise ValueError(
                    f"{p!r} is an .npz that is neither a mission, a UI dataset ({exc}) nor a point set "
                    "with 'xy'+'z' or 'points' arrays"
                ) from None
        raise ValueError(f"{p!r}: .npz without 'xy'+'z' or 'points' arrays and not a mission file")
    raise ValueError(
        f"point file {p!r}: unknown extension {ext!r}; use .xyz/.txt/.csv/.dat (x y z [sxx sxy syy]), optionally "
        f"compressed ({'/'.join(COMPRESSIONS)}, e.g. soundings.csv.xz), .npy or .npz"
    )


def save_points_csv(path: str | os.PathLike, points: PointSet, *, force: bool = True,
                    inputs: Iterable[str | os.PathLike | None] = ()) -> None:
    """Write ``points`` as CSV with header ``x,y,z[,sxx,sxy,syy]`` (m, m²), readable by :func:`load_points`.

    Atomic, under the output rule of ``auvgp_env.fileio.atomic_write`` (``force``, ``inputs``).
    """
    cols = [points.xy[:, 0], points.xy[:, 1], points.z]
    names = ["x", "y", "z"]
    if points.cov_xy is not None:
        cols += [points.cov_xy[:, 0, 0], points.cov_xy[:, 0, 1], points.cov_xy[:, 1, 1]]
        names += ["sxx", "sxy", "syy"]
    table = np.column_stack(cols)
    atomic_write(path, lambda f: np.savetxt(f, table, delimiter=",", header=",".join(names), comments="", fmt="%.17g"),
                 force=force, inputs=inputs, what="point file")
