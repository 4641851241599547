"""Terrains, maps and predictors of the environments, built once per process and cached.

Per process, terrains, maps and predictors are cached by their arguments: every environment in
a vector of environments (and every ``reset``) shares one raster grid instead of rebuilding it.
The cached objects are never mutated by an environment (predictor query counters aside).
"""

from __future__ import annotations

import hashlib
import os
import pickle
import threading
from collections.abc import Sequence
from typing import Any

from auvgp_env.envs.config import ORACLE_MAP, ORACLE_VARIANCE, SharedConfig
from auvgp_env.envs.default_maps import default_map_path
from auvgp_env.sim.terrain import Terrain
from auvgp_env.sim.terrain_io import get_terrain
from auvgp_env.version import __version__
from maps.ground_truth import GroundTruthPredictor
from maps.predictor import MapPredictor, make_predictor
from maps.raster import RasterPredictor
from maps.svgp_map import SVGPMap

__all__ = ["get_terrain_cached", "resolve_map_path", "get_predictor", "raster_cache_dir"]

_LOCK = threading.Lock()
_TERRAINS: dict[tuple[str, int], Terrain] = {}
_MAPS: dict[str, SVGPMap] = {}
_PREDICTORS: dict[tuple[Any, ...], MapPredictor] = {}
# The one predictor whose build is worth an on-disk cache (seconds per grid, see _cached_raster).
_RASTER = "raster"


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
    on disk (:func:`raster_cache_dir`). The oracle map is the terrain itself.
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


def _cached_raster(path: str, svgp: SVGPMap, resolution_m: float) -> MapPredictor:
    """``make_predictor("raster", svgp, resolution_m=...)``, memoised on disk by the map file's SHA-256.

    Building the grid costs seconds (every node needs the full SVGP predictive variance), once
    per process otherwise: every worker of a vector env would pay it. The cache holds a pickle of
    the predictor written by this package; an unreadable or stale entry is rebuilt, and an
    unwritable cache directory only costs the rebuild.
    """
    with open(path, "rb") as f:
        digest = hashlib.sha256(f.read()).hexdigest()[:32]
    name = f"raster-{digest}-{resolution_m:.6g}m-v{__version__}.pkl"
    cpath = os.path.join(raster_cache_dir(), name)
    try:
        with open(cpath, "rb") as f:
            r = pickle.load(f)
        if isinstance(r, RasterPredictor) and r.resolution_m == resolution_m:
            r.reset_counters()
            return r
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError, TypeError, ValueError):
        pass
    r = make_predictor(_RASTER, svgp, resolution_m=resolution_m)
    try:
        os.makedirs(os.path.dirname(cpath), exist_ok=True)
        tmp = f"{cpath}.tmp{os.getpid()}"
        with open(tmp, "wb") as f:
            pickle.dump(r, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, cpath)
    except OSError:
        pass
    return r
