"""Coordinate reference systems of the map frame (pyproj, the optional ``geo`` extra).

Every map, terrain and mission works in a metric east/north frame (m). Where that frame comes
from is a *CRS dict*, JSON-able, stored in metadata (``metadata["projection"]``), so that every
output can be given back in lon/lat (:func:`map_to_lonlat`):

- **lon/lat input, pyproj installed** (``type: "local_tm"``): a transverse Mercator on WGS84
  centred on the data (``+proj=tmerc +lat_0=<lat0> +lon_0=<lon0> +k=1``), so the centre of the
  data is x = y = 0. Chosen over UTM because it is centred on the data wherever the data are: no
  zone edges (a survey across a UTM zone boundary, or near the date line, is no special case), the
  scale error stays ``(d/R)² / 2`` of the distance ``d`` from the data's centre (0.0031 % at 50 km,
  0.077 % at 250 km, 0.31 % at 500 km, measured against WGS84 geodesics) instead of UTM's 0.04 %
  at the central meridian, and the frame keeps the small coordinates the maps train best on.
  Users who want UTM give projected input with ``crs="EPSG:326xx"``.
- **projected input** (``crs="EPSG:xxxx"`` or any pyproj CRS string, ``type: "projected"``): used
  as is; the map frame is that CRS's metres less a stored ``origin`` (the data's centre rounded
  to 1 km, keeping coordinates small for float32 training). The dict holds the CRS's WKT. A
  projected GeoTIFF or NetCDF terrain keeps its grid in the CRS's own metres (``origin`` 0, 0;
  :func:`crs_for_projected` with ``origin=``).
- **lon/lat input, no pyproj** (``type: "local_equirectangular_wgs84"``): the fallback, the
  home-made :func:`auvgp_env.sim.terrain_io.project_lonlat`. Its distances err by about
  ``tan|lat0| h / R + (h / R)² / 2`` for a north-south half-extent ``h``: 0.1 % is exceeded above
  an extent of about **13 km at |lat0| = 45°** (7 km at 60°, 22 km at 30°, ~550 km at the
  equator; measured against WGS84 geodesics, pyproj's TM erring < 0.001 % there), and above that
  a warning asks for ``pip install 'auvgp-env[geo]'``.

Every dict has ``type``, ``wkt`` (or None for the fallback), ``proj`` (a PROJ string or None),
``origin`` ``[x0, y0]`` (m, in that CRS) and, for lon/lat ones, ``origin_lon_deg`` /
``origin_lat_deg`` (the data's centre).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "have_pyproj", "crs_for_lonlat", "crs_for_projected", "lonlat_to_map", "map_to_lonlat", "to_map",
    "equirectangular_error", "raster_crs", "describe_crs", "crs_kind", "EQUIRECT_MAX_ERROR", "EQUIRECT", "LOCAL_TM", "PROJECTED",
]

_R = 6_371_000.0
EQUIRECT_MAX_ERROR = 1e-3  # relative distance error of the fallback above which it warns
LOCAL_TM = "local_tm"
PROJECTED = "projected"
EQUIRECT = "local_equirectangular_wgs84"


def have_pyproj() -> bool:
    """Whether pyproj (the ``geo`` extra) can be imported."""
    try:
        import pyproj  # noqa: F401  # optional (geo extra): only its presence is asked
    except ImportError:
        return False
    return True


def _pyproj() -> Any:
    import pyproj  # optional dependency (geo extra): imported only where a CRS is needed

    return pyproj


def equirectangular_error(lat: NDArray[np.float64], lat0: float) -> float:
    """Estimated worst relative distance error of the equirectangular fallback over ``lat`` (degrees)."""
    h = float(np.nanmax(np.abs(np.asarray(lat, dtype=np.float64) - lat0))) * np.pi / 180.0 * _R
    return float(np.tan(np.radians(min(abs(lat0), 89.0))) * h / _R + 0.5 * (h / _R) ** 2)


def _centre(lon: NDArray[np.float64], lat: NDArray[np.float64]) -> tuple[float, float]:
    ok = np.isfinite(lon) & np.isfinite(lat)
    if not ok.any():
        raise ValueError("no finite lon/lat to choose a projection origin from")
    lon0 = 0.5 * (lon[ok].min() + lon[ok].max())
    return float((lon0 + 180.0) % 360.0 - 180.0), float(0.5 * (lat[ok].min() + lat[ok].max()))


def crs_for_lonlat(lon: ArrayLike, lat: ArrayLike, origin: tuple[float, float] | None = None,
                   *, where: str = "lon/lat data") -> dict[str, Any]:
    """The CRS dict for lon/lat data: local TM about the centre (or ``origin``); without pyproj the fallback."""
    lo = np.asarray(lon, dtype=np.float64)
    la = np.asarray(lat, dtype=np.float64)
    lon0, lat0 = (float(origin[0]), float(origin[1])) if origin is not None else _centre(lo, la)
    base = {"origin": [0.0, 0.0], "origin_lon_deg": lon0, "origin_lat_deg": lat0}
    if not have_pyproj():
        err = equirectangular_error(la, lat0) if la.size else 0.0
        if err > EQUIRECT_MAX_ERROR:
            warnings.warn(
                f"{where}: pyproj is not installed, so lon/lat goes through the local equirectangular fallback, "
                f"whose distances err by about {100 * err:.2f} % over this extent (> {100 * EQUIRECT_MAX_ERROR:.1f} %"
                "; above ~13 km at 45° latitude): pip install 'auvgp-env[geo]' for a transverse Mercator",
                stacklevel=3)
        return {"type": EQUIRECT, "wkt": None, "proj": None, **base}
    proj = f"+proj=tmerc +lat_0={lat0!r} +lon_0={lon0!r} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"
    wkt = _pyproj().CRS.from_proj4(proj).to_wkt()
    return {"type": LOCAL_TM, "wkt": wkt, "proj": proj, **base}


def crs_for_projected(crs: Any, x: ArrayLike, y: ArrayLike, *,
                      origin: tuple[float, float] | None = None) -> dict[str, Any]:
    """The CRS dict for data in the projected CRS ``crs`` (``"EPSG:32633"``, a WKT or a pyproj CRS).

    ``origin`` ``(x0, y0)`` (m, in that CRS) is subtracted to give the map frame; None: the data's
    centre rounded to 1 km. ``origin_lon_deg`` / ``origin_lat_deg`` are the lon/lat of that
    rounded centre, or, with an explicit ``origin``, of the data's centre (an origin such as 0, 0
    of a UTM zone is no place to name).
    """
    if not have_pyproj():
        raise ValueError(f"crs={crs!r} needs pyproj: pip install 'auvgp-env[geo]' (or give lon/lat or local metres)")
    pyproj = _pyproj()
    try:
        c = pyproj.CRS.from_user_input(crs)
    except pyproj.exceptions.CRSError as e:
        raise ValueError(f"crs={crs!r} is not a CRS pyproj knows ({e}); give e.g. 'EPSG:32633'") from None
    if c.is_geographic:
        raise ValueError(f"crs={crs!r} is geographic (degrees): pass lon/lat as such (--lonlat), "
                         "--crs is for projected input in metres")
    if not c.is_projected:
        raise ValueError(f"crs={crs!r} is not a projected CRS: give a projected one such as 'EPSG:32633'")
    units = {(a.unit_name or "").lower() for a in c.axis_info[:2]}
    if not units <= {"metre", "meter", "m"}:
        raise ValueError(f"crs={crs!r} has axis units {sorted(units)}; only metres are supported "
                         "(reproject to a metric CRS first, e.g. with gdalwarp -t_srs EPSG:326xx)")
    xa = np.asarray(x, dtype=np.float64)
    ya = np.asarray(y, dtype=np.float64)
    ok = np.isfinite(xa) & np.isfinite(ya)
    xc = 0.5 * (xa[ok].min() + xa[ok].max()) if ok.any() else 0.0
    yc = 0.5 * (ya[ok].min() + ya[ok].max()) if ok.any() else 0.0
    if origin is None:
        x0, y0 = float(np.round(xc, -3)), float(np.round(yc, -3))
        named = (x0, y0)
    else:
        x0, y0 = float(origin[0]), float(origin[1])
        if not (np.isfinite(x0) and np.isfinite(y0)):
            raise ValueError(f"origin must be finite metres, got {origin!r}")
        named = (float(xc), float(yc))
    t = pyproj.Transformer.from_crs(c, "EPSG:4326", always_xy=True)
    lon0, lat0 = t.transform(*named)
    epsg = c.to_epsg()
    # "input": what the user typed (EPSG:32633); a WKT (from a file) is named by its EPSG code or name.
    typed = isinstance(crs, str) and not crs.lstrip().upper().startswith(("PROJCS", "PROJCRS"))
    label = crs if typed else (f"EPSG:{epsg}" if epsg is not None else str(c.name))
    return {"type": PROJECTED, "wkt": c.to_wkt(), "proj": None, "input": label, "name": str(c.name), "epsg": epsg,
            "origin": [x0, y0], "origin_lon_deg": float(lon0), "origin_lat_deg": float(lat0)}


def crs_kind(crs: str) -> tuple[str | None, str]:
    """``(kind, label)`` of a CRS string from a file (EPSG code or WKT): kind ``"geographic"``,
    ``"projected"`` or None (neither, or no pyproj to ask); label ``"EPSG:32633"`` or the CRS's name."""
    if not have_pyproj():
        return None, crs if len(crs) < 40 else "unknown CRS (pyproj not installed)"
    pyproj = _pyproj()
    try:
        c = pyproj.CRS.from_user_input(crs)
    except pyproj.exceptions.CRSError as e:
        raise ValueError(f"a CRS pyproj does not know ({e})") from None
    epsg = c.to_epsg()
    label = f"EPSG:{epsg}" if epsg is not None else str(c.name)
    return ("geographic" if c.is_geographic else "projected" if c.is_projected else None), label


