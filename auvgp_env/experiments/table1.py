"""The paper's Table I: SVGP map reconstruction and prediction with deterministic (DI) vs uncertain (UI) inputs.

Protocol (paper Sec. V-C and VI-A), per DR yaw-noise level and seed:

1. simulate the survey of the paper over one fixed terrain (the seed changes the DR corruption
   and the sonar noise, never the seabed: one "real" survey corrupted several times);
2. propagate the DR and sonar uncertainty to every beam (``auvgp_env.uncertainty.propagate``);
3. train a DI map on the DR point cloud of the training (outer-loop) beams and a UI map on the
   same beams with their horizontal covariance Σ_xy (same training seed, so the two runs see the
   same minibatch sequence);
4. evaluate with the gridded consistency error of ``maps.metrics.consistency_error`` (Roman &
   Singh 2006) between the ground-truth (GT) point cloud and the posterior mean. Main columns:
   the posterior mean sampled at the horizontal positions of the GT soundings themselves
   (``maps.metrics.matched_consistency_error``: no sampling floor, the true seabed scores ~0).
   The paper's literal form, the posterior mean sampled on a 100 × 100 grid over the survey
   area (``maps.metrics.posterior_point_cloud``), is kept in the supplementary columns
   (``*_grid_*``): against the dense GT cloud its nearest-neighbour distances carry the 10 m
   grid spacing, so the true seabed itself scores ~4 m there.

Columns (see docs/results.md for the full definitions):

- Reconstruction RMSE: consistency error vs the GT point cloud of the *training* beams, for the
  DR point cloud itself (the baseline the paper says no map can beat) and the DI/UI posteriors.
- Prediction RMSE: the paper's definition, consistency error vs the *full* GT point cloud minus
  the reconstruction error. The direct error vs the GT point cloud of the unseen centre is
  reported alongside (``centre_*``), as is the RMSE of the posterior mean against the true
  seabed on the grid cells of each area (``gt_*``), which only a simulation can give, and the
  score of the true seabed itself used as the map (``truth_*``: the metric's floor).
- Learning steps until the ExpMA stopping criterion (or the step cap).
- Tr(K_ss): ``maps.metrics.trace_kss`` (prior kernel trace over the inducing points, m²).

``auvgp table1`` runs it from the command line and writes table1.md, table1.csv, table1.json,
the trained maps (reused by ``auvgp table2``) and the figures.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from maps.metrics import (
    consistency_error,
    evaluate_on_grid,
    mean_ci95,
    posterior_point_cloud_at,
    rmse,
    trace_kss,
)

__all__ = [
    "SurveyOptions",
    "SurveyData",
    "Table1Result",
    "TABLE1_COLUMNS",
    "build_terrain",
    "simulate_survey_data",
    "train_pair",
    "evaluate_pair",
    "map_filename",
    "redraw_figures",
    "table1",
    "add_cli_arguments",
    "cli_main",
]


# ---------------------------------------------------------------------------------------------- options
@dataclass(frozen=True)
class SurveyOptions:
    """Terrain and survey settings of the experiment (m, m/s, deg, Hz).

    Attributes:
        terrain: terrain generator name (``auvgp_env.sim.terrain_gen``; ``"default"`` is the embedded
            default seabed) or a grid file path (``auvgp_env.sim.terrain_io``).
        terrain_seed: seed of a procedural terrain (fixed across the seeds of the table).
        terrain_size_m: ``(sx, sy)`` size of a procedural terrain (m); None = generator default.
        terrain_resolution_m: grid spacing of a procedural terrain (m); None = generator default.
        n_beams: MBES beams per ping (the paper's Kongsberg EM2040 has 400+; reduced for speed).
        swath_deg: full MBES opening angle (deg).
        ping_rate_hz: pings per second (sets the simulation time step).
        speed: vehicle speed (m/s).
        altitude: survey altitude above the seabed (m).
        overlap: swath overlap between neighbouring lines (fraction).
        centre_fraction: side of the unseen centre rectangle as a fraction of the survey side.
    """

    terrain: str = "default"
    terrain_seed: int = 0
    terrain_size_m: tuple[float, float] | None = None
    terrain_resolution_m: float | None = None
    n_beams: int = 32
    swath_deg: float = 120.0
    ping_rate_hz: float = 1.0
    speed: float = 1.5
    altitude: float = 20.0
    overlap: float = 0.2
    centre_fraction: float = 0.5

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict."""
        d = asdict(self)
        if d["terrain_size_m"] is not None:
            d["terrain_size_m"] = [float(v) for v in d["terrain_size_m"]]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SurveyOptions:
        """Inverse of :meth:`to_dict` (unknown keys rejected with a ValueError)."""
        names = {f.name for f in fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise ValueError(f"unknown survey option(s) {bad}; valid: {sorted(names)}")
        d = dict(d)
        if d.get("terrain_size_m") is not None:
            d["terrain_size_m"] = tuple(float(v) for v in d["terrain_size_m"])
        return cls(**d)


def build_terrain(opts: SurveyOptions) -> Any:
    """The seabed of ``opts``: a procedural generator by name, else a grid file (``get_terrain``)."""
    from auvgp_env.sim.terrain_gen import make_terrain, terrain_names

    kw: dict[str, Any] = {}
    if opts.terrain_size_m is not None:
        kw["size_m"] = tuple(float(v) for v in opts.terrain_size_m)
    if opts.terrain_resolution_m is not None:
        kw["resolution_m"] = float(opts.terrain_resolution_m)
    if opts.terrain in terrain_names():
        return make_terrain(opts.terrain, seed=int(opts.terrain_seed), **kw)
    if kw:
        raise ValueError("terrain_size_m / terrain_resolution_m apply to procedural terrains only, "
                         f"not to the file {opts.terrain!r}")
    from auvgp_env.sim.terrain_io import get_terrain

    return get_terrain(opts.terrain)


def _sonar(opts: SurveyOptions) -> Any:
    from auvgp_env.sim.sonar import SonarConfig

    return SonarConfig(n_beams=int(opts.n_beams), swath_deg=float(opts.swath_deg), ping_rate_hz=float(opts.ping_rate_hz))


# ---------------------------------------------------------------------------------------------- data
@dataclass
class SurveyData:
    """One corrupted survey and its uncertain inputs, split into training and centre beams.

    Attributes:
        mission: the simulated :class:`auvgp_env.sim.mission.Mission`.
        ui: the :class:`auvgp_env.uncertainty.propagate.UncertainInputs` of every valid beam.
        train: ``(N,)`` bool, beams of the outer loops (training section).
        extent: ``(xmin, xmax, ymin, ymax)`` survey area (m, map frame): the evaluation grid.
        centre_extent: bounding box of the centre (validation) lawnmower's GT poses (m).
    """

    mission: Any
    ui: Any
    train: NDArray[np.bool_]
    extent: tuple[float, float, float, float]
    centre_extent: tuple[float, float, float, float]


def simulate_survey_data(terrain: Any, yaw_noise: float, seed: int, opts: SurveyOptions) -> SurveyData:
    """Simulate the survey with DR yaw-rate noise ``yaw_noise`` (rad/s) under ``seed``, propagate UIs."""
    from auvgp_env.sim.simulate import simulate_survey
    from auvgp_env.uncertainty.propagate import PropagationConfig, propagate_mission

    if not (math.isfinite(yaw_noise) and yaw_noise >= 0):
        raise ValueError(f"yaw noise must be a finite rate >= 0 (rad/s), got {yaw_noise}")
    mission = simulate_survey(
        terrain, seed=int(seed), yaw_rate_std=float(yaw_noise), speed=float(opts.speed), altitude=float(opts.altitude),
        sonar=_sonar(opts), overlap=float(opts.overlap), centre_fraction=float(opts.centre_fraction),
    )
    # The EKF's W follows the yaw-noise level (paper: "adapted proportionally"), read from the metadata.
    ui = propagate_mission(mission, PropagationConfig())
    train = mission.section[ui.ping_index] == 0
    if not train.any() or train.all():
        raise ValueError("the survey has no training or no centre beams; enlarge the terrain or lower the altitude")
    ext = tuple(float(v) for v in mission.metadata.get("survey_extent", terrain.extent))
    c = mission.poses_gt[mission.section == 1, :2]
    cext = (float(c[:, 0].min()), float(c[:, 0].max()), float(c[:, 1].min()), float(c[:, 1].max()))
    return SurveyData(mission, ui, train, ext, cext)  # type: ignore[arg-type]


def _train_one(xy: NDArray[np.float64], z: NDArray[np.float64], cov: NDArray[np.float64] | None, config: Any,
               progress: bool) -> Any:
    """``train_map`` with one documented fallback: a float32 run that fails numerically is redone in float64.

    float32 halves the CPU time but a Cholesky of K_uu can fail once inducing points crowd
    together; the map's metadata then records ``precision_fallback`` (counted in Table I rows).
    """
    from linear_operator.utils.errors import NotPSDError

    from maps.train import train_map

    try:
        return train_map(xy, z, cov, config, progress=progress)
    except (NotPSDError, FloatingPointError, ValueError) as exc:
        # train_map reports a lost K_ZZ as a ValueError naming positive definiteness.
        numeric = not isinstance(exc, ValueError) or "positive definite" in str(exc)
        if config.dtype != "float32" or not numeric:
            raise
        m = train_map(xy, z, cov, replace(config, dtype="float64"), progress=progress)
        m.metadata["precision_fallback"] = f"float32 failed ({type(exc).__name__}); retrained in float64"
        return m


def train_pair(data: SurveyData, config: Any, progress: bool = False) -> tuple[Any, Any]:
    """Train the DI and the UI map of one survey (same ``config`` and seed) → ``(di_map, ui_map)``."""
    tr = data.train
    di_pts = data.ui.dr_points[tr]
    ui_pts = data.ui.mean[tr]
    di = _train_one(di_pts[:, :2], di_pts[:, 2], None, replace(config, mode="di"), progress)
    ui = _train_one(ui_pts[:, :2], ui_pts[:, 2], data.ui.cov_xy[tr], replace(config, mode="ui"), progress)
    return di, ui


def _cells_with_points(points: NDArray[np.float64], extent: Sequence[float], shape: tuple[int, int]) -> NDArray[np.bool_]:
    x0, x1, y0, y1 = extent
    ny, nx = shape
    i = np.floor((points[:, 0] - x0) / (x1 - x0) * nx).astype(np.intp)
    j = np.floor((points[:, 1] - y0) / (y1 - y0) * ny).astype(np.intp)
    ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
    occ = np.zeros(ny * nx, dtype=bool)
    occ[j[ok] * nx + i[ok]] = True
    return occ.reshape(ny, nx)


def evaluate_pair(
    data: SurveyData, terrain: Any, di_map: Any, ui_map: Any, grid: int = 100, seed: int = 0
) -> tuple[dict[str, float], dict[str, NDArray[np.float64]]]:
    """All Table I figures of one survey → ``(row, grids)``.

    ``row`` holds the metrics (m, m², steps): ``recon_*``, ``full_*``, ``pred_*``, ``centre_*``
    with the posterior sampled at the GT soundings (matched), ``*_grid_*`` the same with the
    paper's grid sampling, ``truth_*`` the true seabed scored as a map in both forms. ``grids``
    holds the grid posterior means/variances, the true seabed and the consistency-error maps
    (``error_*`` matched, ``error_grid_*`` paper sampling), for the figures.
    """
    from maps.ground_truth import GroundTruthPredictor

    shape = (int(grid), int(grid))
    ext = data.extent
    gt_all = data.ui.gt_points
    if gt_all is None:
        raise ValueError("the uncertain inputs carry no ground-truth points; propagate with gt_poses")
    gt_tr, gt_c = gt_all[data.train], gt_all[~data.train]
    dr_tr = data.ui.dr_points[data.train]
    row: dict[str, float] = {}
    grids: dict[str, NDArray[np.float64]] = {}
    # One generator per comparison so every number is reproducible on its own. The paper-sampling
    # comparisons keep the stream they had before the matched form existed (same numbers for the
    # same maps); the matched and true-seabed ones draw from a stream of their own.
    rngs = iter(np.random.default_rng(np.random.SeedSequence([int(seed), 7])).spawn(8))
    rngs_m = iter(np.random.default_rng(np.random.SeedSequence([int(seed), 8])).spawn(10))
    row["recon_dr_pcl"] = consistency_error([gt_tr, dr_tr], ext, shape, rng=next(rngs)).rms

    def score(cloud_all: NDArray[np.float64], cloud_grid: NDArray[np.float64], prefix: str,
              gens: Any, grid_gens: Any) -> tuple[Any, Any]:
        """Reconstruction/full/centre errors of one map in both samplings; returns the full-area results."""
        matched = [consistency_error([g, cloud_all[sel]], ext, shape, rng=next(gens))
                   for g, sel in ((gt_tr, data.train), (gt_all, slice(None)), (gt_c, ~data.train))]
        paper = [consistency_error([g, cloud_grid], ext, shape, rng=next(grid_gens)) for g in (gt_tr, gt_all, gt_c)]
        for form, (rec, full, cen) in (("", matched), ("_grid", paper)):
            row[f"recon{form}_{prefix}"] = rec.rms
            row[f"full{form}_{prefix}"] = full.rms
            row[f"pred{form}_{prefix}"] = full.rms - rec.rms  # the paper's definition (Sec. V-C)
            row[f"centre{form}_{prefix}"] = cen.rms
        return matched[1], paper[1]

    xy = None
    for name, m in (("di", di_map), ("ui", ui_map)):
        comp = m.compiled()
        xy, mean, var = evaluate_on_grid(comp, ext, shape)
        post_grid = np.concatenate([xy.reshape(-1, 2), mean.reshape(-1, 1)], axis=1)
        post_at_gt = posterior_point_cloud_at(comp, gt_all)  # row k ↔ GT sounding k
        full_m, full_g = score(post_at_gt, post_grid, name, rngs_m, rngs)
        row[f"steps_{name}"] = float(m.metadata.get("steps", float("nan")))
        row[f"trkss_{name}"] = trace_kss(m)
        row[f"train_s_{name}"] = float(m.metadata.get("wall_s", float("nan")))
        row[f"fallback_{name}"] = float(bool(m.metadata.get("precision_fallback")))
        grids[f"mean_{name}"] = mean
        grids[f"var_{name}"] = var
        grids[f"error_{name}"] = full_m.error_map
        grids[f"error_grid_{name}"] = full_g.error_map
    assert xy is not None
    truth = terrain.height(xy[..., 0], xy[..., 1])
    # The true seabed as a map, scored like the SVGP maps: the floor of each form (reconstruction
    # and full area; its matched score is the sonar range noise of the GT soundings, not sampling).
    oracle = GroundTruthPredictor(terrain)
    truth_at_gt = posterior_point_cloud_at(oracle, gt_all)
    truth_grid = np.concatenate([xy.reshape(-1, 2), np.asarray(truth, dtype=np.float64).reshape(-1, 1)], axis=1)
    for part, g, sel in (("recon", gt_tr, data.train), ("full", gt_all, slice(None))):
        row[f"truth_{part}"] = consistency_error([g, truth_at_gt[sel]], ext, shape, rng=next(rngs_m)).rms
        row[f"truth_{part}_grid"] = consistency_error([g, truth_grid], ext, shape, rng=next(rngs_m)).rms
    train_cells = _cells_with_points(gt_tr, ext, shape)
    cx0, cx1, cy0, cy1 = data.centre_extent
    centre_cells = (xy[..., 0] >= cx0) & (xy[..., 0] <= cx1) & (xy[..., 1] >= cy0) & (xy[..., 1] <= cy1)
    for name in ("di", "ui"):
        row[f"gt_train_{name}"] = rmse(grids[f"mean_{name}"], truth, train_cells & ~centre_cells)
        row[f"gt_centre_{name}"] = rmse(grids[f"mean_{name}"], truth, centre_cells)
        row[f"var_centre_{name}"] = float(np.mean(grids[f"var_{name}"][centre_cells]))
    row["dr_drift_max_m"] = float(data.mission.dr_drift().max())
    row["n_train_beams"] = float(np.count_nonzero(data.train))
    row["n_centre_beams"] = float(np.count_nonzero(~data.train))
    grids["truth"] = truth
    grids["xy"] = xy
    return row, grids


def map_filename(kind: str, yaw_noise: float, seed: int) -> str:
    """File name of a trained map inside ``<out>/maps``: ``{di|ui}_yaw{noise:g}_seed{seed}.map``."""
    return f"{kind}_yaw{yaw_noise:g}_seed{int(seed)}.map"


# ---------------------------------------------------------------------------------------------- result
# (csv key, markdown header group, markdown sub-header). The main columns use the matched
# consistency error (posterior sampled at the GT soundings); see the module docstring.
TABLE1_COLUMNS: list[tuple[str, str, str]] = [
    ("recon_dr_pcl", "Reconstruction RMSE (m)", "DR PCL"),
    ("recon_di", "Reconstruction RMSE (m)", "SVGP DI"),
    ("recon_ui", "Reconstruction RMSE (m)", "SVGP UI"),
    ("pred_di", "Prediction RMSE (m)", "SVGP DI"),
    ("pred_ui", "Prediction RMSE (m)", "SVGP UI"),
    ("steps_di", "Learning steps", "SVGP DI"),
    ("steps_ui", "Learning steps", "SVGP UI"),
    ("trkss_di", "Tr(K_ss) (m²)", "SVGP DI"),
    ("trkss_ui", "Tr(K_ss) (m²)", "SVGP UI"),
]
# Supplementary columns (not in the paper's table): the direct centre error (matched), the
# paper-literal grid-sampled versions of the consistency columns, the true seabed scored as a map
# (each form's floor), and the ones only a simulation can compute (gt_*).
_GRID = "paper sampling (grid)"
EXTRA_COLUMNS: list[tuple[str, str, str]] = [
    ("centre_di", "Centre consistency RMSE, matched (m)", "SVGP DI"),
    ("centre_ui", "Centre consistency RMSE, matched (m)", "SVGP UI"),
    ("recon_grid_di", f"Reconstruction RMSE, {_GRID} (m)", "SVGP DI"),
    ("recon_grid_ui", f"Reconstruction RMSE, {_GRID} (m)", "SVGP UI"),
    ("pred_grid_di", f"Prediction RMSE, {_GRID} (m)", "SVGP DI"),
    ("pred_grid_ui", f"Prediction RMSE, {_GRID} (m)", "SVGP UI"),
    ("centre_grid_di", f"Centre consistency RMSE, {_GRID} (m)", "SVGP DI"),
    ("centre_grid_ui", f"Centre consistency RMSE, {_GRID} (m)", "SVGP UI"),
    ("truth_recon", "True seabed as the map, reconstruction RMSE (m)", "matched"),
    ("truth_recon_grid", "True seabed as the map, reconstruction RMSE (m)", _GRID),
    ("gt_train_di", "RMSE vs true seabed, training area (m)", "SVGP DI"),
    ("gt_train_ui", "RMSE vs true seabed, training area (m)", "SVGP UI"),
    ("gt_centre_di", "RMSE vs true seabed, centre (m)", "SVGP DI"),
    ("gt_centre_ui", "RMSE vs true seabed, centre (m)", "SVGP UI"),
    ("var_centre_di", "Mean posterior variance, centre (m²)", "SVGP DI"),
    ("var_centre_ui", "Mean posterior variance, centre (m²)", "SVGP UI"),
]
_ROW_KEYS = ["yaw_noise", "seed"] + [c[0] for c in TABLE1_COLUMNS + EXTRA_COLUMNS] + [
    "full_di", "full_ui", "full_grid_di", "full_grid_ui", "truth_full", "truth_full_grid",
    "train_s_di", "train_s_ui", "fallback_di", "fallback_ui", "dr_drift_max_m", "n_train_beams", "n_centre_beams",
]
# Rows saved before the matched form existed held the grid-sampled numbers under the names the
# matched ones have now. ``Table1Result.load`` renames them (so no number is read under the
# wrong definition) and marks the row for re-evaluation (``table1(resume=True)`` does it from
# the saved maps, without retraining).
_PRE_MATCHED_RENAMES = {f"{m}_{k}": f"{m}_grid_{k}" for m in ("recon", "full", "pred", "centre") for k in ("di", "ui")}
_NEEDS_REEVAL = "needs_reevaluation"


def _fmt(mean: float, half: float, digits: int) -> str:
    if not math.isfinite(mean):
        return "nan"
    if not math.isfinite(half):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {half:.{digits}f}"


def _digits(key: str) -> int:
    return 1 if key.startswith(("steps", "trkss")) else 3


@dataclass
class Table1Result:
    """Per-run rows and the aggregated Table I.

    Attributes:
        rows: one dict per (yaw noise, seed) with the keys of ``TABLE1_COLUMNS``/``EXTRA_COLUMNS``
            plus ``full_*`` (consistency error vs the full GT point cloud), timings and sizes.
        yaw_noises: the DR yaw-rate noise levels (rad/s), in table order.
        config: the run's settings (survey, training, grid, seeds) as a JSON-able dict.
        map_files: ``{"di"|"ui": {"<noise>": {"<seed>": path}}}`` of the saved maps ('' if not saved).
        seconds: total wall time (s).
    """

    rows: list[dict[str, float]]
    yaw_noises: list[float]
    config: dict[str, Any] = field(default_factory=dict)
    map_files: dict[str, dict[str, dict[str, str]]] = field(default_factory=dict)
    seconds: float = 0.0

    def summary(self, key: str) -> list[tuple[float, float]]:
        """``(mean, 95 % CI half-width)`` of column ``key`` per noise level (Student t over seeds)."""
        out = []
        for nz in self.yaw_noises:
            vals = [r.get(key, float("nan")) for r in self.rows if r["yaw_noise"] == nz]
            out.append(mean_ci95(vals))
        return out

    def _markdown(self, columns: list[tuple[str, str, str]]) -> str:
        groups: list[tuple[str, int]] = []
        for _, g, _ in columns:
            if groups and groups[-1][0] == g:
                groups[-1] = (g, groups[-1][1] + 1)
            else:
                groups.append((g, 1))
        head1 = "| DR iid yaw noise (rad/s) | " + " | ".join(
            f"{g}: {s}" for (_, g, s) in columns) + " |"
        sep = "|---|" + "---:|" * len(columns)
        lines = [head1, sep]
        stats = {k: self.summary(k) for k, _, _ in columns}
        for i, nz in enumerate(self.yaw_noises):
            cells = [_fmt(*stats[k][i], _digits(k)) for k, _, _ in columns]
            lines.append(f"| {nz:g} | " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def paired(self, metric: str) -> list[tuple[float, float]]:
        """Mean ± 95 % CI of ``<metric>_ui − <metric>_di`` over the seeds, per noise level.

        DI and UI maps of one seed share the survey, the training seed and the minibatches, so
        the paired difference removes the survey-to-survey spread that dominates the CIs of the
        columns themselves.
        """
        out = []
        for nz in self.yaw_noises:
            d = [r.get(f"{metric}_ui", float("nan")) - r.get(f"{metric}_di", float("nan"))
                 for r in self.rows if r["yaw_noise"] == nz]
            out.append(mean_ci95(d))
        return out

    def outdated(self) -> list[tuple[float, int]]:
        """``(yaw noise, seed)`` of the rows saved before the matched consistency error (see ``load``)."""
        return [(r["yaw_noise"], int(r["seed"])) for r in self.rows if r.get(_NEEDS_REEVAL)]

    def to_markdown(self) -> str:
        """Table I in the paper's layout (mean ± 95 % CI over seeds), the supplementary table and paired UI − DI."""
        n = sorted({int(r["seed"]) for r in self.rows})
        metrics = [("recon", "Reconstruction RMSE, matched"), ("pred", "Prediction RMSE, matched"),
                   ("centre", "Centre consistency RMSE, matched"), ("pred_grid", f"Prediction RMSE, {_GRID}"),
                   ("gt_train", "RMSE vs true seabed, training area"),
                   ("gt_centre", "RMSE vs true seabed, centre"), ("var_centre", "Mean posterior variance, centre (m²)")]
        head = "| DR iid yaw noise (rad/s) | " + " | ".join(f"{t}: UI − DI" for _, t in metrics) + " |"
        lines = [head, "|---|" + "---:|" * len(metrics)]
        stats = {k: self.paired(k) for k, _ in metrics}
        for i, nz in enumerate(self.yaw_noises):
            lines.append(f"| {nz:g} | " + " | ".join(_fmt(*stats[k][i], 3) for k, _ in metrics) + " |")
        g = self.config.get("grid")
        grid_txt = f"{int(g)} × {int(g)}" if g is not None else "a regular"
        old = self.outdated()
        note = (f"**{len(old)} run(s) were saved before the matched consistency error and have no matched numbers "
                "(nan); `auvgp table1 --resume --out <this folder>` re-evaluates them from the saved maps.**\n\n"
                if old else "")
        return (
            note + f"Table I: SVGP maps with deterministic (DI) vs uncertain (UI) inputs; mean ± 95 % CI over "
            f"{len(n)} seed(s). Consistency errors with the posterior mean sampled at the GT soundings "
            "(matched, no sampling floor).\n\n" + self._markdown(TABLE1_COLUMNS)
            + f"\n\nSupplementary (same runs; \"{_GRID}\" = the paper's literal form, posterior mean on the "
              f"{grid_txt} grid of cell centres):\n\n" + self._markdown(EXTRA_COLUMNS)
            + "\n\nPaired differences UI − DI (same survey and training seed; m unless stated; negative = UI "
              "lower):\n\n" + "\n".join(lines) + "\n"
        )

    def to_csv(self) -> str:
        """One line per noise level: ``<key>_mean`` and ``<key>_ci95`` for every column."""
        keys = [c[0] for c in TABLE1_COLUMNS + EXTRA_COLUMNS] + [
            "full_di", "full_ui", "full_grid_di", "full_grid_ui", "truth_full", "truth_full_grid"]
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["yaw_noise_rad_s", "n_seeds"] + [f"{k}_{s}" for k in keys for s in ("mean", "ci95")])
        stats = {k: self.summary(k) for k in keys}
        for i, nz in enumerate(self.yaw_noises):
            ns = sum(1 for r in self.rows if r["yaw_noise"] == nz)
            w.writerow([f"{nz:g}", ns] + [f"{v:.6g}" for k in keys for v in stats[k][i]])
        return buf.getvalue()

    def rows_csv(self) -> str:
        """Every (noise, seed) row."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(_ROW_KEYS)
        for r in self.rows:
            w.writerow([f"{r.get(k, float('nan')):.6g}" for k in _ROW_KEYS])
        return buf.getvalue()

    def save(self, out_dir: str | Path) -> list[Path]:
        """Write table1.md, table1.csv, table1_runs.csv and table1.json into ``out_dir``."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        files = [out / "table1.md", out / "table1.csv", out / "table1_runs.csv", out / "table1.json"]
        files[0].write_text(self.to_markdown())
        files[1].write_text(self.to_csv())
        files[2].write_text(self.rows_csv())
        files[3].write_text(json.dumps({
            "yaw_noises": self.yaw_noises, "config": self.config, "map_files": self.map_files,
            "rows": self.rows, "seconds": self.seconds,
        }, indent=1, allow_nan=True))
        return files

    @classmethod
    def load(cls, out_dir: str | Path) -> Table1Result:
        """Read ``<out_dir>/table1.json`` written by :meth:`save`.

        Rows saved before the matched consistency error (no ``recon_grid_di``) have their
        grid-sampled numbers renamed to the ``*_grid_*`` keys and are listed by :meth:`outdated`;
        their matched columns read NaN until ``table1(..., resume=True)`` re-evaluates them.
        """
        p = Path(out_dir) / "table1.json"
        if not p.exists():
            raise FileNotFoundError(f"{p} not found; run `auvgp table1 --out {out_dir}` first")
        try:
            d = json.loads(p.read_text())
            res = cls(rows=d["rows"], yaw_noises=[float(v) for v in d["yaw_noises"]], config=d["config"],
                      map_files=d.get("map_files", {}), seconds=float(d.get("seconds", 0.0)))
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise ValueError(f"{p} is not a table1 result file ({exc}); rerun `auvgp table1`") from None
        for r in res.rows:
            if "recon_grid_di" not in r and "recon_di" in r:
                for old, new in _PRE_MATCHED_RENAMES.items():
                    if old in r:
                        r[new] = r.pop(old)
                r[_NEEDS_REEVAL] = 1.0
        return res


# ---------------------------------------------------------------------------------------------- driver
def table1(
    terrain: str = "default",
    yaw_noises: Sequence[float] = (0.0, 1e-3, 2e-3),
    seeds: int | Sequence[int] = 5,
    train_config: Any = None,
    survey: SurveyOptions | None = None,
    grid: int = 100,
    out_dir: str | Path | None = None,
    figures: bool = True,
    save_maps: bool = True,
    resume: bool = False,
    progress: bool = True,
) -> Table1Result:
    """Run Table I (see module docstring) and, with ``out_dir``, write tables, maps and figures.

    Args:
        terrain: terrain name or file (overrides ``survey.terrain``).
        yaw_noises: DR yaw-rate noise levels (rad/s).
        seeds: number of seeds (0 … n−1) or the explicit seeds; each corrupts the same survey anew.
        train_config: a ``maps.train.TrainConfig`` (mode is set per map); default the paper's
            settings, which are slow on a CPU.
        survey: terrain/sonar/vehicle settings (:class:`SurveyOptions`).
        grid: side of the evaluation grid (paper: 100 → 100 × 100 posterior samples and cells).
        out_dir: output folder (tables, ``maps/``, figures); None writes nothing.
        figures: write the map figures of the first seed of each noise level.
        save_maps: save every trained map under ``<out_dir>/maps`` (needed by ``table2 --from``).
        resume: keep the (noise, seed) runs already in ``<out_dir>/table1.json`` (written after
            every run) and compute only the missing ones; the settings must match.
        progress: print one line per trained pair.
    """
    from maps.train import TrainConfig

    t_start = time.perf_counter()
    opts = replace(survey if survey is not None else SurveyOptions(), terrain=terrain)
    cfg = train_config if train_config is not None else TrainConfig()
    seed_list = list(range(int(seeds))) if isinstance(seeds, (int, np.integer)) else [int(s) for s in seeds]
    if not seed_list:
        raise ValueError("seeds must be a positive count or a non-empty list of seeds")
    noises = [float(v) for v in yaw_noises]
    if not noises:
        raise ValueError("give at least one yaw-noise level (rad/s)")
    if int(grid) < 2:
        raise ValueError(f"grid must be >= 2 cells per side, got {grid}")
    ter = build_terrain(opts)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        if save_maps:
            (out / "maps").mkdir(exist_ok=True)
    rows: list[dict[str, float]] = []
    map_files: dict[str, dict[str, dict[str, str]]] = {"di": {}, "ui": {}}
    fig_files: list[str] = []
    geometry: dict[str, list[float]] = {}
    config = {
        "survey": opts.to_dict(),
        "train": {k: v for k, v in asdict(cfg).items() if k not in ("mode", "seed")},
        "train_seed": "= survey seed",
        "grid": int(grid),
        "seeds": seed_list,
    }
    done: set[tuple[float, int]] = set()
    if resume and out is not None and (out / "table1.json").exists():
        prev = Table1Result.load(out)
        want = json.loads(json.dumps({k: config[k] for k in ("survey", "train", "grid")}))
        saved = {k: prev.config.get(k) for k in ("survey", "train", "grid")}
        if isinstance(saved["train"], dict):
            # TrainConfig options added after that run did not exist for it: they match if the
            # current run leaves them at their defaults (the behaviour the old run had).
            defaults = json.loads(json.dumps(asdict(TrainConfig())))
            saved["train"] = {**{k: defaults[k] for k in want["train"] if k not in saved["train"] and k in defaults},
                              **saved["train"]}
        if saved != want:
            raise ValueError(f"cannot resume: {out / 'table1.json'} was made with other survey/training/grid "
                             "settings; use another --out or the same options")
        rows = [r for r in prev.rows if r["yaw_noise"] in noises and int(r["seed"]) in seed_list]
        # Runs saved before the matched consistency error: re-evaluated below from their saved
        # maps (same maps, no retraining), or recomputed from scratch where no map was saved.
        stale = [r for r in rows if r.get(_NEEDS_REEVAL)]
        rows = [r for r in rows if not r.get(_NEEDS_REEVAL)]
        done = {(r["yaw_noise"], int(r["seed"])) for r in rows}
        map_files = prev.map_files or map_files
        fig_files = list(prev.config.get("figures", []))
        geometry = {k: prev.config[k] for k in ("extent", "centre_extent") if k in prev.config}
        if progress and done:
            print(f"[table1] resuming: {len(done)} (noise, seed) runs already in {out / 'table1.json'}", flush=True)
        for old in stale:
            nz, s = old["yaw_noise"], int(old["seed"])
            rel = [map_files.get(k, {}).get(f"{nz:g}", {}).get(str(s)) for k in ("di", "ui")]
            if not all(rel) or not all((out / str(r)).exists() for r in rel):
                continue  # no saved maps: the loop below retrains this run
            from maps.svgp_map import SVGPMap

            t0 = time.perf_counter()
            data = simulate_survey_data(ter, nz, s, opts)
            di, ui = (SVGPMap.load(out / str(r)) for r in rel)
            row, grids = evaluate_pair(data, ter, di, ui, grid=grid, seed=s)
            rows.append({"yaw_noise": nz, "seed": float(s), **row})
            done.add((nz, s))
            if figures and s == seed_list[0]:
                from maps.figures import table1_figures

                table1_figures(data, grids, out, tag=f"yaw{nz:g}_seed{s}")
            if progress:
                print(f"[table1] yaw {nz:g} rad/s seed {s}: re-evaluated from the saved maps (saved before the "
                      f"matched consistency error) in {time.perf_counter() - t0:.1f} s", flush=True)

    def result(complete: bool) -> Table1Result:
        cfg_out = {**config, **geometry, "figures": fig_files, "complete": complete,
                   "n_precision_fallbacks": int(sum(r.get("fallback_di", 0) + r.get("fallback_ui", 0) for r in rows))}
        order = {(nz, s): i for i, (nz, s) in enumerate((nz, s) for nz in noises for s in seed_list)}
        rs = sorted(rows, key=lambda r: order[(r["yaw_noise"], int(r["seed"]))])
        return Table1Result(rs, noises, cfg_out, map_files if save_maps and out is not None else {},
                            time.perf_counter() - t_start)

    for nz in noises:
        for s in seed_list:
            if (nz, s) in done:
                continue
            t0 = time.perf_counter()
            data = simulate_survey_data(ter, nz, s, opts)
            t_sim = time.perf_counter() - t0
            # The plan and the GT trajectory do not depend on the seed: one geometry for the table.
            geometry = {"extent": list(data.extent), "centre_extent": list(data.centre_extent)}
            di, ui = train_pair(data, replace(cfg, seed=int(s)), progress=False)
            row, grids = evaluate_pair(data, ter, di, ui, grid=grid, seed=s)
            row = {"yaw_noise": nz, "seed": float(s), **row}
            rows.append(row)
            if out is not None and save_maps:
                for kind, m in (("di", di), ("ui", ui)):
                    p = out / "maps" / map_filename(kind, nz, s)
                    m.save(p)
                    map_files[kind].setdefault(f"{nz:g}", {})[str(s)] = str(p.relative_to(out))
            if out is not None and figures and s == seed_list[0]:
                from maps.figures import table1_figures

                fig_files += [str(p) for p in table1_figures(data, grids, out, tag=f"yaw{nz:g}_seed{s}")]
            if out is not None:
                result(False).save(out)  # a crash or Ctrl-C later loses nothing: rerun with resume
            if progress:
                fb = " (float64 fallback)" if row["fallback_di"] or row["fallback_ui"] else ""
                print(
                    f"[table1] yaw {nz:g} rad/s seed {s}: recon DR {row['recon_dr_pcl']:.3f} DI {row['recon_di']:.3f} "
                    f"UI {row['recon_ui']:.3f} m | pred DI {row['pred_di']:.3f} UI {row['pred_ui']:.3f} m (matched; "
                    f"grid: {row['pred_grid_di']:.3f}/{row['pred_grid_ui']:.3f}) | "
                    f"steps {row['steps_di']:.0f}/{row['steps_ui']:.0f} | sim {t_sim:.1f} s, train "
                    f"{row['train_s_di']:.1f}+{row['train_s_ui']:.1f} s{fb}, total {time.perf_counter() - t0:.1f} s",
                    flush=True,
                )
    res = result(True)
    if out is not None:
        res.save(out)
    return res


def redraw_figures(out_dir: str | Path, seed: int | None = None) -> list[Path]:
    """Redraw the map figures of a finished ``table1`` folder from its saved maps (no training).

    The survey of each noise level is re-simulated (deterministic under its seed) and the
    maps of ``seed`` (default: the run's first seed) are loaded from ``<out_dir>/maps``.
    """
    from maps.figures import table1_figures
    from maps.svgp_map import SVGPMap

    out = Path(out_dir)
    res = Table1Result.load(out)
    opts = SurveyOptions.from_dict(res.config["survey"])
    s = int(res.config["seeds"][0] if seed is None else seed)
    ter = build_terrain(opts)
    files: list[Path] = []
    for nz in res.yaw_noises:
        paths = [out / "maps" / map_filename(k, nz, s) for k in ("di", "ui")]
        for p in paths:
            if not p.exists():
                raise FileNotFoundError(f"{p} not found: the table1 run in {out} did not save that map")
        data = simulate_survey_data(ter, nz, s, opts)
        di, ui = (SVGPMap.load(p) for p in paths)
        _, grids = evaluate_pair(data, ter, di, ui, grid=int(res.config.get("grid", 100)), seed=s)
        files += table1_figures(data, grids, out, tag=f"yaw{nz:g}_seed{s}")
    return files


# ---------------------------------------------------------------------------------------------- CLI
def add_survey_arguments(parser: argparse.ArgumentParser) -> None:
    """Terrain/survey options shared with ``auvgp table2``."""
    parser.add_argument("--terrain", default="default", help="terrain generator name ('default' = embedded default) or grid file")
    parser.add_argument("--terrain-seed", type=int, default=0, help="seed of a procedural terrain (fixed across seeds)")
    parser.add_argument("--terrain-size", type=float, nargs=2, default=None, metavar=("SX", "SY"),
                        help="size of a procedural terrain (m); default the generator's 1000 x 1000 m")
    parser.add_argument("--terrain-resolution", type=float, default=None, help="grid spacing of a procedural terrain (m)")
    parser.add_argument("--beams", type=int, default=32, help="MBES beams per ping in the simulated survey")
    parser.add_argument("--swath-deg", type=float, default=120.0, help="MBES full opening angle (deg)")
    parser.add_argument("--ping-rate", type=float, default=1.0, help="pings per second (Hz)")
    parser.add_argument("--speed", type=float, default=1.5, help="vehicle speed (m/s)")
    parser.add_argument("--altitude", type=float, default=20.0, help="survey altitude above the seabed (m)")


def survey_from_args(args: argparse.Namespace) -> SurveyOptions:
    """:class:`SurveyOptions` from the options of :func:`add_survey_arguments`."""
    return SurveyOptions(
        terrain=args.terrain, terrain_seed=args.terrain_seed,
        terrain_size_m=tuple(args.terrain_size) if args.terrain_size else None,
        terrain_resolution_m=args.terrain_resolution, n_beams=args.beams, swath_deg=args.swath_deg,
        ping_rate_hz=args.ping_rate, speed=args.speed, altitude=args.altitude,
    )


def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    """SVGP training options shared with ``auvgp table2``."""
    parser.add_argument("--inducing", type=int, default=1000, help="inducing points S (paper: 1000)")
    parser.add_argument("--steps", type=int, default=10000, help="cap on optimisation steps per map")
    parser.add_argument("--batch", type=int, default=4000, help="minibatch size m (points per step; paper: 4000)")
    parser.add_argument("--lr", type=float, default=0.1, help="Adam learning rate (paper: 0.1)")
    parser.add_argument("--dtype", choices=("float64", "float32"), default="float64", help="training precision")
    parser.add_argument("--no-stopping", action="store_true", help="run exactly --steps steps (no ExpMA criterion)")
    parser.add_argument("--stop-rtol", type=float, default=1e-4,
                        help="ExpMA criterion: relative decrease of the smoothed negative ELBO per datum below which training stops")
    parser.add_argument("--stop-window", type=int, default=100, help="ExpMA criterion: moving-average window (steps)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch CPU threads (1 is fastest for S of a few hundred on a shared machine)")


def train_config_from_args(args: argparse.Namespace) -> Any:
    """A ``maps.train.TrainConfig`` from :func:`add_train_arguments`'s options."""
    from maps.train import TrainConfig

    if args.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {args.threads}")
    import torch

    torch.set_num_threads(int(args.threads))
    cfg = TrainConfig(num_inducing=args.inducing, max_steps=args.steps, batch_size=args.batch, lr=args.lr,
                      dtype=args.dtype, use_stopping=not args.no_stopping, stop_rel_tol=args.stop_rtol,
                      stop_n_window=args.stop_window)
    cfg.validate()
    return cfg


def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``auvgp table1``."""
    add_survey_arguments(parser)
    parser.add_argument("--yaw-noise", type=float, nargs="+", default=[0.0, 1e-3, 2e-3],
                        help="DR iid yaw-rate noise levels (rad/s), one table row each")
    parser.add_argument("--seeds", type=int, default=5, help="corrupted surveys per noise level (seeds 0..N-1)")
    add_train_arguments(parser)
    parser.add_argument("--grid", type=int, default=100, help="evaluation grid side (cells; paper: 100 -> 100x100)")
    parser.add_argument("--no-figures", action="store_true", help="skip the map figures")
    parser.add_argument("--out", required=True, help="output folder: table1.md/.csv/.json, maps/, figures")
    parser.add_argument("--resume", action="store_true",
                        help="keep the runs already saved in --out (after a crash or Ctrl-C) and compute only the missing ones")
    parser.add_argument("--redraw", action="store_true",
                        help="only redraw the figures of the finished run in --out from its saved maps (no training)")
    parser.add_argument("--quiet", action="store_true", help="no per-run progress lines")


def cli_main(args: argparse.Namespace) -> int:
    """Run Table I, print it and write the files."""
    if args.redraw:
        for p in redraw_figures(args.out):
            print(f"wrote {p}")
        return 0
    if args.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
    res = table1(
        terrain=args.terrain, yaw_noises=args.yaw_noise, seeds=args.seeds, train_config=train_config_from_args(args),
        survey=survey_from_args(args), grid=args.grid, out_dir=args.out, figures=not args.no_figures,
        resume=args.resume, progress=not args.quiet,
    )
    print(res.to_markdown())
    print(f"wrote {Path(args.out) / 'table1.md'}, table1.csv, table1_runs.csv, table1.json ({res.seconds:.1f} s)",
          file=sys.stderr)
    return 0
