"""The figures of the paper's tables: Table I's map panels (Fig. 3 and 4) of one survey, and
Table II's trajectory figure (Fig. 6) of its first run.

They compose the drawing functions of the layers below (``maps.figures``, ``agents.figures``)
with the experiments' own data types; headless matplotlib (Agg), map frame (x east, y north, m).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.figures import figure_trajectory
from auvgp_env.experiments.survey import SurveyData
from maps.figures import figure_maps, figure_variances, save_figure
from maps.metrics import evaluate_on_grid
from maps.svgp_map import SVGPMap

__all__ = ["table1_figures", "trajectory_figure_from_runs"]


def table1_figures(data: SurveyData, grids: dict[str, NDArray[np.float64]], out_dir: str | Path, tag: str = "") -> list[Path]:
    """Write the Table I figures of one survey: ``maps_<tag>.png`` (Fig. 3) and ``variance_<tag>.png`` (Fig. 4).

    Args:
        data: the survey (its GT cloud, the DR cloud of its training part, extents).
        grids: the ``grids`` of ``auvgp_env.experiments.table1.evaluate_pair`` (``mean_ui``, ``var_di``, ``var_ui``, ``error_ui``:
            the matched consistency-error map vs the full GT cloud).
        out_dir: folder of the figures.
        tag: file-name suffix (e.g. ``yaw0.001_seed0``).
    """
    out = Path(out_dir)
    suffix = f"_{tag}" if tag else ""
    gt = data.ui.gt_points
    if gt is None:
        raise ValueError("the survey's UI dataset carries no ground-truth cloud (gt_points); Table I figures need it")
    dr = data.ui.dr_points[data.train]
    f1 = figure_maps(gt, dr, grids["mean_ui"], grids["error_ui"], data.extent, title=tag.replace("_", ", "))
    f2 = figure_variances(grids["var_di"], grids["var_ui"], data.extent, data.centre_extent, title=tag.replace("_", ", "))
    return [save_figure(f1, out / f"maps{suffix}.png"), save_figure(f2, out / f"variance{suffix}.png")]


def trajectory_figure_from_runs(runs: Sequence[Mapping[str, Any]], maps: dict[int, tuple[SVGPMap, SVGPMap]], path: str | Path,
                                grid: int = 200) -> Path:
    """Write the figure of the first map seed and filter seed of Table II's ``runs`` (``Table2Result.runs``).

    ``maps`` maps seed → ``(di_map, ui_map)`` (``SVGPMap``); the map means are evaluated on a
    ``grid × grid`` window around the trajectories with the exact compiled predictor.
    """
    first = next(x for x in runs if x["method"] == "DI SVGP-PF")
    ms, r = first["map_seed"], first["pf_seed"]
    pick = {x["method"]: x["_res"] for x in runs if x["map_seed"] == ms and x["pf_seed"] == r and x.get("_res") is not None}
    dr, di, ui = pick["DR"], pick["DI SVGP-PF"], pick["UI SVGP-PF"]
    allxy = np.concatenate([dr.poses_gt[:, :2], dr.estimates[:, :2], di.estimates[:, :2], ui.estimates[:, :2]])
    lo, hi = allxy.min(axis=0) - 60.0, allxy.max(axis=0) + 60.0
    ext = (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))
    panels = []
    for kind, res, m in (("DI", di, maps[ms][0]), ("UI", ui, maps[ms][1])):
        _, mean, _ = evaluate_on_grid(m.compiled(), ext, (grid, grid))
        panels.append({"map_mean": mean, "extent": ext, "pf_xy": res.estimates[:, :2],
                       "final_cov": res.final_covariance[:2, :2],
                       "title": f"{kind} SVGP-PF: RMSE_xyz {res.rmse_xyz:.2f} m (DR {dr.rmse_xyz:.2f} m)"})
    fig = figure_trajectory(panels, dr.poses_gt[:, :2], dr.estimates[:, :2],
                            title=f"map seed {ms}, filter seed {r}")
    return save_figure(fig, path)