def describe_crs(crs: dict[str, Any] | None) -> str:
    """One line naming a CRS dict's type for messages: ``"local transverse Mercator (pyproj) about 11.5000°E 58.2000°N"``."""
    if crs is None:
        return "plain metres (no CRS)"
    if not isinstance(crs, dict) or "origin_lon_deg" not in crs:
        return f"unrecognised CRS record {crs!r}"  # a message, never an error after the work is done
    lon0, lat0 = float(crs["origin_lon_deg"]), float(crs["origin_lat_deg"])
    where = f"{abs(lon0):.4f}°{'E' if lon0 >= 0 else 'W'} {abs(lat0):.4f}°{'N' if lat0 >= 0 else 'S'}"
    if crs["type"] == LOCAL_TM:
        return f"local transverse Mercator (pyproj) about {where}"
    if crs.get("type", EQUIRECT) == EQUIRECT:  # maps from before the CRS support: the fallback's origin only
        return f"local equirectangular fallback (no pyproj; see auvgp_env.sim.crs) about {where}"
    name = crs.get("input") or crs.get("name") or "projected CRS"
    label = f"{name} ({crs['name']})" if crs.get("name") and crs.get("name") != name else str(name)
    x0, y0 = crs["origin"]
    return f"projected {label}, map frame = its metres less origin ({x0:.0f}, {y0:.0f}) m; data centre {where}"


