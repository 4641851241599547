"""How well a prior map is registered to the true seabed; ``auvgp map-registration``.

A filter that locks onto a map sits where the map puts the seabed, so a map shifted by d metres
bounds every agent's error near d. The registration error of a map is the rigid horizontal shift
that best aligns the true seabed with the map's mean (``maps.displacement.map_displacement``:
lattice search then a polish, on a grid over the area the map was trained on), and the residual
RMS of map − shifted truth after it (the map's own error once registered). Beside it, the map's
calibration on held-out survey lines (the 1σ / 2σ coverage of ``calibrate_map``'s two-fold
cross-validation, stored in the map file).

The *trained area* is where the map has data: grid points within ``FOOTPRINT_RADIUS_M`` of a
training sounding, as the map's navigation placed it (the split maps' survey is simulated again
from its recipe, a second's work). Over the untrained centre the mean extrapolates the ring and
would bias the fit; the map's variance does not mark that area (its latent variance there is only
0.2–0.4 of the prior's on the bundled maps), so the footprint does.

``auvgp map-registration --splits test --platforms auv vessel auv_usbl --out DIR`` tabulates the
split maps (``auvgp_env.experiments.split_maps``, built on first use) of every seabed of the
splits for each survey platform: ``registration.csv``, ``registration.md``, ``registration.json``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from auvgp_env.envs.assets import get_terrain_cached
from auvgp_env.envs.default_maps import DefaultMapsConfig, recipe_survey
from auvgp_env.experiments.report import markdown_table
from auvgp_env.experiments.split_maps import ensure_split_maps
from auvgp_env.experiments.splits import SPLITS, split_terrains
from auvgp_env.fileio import ensure_output_dir, write_text
from auvgp_env.sim.navigation import PLATFORMS
from auvgp_env.sim.terrain import Terrain
from maps.displacement import map_displacement
from maps.metrics import grid_points
from maps.predictor import MapPredictor
from maps.svgp_map import SVGPMap

__all__ = ["FOOTPRINT_RADIUS_M", "Registration", "footprint_mask", "map_registration",
           "registration_table", "add_cli_arguments", "cli_main"]

FOOTPRINT_RADIUS_M = 10.0
# Measured on the split maps: the AUV's survey drifts by up to ~55 m; 60 m covers it with margin.
DEFAULT_SEARCH_M = 60.0


@dataclass(frozen=True)
class Registration:
    """One map's registration error (m, map frame) and held-out calibration.

    ``shift`` is where the map puts a seabed feature relative to the truth (``map(p) ≈ truth(p −
    shift)``); ``rms_before`` / ``rms_after`` the RMS of map − truth without and with it over
    ``n_points`` grid points of the trained area; ``heldout_1sigma`` / ``heldout_2sigma`` the
    fraction of held-out soundings within the map's calibrated 1σ / 2σ (NaN for a map without
    held-out lines). ``at_search_bound``: a shift component within one lattice step of the search
    bound, so the fit did not find a minimum inside the box: on a periodic seabed (sand waves) a
    shift by a wavelength along the crests fits about as well, and the shift is not identified.
    """

    terrain: str
    terrain_seed: int
    platform: str
    kind: str
    shift_x: float
    shift_y: float
    shift_m: float
    rms_before: float
    rms_after: float
    n_points: int
    heldout_1sigma: float
    heldout_2sigma: float
    at_search_bound: bool = False


def footprint_mask(points_xy: np.ndarray, extent: Sequence[float], shape: tuple[int, int],
                   radius_m: float = FOOTPRINT_RADIUS_M) -> np.ndarray:
    """``(ny, nx)`` bool: grid points (``maps.metrics.grid_points``) within ``radius_m`` (m) of one of
    ``points_xy`` ``(N, 2)`` (map frame, m)."""
    xy = grid_points(extent, shape).reshape(-1, 2)
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] == 0:
        return np.zeros(shape, dtype=bool)
    d, _ = cKDTree(pts).query(xy, k=1, distance_upper_bound=float(radius_m))
    return np.isfinite(d).reshape(shape)


def map_registration(predictor: MapPredictor, truth: Terrain, extent: Sequence[float],
                     mask: np.ndarray | None = None, search_m: float = DEFAULT_SEARCH_M, step_m: float = 1.0,
                     shape: tuple[int, int] = (80, 80)) -> dict[str, float]:
    """Best-fit shift of ``truth`` to the map's mean over ``mask`` (None: every grid point):
    ``{"shift_x", "shift_y", "shift_m", "rms_before", "rms_after", "n_points"}`` (m) and
    ``"at_search_bound"`` (see :class:`Registration`)."""
    if mask is not None and not np.asarray(mask).any():
        raise ValueError("the registration mask selects no grid point: the map has no trained area on this grid "
                         "(pass mask=None to use every point)")
    r = map_displacement(predictor, truth, extent, search_m=search_m, step_m=step_m, shape=shape, mask=mask)
    dx, dy = (float(v) for v in r.shift)
    bound = max(abs(dx), abs(dy)) >= float(search_m) - float(step_m)
    return {"shift_x": dx, "shift_y": dy, "shift_m": float(np.hypot(dx, dy)), "rms_before": float(r.rms_before),
            "rms_after": float(r.rms_after), "n_points": int(r.n_points), "at_search_bound": bool(bound)}


def _training_soundings(m: SVGPMap, truth: Terrain) -> np.ndarray:
    """x, y of a split map's training soundings as its navigation placed them: the survey of the
    recipe the map records (``metadata["default_map"]``), simulated again."""
    cfg = DefaultMapsConfig(**m.metadata["default_map"]["default_maps_config"])
    return recipe_survey(cfg, truth).point_cloud("dr", subset="train")[:, :2]


def _heldout(m: SVGPMap) -> tuple[float, float]:
    cv = (m.metadata.get("calibration") or {}).get("report", {}).get("cross_validated")
    if not cv:
        return float("nan"), float("nan")
    return float(cv["within_1sigma"]), float(cv["within_2sigma"])


def registration_of_split_maps(terrain: str, terrain_seed: int, platform: str, kinds: Sequence[str] = ("di", "ui"),
                               search_m: float = DEFAULT_SEARCH_M) -> list[Registration]:
    """The registration of a seabed's split maps of each of ``kinds`` (built on first use); both kinds
    come from one survey, so its footprint is simulated once."""
    paths = ensure_split_maps(terrain, terrain_seed, platform=platform)
    truth = get_terrain_cached(terrain, terrain_seed)
    shape = (80, 80)
    out, mask = [], None
    for kind in kinds:
        m = SVGPMap.load(paths[kind])
        if mask is None:
            mask = footprint_mask(_training_soundings(m, truth), m.extent, shape)
        r = map_registration(m.compiled(), truth, m.extent, mask, search_m=search_m, shape=shape)
        h1, h2 = _heldout(m)
        out.append(Registration(terrain=terrain, terrain_seed=int(terrain_seed), platform=platform, kind=kind,
                                heldout_1sigma=h1, heldout_2sigma=h2, **r))  # type: ignore[arg-type]
    return out


def registration_table(splits: Sequence[str], platforms: Sequence[str], kinds: Sequence[str] = ("di", "ui"),
                       search_m: float = DEFAULT_SEARCH_M, progress: bool = True) -> list[Registration]:
    """:func:`registration_of_split_maps` for every seabed of ``splits``, platform and map kind."""
    for p in platforms:
        if p not in PLATFORMS:
            raise ValueError(f"unknown survey platform {p!r}; valid: {', '.join(PLATFORMS)}")
    seabeds = list(dict.fromkeys(t for s in splits for t in split_terrains(s, "terrain-ui")))
    rows = []
    for p in platforms:
        for terrain, seed in seabeds:
            t0 = time.perf_counter()
            rows.extend(registration_of_split_maps(terrain, seed, p, kinds, search_m))
            if progress:
                r = rows[-1]
                print(f"[map-registration] {p} {terrain} {seed}: ui shift {r.shift_m:.1f} m, residual "
                      f"{r.rms_after:.2f} m ({time.perf_counter() - t0:.0f} s)", flush=True)
    return rows


_COLUMNS = ("platform", "kind", "n seabeds", "shift median (m)", "shift max (m)", "within 3 m",
            "at the search bound", "residual RMS median (m)", "held-out 1σ", "held-out 2σ")


def summary_rows(rows: Sequence[Registration]) -> list[list[Any]]:
    """Per (platform, kind): seabeds, median and max shift over the maps whose shift was found inside
    the search box, how many are within 3 m, how many hit the bound, the median residual RMS and the
    mean held-out coverage."""
    out = []
    for key in dict.fromkeys((r.platform, r.kind) for r in rows):
        g = [r for r in rows if (r.platform, r.kind) == key]
        s = np.array([r.shift_m for r in g if not r.at_search_bound])
        n_bound = sum(r.at_search_bound for r in g)
        med, mx = (float(np.median(s)), float(s.max())) if s.size else (float("nan"), float("nan"))
        out.append([key[0], key[1], len(g), med, mx, f"{int((s <= 3.0).sum())} of {len(g)}", n_bound,
                    float(np.median([r.rms_after for r in g])), float(np.nanmean([r.heldout_1sigma for r in g])),
                    float(np.nanmean([r.heldout_2sigma for r in g]))])
    return out


def _csv(rows: Sequence[Registration]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    names = list(Registration.__dataclass_fields__)
    w.writerow(names)
    for r in rows:
        w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in asdict(r).values()])
    return buf.getvalue()


def write_registration(out: Path, rows: Sequence[Registration], command: str) -> dict[str, Path]:
    """``registration.csv`` (per map), ``registration.md`` (per platform and kind) and ``registration.json``."""
    md = (f"# Registration of the split maps\n\n`{command}`\n\n"
          + markdown_table(list(_COLUMNS), summary_rows(rows), digits=3) + "\n\nPer map: `registration.csv`.\n")
    doc = {"command": command, "footprint_radius_m": FOOTPRINT_RADIUS_M,
           "maps": [asdict(r) for r in rows], "summary": [dict(zip(_COLUMNS, s)) for s in summary_rows(rows)]}
    return {"csv": write_text(out / "registration.csv", _csv(rows), force=True),
            "md": write_text(out / "registration.md", md, force=True),
            "json": write_text(out / "registration.json", json.dumps(doc, indent=1, allow_nan=True) + "\n",
                               force=True)}


def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``auvgp map-registration``."""
    parser.add_argument("--splits", nargs="+", choices=SPLITS, default=["test"], help="the splits whose seabeds")
    parser.add_argument("--platforms", nargs="+", choices=PLATFORMS, default=list(PLATFORMS),
                        help="survey platforms (auvgp_env.sim.navigation)")
    parser.add_argument("--kinds", nargs="+", choices=("di", "ui"), default=["di", "ui"], help="map kinds")
    parser.add_argument("--search-m", type=float, default=DEFAULT_SEARCH_M, help="half-width of the shift search (m)")
    parser.add_argument("--out", required=True, help="output folder (created if missing)")


def cli_main(args: argparse.Namespace) -> int:
    """Run ``auvgp map-registration``."""
    out = ensure_output_dir(args.out)
    rows = registration_table(args.splits, args.platforms, args.kinds, args.search_m)
    cmd = (f"auvgp map-registration --splits {' '.join(args.splits)} --platforms {' '.join(args.platforms)} "
           f"--kinds {' '.join(args.kinds)} --search-m {args.search_m:g}")
    paths = write_registration(out, rows, cmd)
    print(markdown_table(list(_COLUMNS), summary_rows(rows), digits=3))
    print(f"wrote {paths['md']}")
    return 0
