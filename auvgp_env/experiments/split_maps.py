"""Per-terrain DI and UI maps of the RL splits' seabeds; ``auvgp split-maps``.

The split map settings ``"terrain-ui"`` and ``"terrain-di"`` (``auvgp_env.experiments.splits``)
fly every episode of a split over its own seabed (the terrain families and seeds of the
``"oracle"`` setting) on a map *learned* from a simulated survey of that seabed, as a user's
vehicle would, instead of on the true seabed. Each seabed's two maps are made by the bundled
maps' recipe (``auvgp_env.envs.default_maps.build_default_maps``: survey, uncertainty
propagation, DI and UI SVGP training, calibration on held-out lines) once, on first use, and
kept in the on-disk cache (``$AUVGP_CACHE_DIR``, else ``~/.cache/auvgp_env``) under a folder named
by the seabed, the recipe's hash and the package version, so a changed recipe or an upgrade never
reads a stale map. The same recipe gives the same files, so processes that build the same seabed at
once only repeat work (every file goes through the atomic writer). ``auvgp split-maps`` builds a
split's maps ahead of time in a process pool: about 85 s per seabed on one core.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, replace
from pathlib import Path

from auvgp_env.envs.assets import raster_cache_dir
from auvgp_env.envs.default_maps import DefaultMapsConfig, build_default_maps
from auvgp_env.sim.navigation import PLATFORMS, SurveyPlatform
from auvgp_env.version import __version__

__all__ = [
    "SPLIT_MAP_SETTINGS",
    "SPLIT_MAPS_CONFIG",
    "split_map_path",
    "ensure_split_maps",
    "build_split_maps",
    "add_cli_arguments",
    "cli_main",
]

# Survey platform -> the part of its survey the maps train on: the AUV's own drifting survey keeps
# the paper's (and the bundled maps') outer loops; a registered prior map (a surface vessel with
# GNSS, an AUV tied to USBL fixes) covers the whole surveyed square, centre included.
PLATFORM_TRAIN_ON = {"auv": "outer", "vessel": "all", "auv_usbl": "all"}
# Split map setting -> (map kind, survey platform).
SPLIT_MAP_SETTINGS: dict[str, tuple[str, str]] = {
    "terrain-ui": ("ui", "auv"), "terrain-di": ("di", "auv"),
    "vessel-ui": ("ui", "vessel"), "vessel-di": ("di", "vessel"),
    "usbl-ui": ("ui", "auv_usbl"), "usbl-di": ("di", "auv_usbl"),
}
# The recipe: the bundled maps' (``terrain_seed`` is set per seabed, ``platform`` and ``train_on`` per setting).
SPLIT_MAPS_CONFIG = DefaultMapsConfig()
# Part of every cache folder's hash: raise it when a change of the code that makes the maps changes what
# it makes within a package version (2: the USBL AUV's gyrocompass heading; 3: its measured depth and attitude).
RECIPE_REVISION = 3


def _folder(terrain: str, terrain_seed: int, config: DefaultMapsConfig) -> Path:
    recipe = {k: v for k, v in asdict(config).items() if k != "terrain_seed"}
    # The platform's navigation settings make the map too (a USBL fix interval, a GNSS error): a change
    # of their defaults is another recipe, never a stale cached map.
    recipe["navigation"] = SurveyPlatform(config.platform).to_dict()
    if config.platform == "auv_usbl":  # the only maps the revision changed: the others keep their folders
        recipe["revision"] = RECIPE_REVISION
    digest = hashlib.sha256(json.dumps(recipe, sort_keys=True).encode()).hexdigest()[:16]
    return Path(raster_cache_dir()) / "split-maps" / f"{terrain}-{int(terrain_seed)}-{digest}-v{__version__}"


def _config(config: DefaultMapsConfig | None, platform: str | None) -> DefaultMapsConfig:
    cfg = SPLIT_MAPS_CONFIG if config is None else config
    if platform is None or platform == cfg.platform:
        return cfg
    return replace(cfg, platform=platform, train_on=PLATFORM_TRAIN_ON[platform])


def split_map_path(terrain: str, terrain_seed: int, kind: str, config: DefaultMapsConfig | None = None,
                   platform: str | None = None) -> Path:
    """Where the ``kind`` (``"di"`` or ``"ui"``) map of seabed (``terrain``, ``terrain_seed``) is
    cached by ``config`` (None: :data:`SPLIT_MAPS_CONFIG`) surveyed by ``platform`` (None: the
    config's); the file may not exist yet (:func:`ensure_split_maps` makes it)."""
    if kind not in ("di", "ui"):
        raise ValueError(f"map kind must be 'di' or 'ui', got {kind!r}")
    return _folder(terrain, terrain_seed, _config(config, platform)) / f"default_{kind}.map"


def ensure_split_maps(terrain: str, terrain_seed: int, config: DefaultMapsConfig | None = None,
                      progress: bool = False, platform: str | None = None) -> dict[str, Path]:
    """Both maps of seabed (``terrain``, ``terrain_seed``) surveyed by ``platform`` (None: the
    config's), built now if either is missing (one survey serves both) → ``{"di": path, "ui": path}``."""
    cfg = _config(config, platform)
    paths = _paths(terrain, terrain_seed, cfg)
    if _built(paths):
        return paths
    built = build_default_maps(paths["di"].parent, replace(cfg, terrain_seed=int(terrain_seed)), progress=progress,
                               terrain=terrain)
    return {k: Path(v) for k, v in built.items()}


def _paths(terrain: str, terrain_seed: int, cfg: DefaultMapsConfig) -> dict[str, Path]:
    return {k: split_map_path(terrain, terrain_seed, k, cfg) for k in ("di", "ui")}


def _built(paths: dict[str, Path]) -> bool:
    return all(p.is_file() for p in paths.values())


def _build_one(job: tuple[str, int, DefaultMapsConfig]) -> tuple[str, int, float]:
    # build_default_maps trains with one torch thread itself, so a worker needs no set-up.
    t0 = time.perf_counter()
    ensure_split_maps(job[0], job[1], job[2])
    return job[0], job[1], time.perf_counter() - t0


def build_split_maps(splits: Sequence[str] = ("train", "validation", "test"), workers: int = 1,
                     config: DefaultMapsConfig | None = None, progress: bool = True,
                     platforms: Sequence[str] | None = None) -> list[tuple[str, int]]:
    """Build the maps of every seabed of ``splits`` (``"oracle"``'s terrains) that are not cached,
    for every survey platform of ``platforms`` (None: the config's), with ``workers`` processes
    (spawned) → the seabeds, in split order."""
    from auvgp_env.experiments.splits import split_terrains  # splits imports this module

    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    cfgs = [_config(config, p) for p in (platforms if platforms is not None else [None])]
    seabeds = [t for s in splits for t in split_terrains(s, "terrain-ui")]
    todo = [(t, int(s), c) for c in cfgs for t, s in dict.fromkeys(seabeds) if not _built(_paths(t, s, c))]
    if progress:
        print(f"[split-maps] {len(seabeds)} seabeds, {len(todo)} to build with {workers} worker(s)", flush=True)
    def report(done: tuple[str, int, float]) -> None:
        if progress:
            t, s, sec = done
            print(f"[split-maps] built {t} seed {s} in {sec:.0f} s", flush=True)

    if workers == 1 or len(todo) <= 1:
        for j in todo:
            report(_build_one(j))
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            for done in pool.map(_build_one, todo):
                report(done)
    return seabeds


def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``auvgp split-maps``."""
    parser.add_argument("--splits", nargs="+", choices=("train", "validation", "test"),
                        default=["train", "validation", "test"], help="the splits whose seabeds get maps")
    parser.add_argument("--workers", type=int, default=1, help="processes (one torch thread each)")
    parser.add_argument("--platforms", nargs="+", choices=PLATFORMS, default=["auv"],
                        help="survey platforms whose maps to build: auv (the AUV's own dead-reckoned survey: "
                             "--maps terrain-ui/di), vessel (surface vessel with GNSS: vessel-ui/di), auv_usbl "
                             "(AUV tied to USBL fixes: usbl-ui/di)")


def cli_main(args: argparse.Namespace) -> int:
    """Run ``auvgp split-maps``: build and cache the per-terrain maps of the splits."""
    t0 = time.perf_counter()
    seabeds = build_split_maps(tuple(args.splits), workers=args.workers, platforms=tuple(args.platforms))
    print(f"{len(seabeds)} seabeds' DI and UI maps cached under {Path(raster_cache_dir()) / 'split-maps'} "
          f"({time.perf_counter() - t0:.0f} s)")
    return 0