def _check(crs: dict[str, Any]) -> None:
    if not isinstance(crs, dict) or crs.get("type") not in (LOCAL_TM, PROJECTED, EQUIRECT):
        raise ValueError(f"not a CRS dict of auvgp_env.sim.crs: {crs!r}")


def _fallback_lonlat_to_map(lon: NDArray[np.float64], lat: NDArray[np.float64],
                            crs: dict[str, Any]) -> NDArray[np.float64]:
    from auvgp_env.sim.terrain_io import project_lonlat  # terrain_io imports this module: late, no cycle

    x, y = project_lonlat(lon, lat, float(crs["origin_lon_deg"]), float(crs["origin_lat_deg"]))
    return np.stack([x, y], axis=-1)


def lonlat_to_map(lon: ArrayLike, lat: ArrayLike, crs: dict[str, Any]) -> NDArray[np.float64]:
    """Lon/lat (degrees, WGS84) to the map frame of ``crs``: ``(N, 2)`` metres."""
    _check(crs)
    lo = np.asarray(lon, dtype=np.float64).ravel()
    la = np.asarray(lat, dtype=np.float64).ravel()
    if crs["type"] == EQUIRECT:
        return _fallback_lonlat_to_map(lo, la, crs)
    return to_map(lo, la, crs, "EPSG:4326")


