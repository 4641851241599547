"""Terrains, maps and predictors of the environments, built once per process and cached.

Per process, terrains, maps and predictors are cached by their arguments: every environment in
a vector of environments (and every ``reset``) shares one raster grid instead of rebuilding it.
The cached objects are never mutated by an environment (predictor query counters aside).
"""

from __future__ import annotations

import hashlib
import os
import threading
from collections.abc import Sequence
from typing import Any

import numpy as np

from auvgp_env.envs.config import ORACLE_MAP, ORACLE_VARIANCE, SharedConfig
from auvgp_env.envs.default_maps import default_map_path
from auvgp_env.fileio import atomic_write, open_npz
from auvgp_env.sim.terrain import Terrain
from auvgp_env.sim.terrain_io import get_terrain
from auvgp_env.version import __version__
from maps.ground_truth import GroundTruthPredictor
from maps.predictor import MapPredictor, make_predictor
from maps.raster import RasterPredictor
from maps.svgp_map import SVGPMap

__all__ = ["get_terrain_cached", "resolve_map_path", "get_predictor", "raster_cache_dir", "raster_cache_path"]

_LOCK = threading.Lock()
_TERRAINS: dict[tuple[str, int], Terrain] = {}
_MAPS: dict[str, SVGPMap] = {}
_PREDICTORS: dict[tuple[Any, ...], MapPredictor] = {}
# The one predictor whose build is worth an on-disk cache (seconds per grid, see _cached_raster).
_RASTER = "raster"
# Bump when the cached arrays change meaning; old entries are then ignored and rebuilt.
_CACHE_FORMAT = 1


def get_terrain_cached(name_or_path: str, seed: int = 0) -> Terrain:
    """The ``Terrain`` for a name or path (``terrain_io.get_terrain``), built once per process."""
    key = (os.fspath(name_or_path), int(seed))
    with _LOCK:
        t = _TERRAINS.get(key)
    if t is None:
        t = get_terrain(key[0], seed=key[1])
        with _LOCK:
            t = _TERRAINS.setdefault(key, t)
    return t


def resolve_map_path(cfg: SharedConfig) -> str:
    """The map file a config refers to (bundled default when ``map_path`` is None)."""
    if cfg.map_path is not None:
        return cfg.map_path
    p = default_map_path(cfg.map_kind)
    if not p.is_file():
        raise FileNotFoundError(
            f"bundled default {cfg.map_kind.upper()} map {p} is missing; regenerate it with "
            "`auvgp default-maps`, or pass map_path=<your map file> (or map_path='oracle')"
        )
    return str(p)


def get_predictor(cfg: SharedConfig, terrain: Terrain) -> tuple[MapPredictor, tuple[float, float, float, float]]:
    """The map predictor of a config and the map extent ``(xmin, xmax, ymin, ymax)`` (m), cached.

    ``cfg.predictor`` names it (``maps.predictor.make_predictor``); a raster grid is also cached
    on disk (:func:`raster_cache_dir`, a verified ``.npz``, never a pickle). The oracle map is the terrain itself.
    """
    if cfg.map_path == ORACLE_MAP:
        key: tuple[Any, ...] = ("oracle", os.fspath(cfg.terrain), int(cfg.terrain_seed))
        with _LOCK:
            cached = _PREDICTORS.get(key)
        if cached is None:
            oracle = GroundTruthPredictor(terrain, variance=ORACLE_VARIANCE)
            with _LOCK:
                cached = _PREDICTORS.setdefault(key, oracle)
        return cached, _extent(terrain.extent)
    path = os.path.abspath(resolve_map_path(cfg))
    if not os.path.isfile(path):
        raise FileNotFoundError(f"map file not found: {path} (map_path must be an SVGPMap file, None or 'oracle')")
    key = (path, os.path.getmtime(path), cfg.predictor, cfg.raster_resolution_m if cfg.predictor == _RASTER else 0.0)
    with _LOCK:
        p = _PREDICTORS.get(key)
    if p is None:
        with _LOCK:
            svgp = _MAPS.get(path)
        if svgp is None:
            svgp = SVGPMap.load(path)
            with _LOCK:
                svgp = _MAPS.setdefault(path, svgp)
        if cfg.predictor == _RASTER:
            p = _cached_raster(path, svgp, cfg.raster_resolution_m)
            if isinstance(p, RasterPredictor) and p.covariance_source is None:
                p.attach_covariance(svgp)  # read back from the cache: the correlated likelihood needs the SVGP
        else:
            p = make_predictor(cfg.predictor, svgp, resolution_m=cfg.raster_resolution_m)
        with _LOCK:
            p = _PREDICTORS.setdefault(key, p)
    return p, _extent(p.extent)