def to_map(x: ArrayLike, y: ArrayLike, crs: dict[str, Any], src: str) -> NDArray[np.float64]:
    """Coordinates ``(x, y)`` in CRS ``src`` (``"EPSG:4326"`` is lon, lat) to the map frame of ``crs`` (m)."""
    _check(crs)
    if crs["type"] == EQUIRECT:
        raise ValueError(f"the map has no pyproj CRS (trained with the lon/lat fallback): points in {src!r} "
                         "cannot be put in its frame; give lon/lat (--lonlat) or map metres")
    pyproj = _pyproj()
    try:
        s = pyproj.CRS.from_user_input(src)
    except pyproj.exceptions.CRSError as e:
        raise ValueError(f"crs={src!r} is not a CRS pyproj knows ({e}); give e.g. 'EPSG:32633'") from None
    t = pyproj.Transformer.from_crs(s, pyproj.CRS.from_wkt(crs["wkt"]), always_xy=True)
    u, v = t.transform(np.asarray(x, dtype=np.float64).ravel(), np.asarray(y, dtype=np.float64).ravel())
    return np.stack([np.asarray(u) - crs["origin"][0], np.asarray(v) - crs["origin"][1]], axis=-1)


def map_to_lonlat(xy: ArrayLike, crs: dict[str, Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Map-frame metres ``(N, 2)`` of ``crs`` back to ``(lon, lat)`` degrees (WGS84, lon in [-180, 180))."""
    _check(crs)
    q = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if crs["type"] == EQUIRECT:
        lon0, lat0 = float(crs["origin_lon_deg"]), float(crs["origin_lat_deg"])
        unit = _fallback_lonlat_to_map(np.array([lon0 + 1.0, lon0]), np.array([lat0, lat0 + 1.0]), crs)
        lon = lon0 + q[:, 0] / unit[0, 0]
        lat = lat0 + q[:, 1] / unit[1, 1]
    else:
        pyproj = _pyproj()
        t = pyproj.Transformer.from_crs(pyproj.CRS.from_wkt(crs["wkt"]), "EPSG:4326", always_xy=True)
        lon, lat = t.transform(q[:, 0] + crs["origin"][0], q[:, 1] + crs["origin"][1])
        lon, lat = np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64)
    return (lon + 180.0) % 360.0 - 180.0, lat


def raster_crs(crs: dict[str, Any] | None) -> tuple[str | None, tuple[float, float]]:
    """``(wkt or None, origin)`` for writing rasters in the map frame: the CRS coordinates are map + origin."""
    if crs is None or crs.get("wkt") is None:
        return None, (0.0, 0.0)
    return str(crs["wkt"]), (float(crs["origin"][0]), float(crs["origin"][1]))