def _extent(e: Sequence[float]) -> tuple[float, float, float, float]:
    """``(xmin, xmax, ymin, ymax)`` as plain floats (m)."""
    return (float(e[0]), float(e[1]), float(e[2]), float(e[3]))


def raster_cache_dir() -> str:
    """Directory of the on-disk raster cache: ``$AUVGP_CACHE_DIR``, else ``$XDG_CACHE_HOME/auvgp_env``
    (``~/.cache/auvgp_env``)."""
    d = os.environ.get("AUVGP_CACHE_DIR")
    if d:
        return d
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "auvgp_env")


def raster_cache_path(map_path: str, resolution_m: float) -> tuple[str, str]:
    """``(cache file, map SHA-256 hex)`` of the raster of ``map_path`` at ``resolution_m`` (m).

    The name carries the map file's content hash, the resolution, the package version and the
    cache format, so an edited map, another resolution or an upgrade never reads a stale grid.
    """
    h = hashlib.sha256()
    with open(map_path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    digest = h.hexdigest()
    name = f"raster-{digest[:32]}-{resolution_m:.6g}m-v{__version__}-c{_CACHE_FORMAT}.npz"
    return os.path.join(raster_cache_dir(), name), digest


def _read_cached_raster(cpath: str, digest: str, resolution_m: float, extent: Sequence[float]) -> RasterPredictor | None:
    """The cached raster at ``cpath`` if it is intact and belongs to this map, else None.

    Read as an ``.npz`` with ``allow_pickle=False`` (never unpickled: the cache folder may be
    writable by others) and verified: cache format, the map's full SHA-256, the resolution, the
    map extent, then shapes, spacing and finite values (``RasterPredictor.from_arrays``).
    """
    try:
        with open_npz(cpath, what="raster cache") as z:
            arrays = {k: z[k] for k in z.files}
        ok = (int(arrays.pop("cache_format", -1)) == _CACHE_FORMAT
              and str(arrays.pop("map_sha256", "")) == digest
              and float(arrays["resolution_m"]) == resolution_m
              and np.array_equal(np.asarray(arrays["extent"], dtype=np.float64), np.asarray(extent, dtype=np.float64)))
        return RasterPredictor.from_arrays(arrays) if ok else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _cached_raster(path: str, svgp: SVGPMap, resolution_m: float) -> MapPredictor:
    """``make_predictor("raster", svgp, resolution_m=...)``, memoised on disk by the map file's SHA-256.

    Building the grid costs seconds (every node needs the full SVGP predictive variance), once
    per process otherwise: every worker of a vector env would pay it. The cache holds the grid
    as a verified ``.npz`` (:func:`_read_cached_raster`); an unreadable, foreign or stale entry is
    rebuilt and replaced (atomically), and an unwritable cache directory only costs the rebuild.
    """
    cpath, digest = raster_cache_path(path, resolution_m)
    cached = _read_cached_raster(cpath, digest, resolution_m, svgp.extent)
    if cached is not None:
        return cached
    r = make_predictor(_RASTER, svgp, resolution_m=resolution_m)
    if isinstance(r, RasterPredictor):
        members: dict[str, Any] = {**r.to_arrays(), "cache_format": np.array(_CACHE_FORMAT),
                                   "map_sha256": np.array(digest)}
        try:
            os.makedirs(os.path.dirname(cpath), exist_ok=True)
            atomic_write(cpath, lambda f: np.savez(f, **members), force=True, what="raster cache")
        except (OSError, ValueError):
            pass
    return r
