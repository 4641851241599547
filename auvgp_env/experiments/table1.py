"""The paper's Table I: SVGP map reconstruction and prediction with deterministic (DI) vs uncertain (UI) inputs.

Protocol (paper Sec. V-C and VI-A), per DR yaw-noise level and seed:

1. simulate the survey of the paper over one fixed terrain (the seed changes the DR corruption
   and the sonar noise, never the seabed: one "real" survey corrupted several times;
   ``auvgp_env.experiments.survey``);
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

The columns and the aggregation over seeds are ``auvgp_env.experiments.table1_result``.
``auvgp table1`` runs it from the command line and writes table1.md, table1.csv, table1.json,
the trained maps (reused by ``auvgp table2``) and the figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from auvgp_env.experiments.figures import table1_figures
from auvgp_env.experiments.survey import (
    SurveyData,
    SurveyOptions,
    add_survey_arguments,
    build_terrain,
    simulate_survey_data,
    survey_from_args,
)
from auvgp_env.experiments.table1_result import NEEDS_REEVAL, Table1Result
from auvgp_env.fileio import ensure_output_dir
from auvgp_env.sim.terrain import Terrain
from maps.ground_truth import GroundTruthPredictor
from maps.metrics import (
    ConsistencyResult,
    consistency_error,
    evaluate_on_grid,
    posterior_point_cloud_at,
    rmse,
    trace_kss,
)
from maps.svgp_map import SVGPMap
from maps.train import TrainConfig, train_map

__all__ = [
    "train_pair",
    "evaluate_pair",
    "map_filename",
    "redraw_figures",
    "table1",
    "add_train_arguments",
    "train_config_from_args",
    "add_cli_arguments",
    "cli_main",
]


# ---------------------------------------------------------------------------------------------- maps
def train_pair(data: SurveyData, config: TrainConfig, progress: bool = False) -> tuple[SVGPMap, SVGPMap]:
    """Train the DI and the UI map of one survey (same ``config`` and seed) → ``(di_map, ui_map)``.

    A float32 run that breaks down numerically is redone in float64 by ``train_map`` itself; the
    map's ``metadata["precision_fallback"]`` then says so and Table I rows count it (``fallback_*``).
    """
    tr = data.train
    di_pts = data.ui.dr_points[tr]
    ui_pts = data.ui.mean[tr]
    di = train_map(di_pts[:, :2], di_pts[:, 2], None, replace(config, mode="di"), progress=progress)
    ui = train_map(ui_pts[:, :2], ui_pts[:, 2], data.ui.cov_xy[tr], replace(config, mode="ui"), progress=progress)
    return di, ui


def map_filename(kind: str, yaw_noise: float, seed: int) -> str:
    """File name of a trained map inside ``<out>/maps``: ``{di|ui}_yaw{noise:g}_seed{seed}.map``."""
    return f"{kind}_yaw{yaw_noise:g}_seed{int(seed)}.map"


# ---------------------------------------------------------------------------------------------- evaluation
def _cells_with_points(points: NDArray[np.float64], extent: Sequence[float], shape: tuple[int, int]) -> NDArray[np.bool_]:
    x0, x1, y0, y1 = extent
    ny, nx = shape
    i = np.floor((points[:, 0] - x0) / (x1 - x0) * nx).astype(np.intp)
    j = np.floor((points[:, 1] - y0) / (y1 - y0) * ny).astype(np.intp)
    ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
    occ = np.zeros(ny * nx, dtype=bool)
    occ[j[ok] * nx + i[ok]] = True
    return occ.reshape(ny, nx)


def _score_cloud(row: dict[str, float], data: SurveyData, gt_all: NDArray[np.float64], shape: tuple[int, int],
                 cloud_all: NDArray[np.float64], cloud_grid: NDArray[np.float64], prefix: str,
                 gens: Iterator[np.random.Generator],
                 grid_gens: Iterator[np.random.Generator]) -> tuple[ConsistencyResult, ConsistencyResult]:
    """Reconstruction/full/centre errors of one map in both samplings; returns the full-area results.

    ``cloud_all`` is the map sampled at the GT soundings (row k ↔ sounding k, matched form),
    ``cloud_grid`` on the evaluation grid (the paper's form); each comparison draws one generator.
    """
    ext = data.extent
    gt_tr, gt_c = gt_all[data.train], gt_all[~data.train]
    matched = [consistency_error([g, cloud_all[sel]], ext, shape, rng=next(gens))
               for g, sel in ((gt_tr, data.train), (gt_all, slice(None)), (gt_c, ~data.train))]
    paper = [consistency_error([g, cloud_grid], ext, shape, rng=next(grid_gens)) for g in (gt_tr, gt_all, gt_c)]
    for form, (rec, full, cen) in (("", matched), ("_grid", paper)):
        row[f"recon{form}_{prefix}"] = rec.rms
        row[f"full{form}_{prefix}"] = full.rms
        row[f"pred{form}_{prefix}"] = full.rms - rec.rms  # the paper's definition (Sec. V-C)
        row[f"centre{form}_{prefix}"] = cen.rms
    return matched[1], paper[1]


def _score_truth(row: dict[str, float], data: SurveyData, terrain: Terrain, gt_all: NDArray[np.float64],
                 xy: NDArray[np.float64], shape: tuple[int, int], gens: Iterator[np.random.Generator]) -> NDArray[np.float64]:
    """The true seabed as a map, scored like the SVGP maps: the floor of each form; returns it on the grid (m).

    Reconstruction and full area; its matched score is the sonar range noise of the GT soundings, not sampling.
    """
    ext = data.extent
    truth = np.asarray(terrain.height(xy[..., 0], xy[..., 1]), dtype=np.float64)
    truth_at_gt = posterior_point_cloud_at(GroundTruthPredictor(terrain), gt_all)
    truth_grid = np.concatenate([xy.reshape(-1, 2), truth.reshape(-1, 1)], axis=1)
    for part, g, sel in (("recon", gt_all[data.train], data.train), ("full", gt_all, slice(None))):
        row[f"truth_{part}"] = consistency_error([g, truth_at_gt[sel]], ext, shape, rng=next(gens)).rms
        row[f"truth_{part}_grid"] = consistency_error([g, truth_grid], ext, shape, rng=next(gens)).rms
    return truth


def evaluate_pair(
    data: SurveyData, terrain: Terrain, di_map: SVGPMap, ui_map: SVGPMap, grid: int = 100, seed: int = 0
) -> tuple[dict[str, float], dict[str, NDArray[np.float64]]]:
    """All Table I figures of one survey → ``(row, grids)``.

    ``row`` holds the metrics (m, m², steps): ``recon_*``, ``full_*``, ``pred_*``, ``centre_*``
    with the posterior sampled at the GT soundings (matched), ``*_grid_*`` the same with the
    paper's grid sampling, ``truth_*`` the true seabed scored as a map in both forms. ``grids``
    holds the grid posterior means/variances, the true seabed and the consistency-error maps
    (``error_*`` matched, ``error_grid_*`` paper sampling), for the figures.
    """
    shape = (int(grid), int(grid))
    ext = data.extent
    gt_all = data.ui.gt_points
    if gt_all is None:
        raise ValueError("the uncertain inputs carry no ground-truth points; propagate with gt_poses")
    gt_tr = gt_all[data.train]
    row: dict[str, float] = {}
    grids: dict[str, NDArray[np.float64]] = {}
    # One generator per comparison so every number is reproducible on its own. The paper-sampling
    # comparisons keep the stream they had before the matched form existed (same numbers for the
    # same maps); the matched and true-seabed ones draw from a stream of their own.
    rngs = iter(np.random.default_rng(np.random.SeedSequence([int(seed), 7])).spawn(8))
    rngs_m = iter(np.random.default_rng(np.random.SeedSequence([int(seed), 8])).spawn(10))
    row["recon_dr_pcl"] = consistency_error([gt_tr, data.ui.dr_points[data.train]], ext, shape, rng=next(rngs)).rms
    xy = None
    for name, m in (("di", di_map), ("ui", ui_map)):
        comp = m.compiled()
        xy, mean, var = evaluate_on_grid(comp, ext, shape)
        post_grid = np.concatenate([xy.reshape(-1, 2), mean.reshape(-1, 1)], axis=1)
        post_at_gt = posterior_point_cloud_at(comp, gt_all)  # row k ↔ GT sounding k
        full_m, full_g = _score_cloud(row, data, gt_all, shape, post_at_gt, post_grid, name, rngs_m, rngs)
        row[f"steps_{name}"] = float(m.metadata.get("steps", float("nan")))
        row[f"trkss_{name}"] = trace_kss(m)
        row[f"train_s_{name}"] = float(m.metadata.get("wall_s", float("nan")))
        row[f"fallback_{name}"] = float(bool(m.metadata.get("precision_fallback")))
        grids[f"mean_{name}"] = mean
        grids[f"var_{name}"] = var
        grids[f"error_{name}"] = full_m.error_map
        grids[f"error_grid_{name}"] = full_g.error_map
    assert xy is not None
    truth = _score_truth(row, data, terrain, gt_all, xy, shape, rngs_m)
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


# ---------------------------------------------------------------------------------------------- driver
@dataclass
class _Run:
    """The state of one :func:`table1` call: finished rows, saved maps and figures, the survey geometry."""

    noises: list[float]
    seeds: list[int]
    config: dict[str, Any]
    out: Path | None
    save_maps: bool
    t_start: float
    rows: list[dict[str, float]] = field(default_factory=list)
    map_files: dict[str, dict[str, dict[str, str]]] = field(default_factory=lambda: {"di": {}, "ui": {}})
    fig_files: list[str] = field(default_factory=list)
    geometry: dict[str, list[float]] = field(default_factory=dict)
    done: set[tuple[float, int]] = field(default_factory=set)

    def result(self, complete: bool) -> Table1Result:
        """The table so far, rows in (noise, seed) order."""
        cfg_out = {**self.config, **self.geometry, "figures": self.fig_files, "complete": complete,
                   "n_precision_fallbacks": int(sum(r.get("fallback_di", 0) + r.get("fallback_ui", 0)
                                                    for r in self.rows))}
        order = {(nz, s): i for i, (nz, s) in enumerate((nz, s) for nz in self.noises for s in self.seeds)}
        rs = sorted(self.rows, key=lambda r: order[(r["yaw_noise"], int(r["seed"]))])
        return Table1Result(rs, self.noises, cfg_out, self.map_files if self.save_maps and self.out is not None else {},
                            time.perf_counter() - self.t_start)


def _check_resumable(prev: Table1Result, config: dict[str, Any], path: Path) -> None:
    """ValueError unless the saved run ``prev`` had the survey/training/grid settings of ``config``."""
    want = json.loads(json.dumps({k: config[k] for k in ("survey", "train", "grid")}))
    saved = {k: prev.config.get(k) for k in ("survey", "train", "grid")}
    if isinstance(saved["train"], dict):
        # TrainConfig options added after that run did not exist for it: they match if the
        # current run leaves them at their defaults (the behaviour the old run had).
        defaults = json.loads(json.dumps(asdict(TrainConfig())))
        saved["train"] = {**{k: defaults[k] for k in want["train"] if k not in saved["train"] and k in defaults},
                          **saved["train"]}
    if saved != want:
        raise ValueError(f"cannot resume: {path} was made with other survey/training/grid "
                         "settings; use another --out or the same options")


def _drop_unreadable_maps(run: _Run, out: Path) -> None:
    """Retrain the finished runs whose saved map file is unreadable (0-byte, truncated, invalid).

    A run killed while saving its map used to be taken as done, with the broken map kept.
    Each rejected file is named on stderr.
    """
    for nz, s in sorted(run.done):
        for kind in ("di", "ui"):
            rel = run.map_files.get(kind, {}).get(f"{nz:g}", {}).get(str(s))
            if rel is None:
                continue
            try:
                SVGPMap.load(out / str(rel))
            except (OSError, ValueError) as exc:
                print(f"[table1] resume: rejecting the saved {kind} map of yaw {nz:g} seed {s} ({exc}); "
                      "that run is retrained", file=sys.stderr, flush=True)
                run.done.discard((nz, s))
                run.rows = [r for r in run.rows if (r["yaw_noise"], int(r["seed"])) != (nz, s)]
                break


def _resume(run: _Run, out: Path, ter: Terrain, opts: SurveyOptions, grid: int, figures: bool, progress: bool) -> None:
    """Take the finished runs of ``<out>/table1.json`` into ``run``; re-evaluate outdated ones from their maps."""
    prev = Table1Result.load(out)
    _check_resumable(prev, run.config, out / "table1.json")
    rows = [r for r in prev.rows if r["yaw_noise"] in run.noises and int(r["seed"]) in run.seeds]
    # Runs saved before the matched consistency error: re-evaluated below from their saved
    # maps (same maps, no retraining), or recomputed from scratch where no map was saved.
    stale = [r for r in rows if r.get(NEEDS_REEVAL)]
    run.rows = [r for r in rows if not r.get(NEEDS_REEVAL)]
    run.done = {(r["yaw_noise"], int(r["seed"])) for r in run.rows}
    run.map_files = prev.map_files or run.map_files
    _drop_unreadable_maps(run, out)
    run.fig_files = list(prev.config.get("figures", []))
    run.geometry = {k: prev.config[k] for k in ("extent", "centre_extent") if k in prev.config}
    if progress and run.done:
        print(f"[table1] resuming: {len(run.done)} (noise, seed) runs already in {out / 'table1.json'}", flush=True)
    for old in stale:
        nz, s = old["yaw_noise"], int(old["seed"])
        rel = [run.map_files.get(k, {}).get(f"{nz:g}", {}).get(str(s)) for k in ("di", "ui")]
        if not all(rel) or not all((out / str(r)).exists() for r in rel):
            continue  # no saved maps: the main loop retrains this run
        t0 = time.perf_counter()
        data = simulate_survey_data(ter, nz, s, opts)
        di, ui = (SVGPMap.load(out / str(r)) for r in rel)
        row, grids = evaluate_pair(data, ter, di, ui, grid=grid, seed=s)
        run.rows.append({"yaw_noise": nz, "seed": float(s), **row})
        run.done.add((nz, s))
        if figures and s == run.seeds[0]:
            table1_figures(data, grids, out, tag=f"yaw{nz:g}_seed{s}")
        if progress:
            print(f"[table1] yaw {nz:g} rad/s seed {s}: re-evaluated from the saved maps (saved before the "
                  f"matched consistency error) in {time.perf_counter() - t0:.1f} s", flush=True)


def _run_one(run: _Run, ter: Terrain, opts: SurveyOptions, cfg: TrainConfig, nz: float, s: int, grid: int,
             figures: bool, progress: bool) -> None:
    """Simulate, train and evaluate the (noise ``nz``, seed ``s``) run; save its maps, figures and the table so far."""
    out = run.out
    t0 = time.perf_counter()
    data = simulate_survey_data(ter, nz, s, opts)
    t_sim = time.perf_counter() - t0
    # The plan and the GT trajectory do not depend on the seed: one geometry for the table.
    run.geometry = {"extent": list(data.extent), "centre_extent": list(data.centre_extent)}
    di, ui = train_pair(data, replace(cfg, seed=int(s)), progress=False)
    row, grids = evaluate_pair(data, ter, di, ui, grid=grid, seed=s)
    row = {"yaw_noise": nz, "seed": float(s), **row}
    run.rows.append(row)
    if out is not None and run.save_maps:
        for kind, m in (("di", di), ("ui", ui)):
            p = out / "maps" / map_filename(kind, nz, s)
            m.save(p)
            run.map_files[kind].setdefault(f"{nz:g}", {})[str(s)] = str(p.relative_to(out))
    if out is not None and figures and s == run.seeds[0]:
        run.fig_files += [str(p) for p in table1_figures(data, grids, out, tag=f"yaw{nz:g}_seed{s}")]
    if out is not None:
        run.result(False).save(out)  # a crash or Ctrl-C later loses nothing: rerun with resume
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


def table1(
    terrain: str = "default",
    yaw_noises: Sequence[float] = (0.0, 1e-3, 2e-3),
    seeds: int | Sequence[int] = 5,
    train_config: TrainConfig | None = None,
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
        train_config: the training settings (mode is set per map); default the paper's
            settings, which are slow on a CPU.
        survey: terrain/sonar/vehicle settings.
        grid: side of the evaluation grid (paper: 100 → 100 × 100 posterior samples and cells).
        out_dir: output folder (tables, ``maps/``, figures); None writes nothing.
        figures: write the map figures of the first seed of each noise level.
        save_maps: save every trained map under ``<out_dir>/maps`` (needed by ``table2 --from``).
        resume: keep the (noise, seed) runs already in ``<out_dir>/table1.json`` (written after
            every run) and compute only the missing ones; the settings must match.
        progress: print one line per trained pair.
    """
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
    out = ensure_output_dir(out_dir) if out_dir is not None else None  # its parent must exist
    if out is not None:
        if save_maps:
            (out / "maps").mkdir(exist_ok=True)
    config = {
        "survey": opts.to_dict(),
        "train": {k: v for k, v in asdict(cfg).items() if k not in ("mode", "seed")},
        "train_seed": "= survey seed",
        "grid": int(grid),
        "seeds": seed_list,
    }
    run = _Run(noises, seed_list, config, out, save_maps, t_start)
    if resume and out is not None and (out / "table1.json").exists():
        _resume(run, out, ter, opts, grid, figures, progress)
    for nz in noises:
        for s in seed_list:
            if (nz, s) not in run.done:
                _run_one(run, ter, opts, cfg, nz, s, grid, figures, progress)
    res = run.result(True)
    if out is not None:
        res.save(out)
    return res


def redraw_figures(out_dir: str | Path, seed: int | None = None) -> list[Path]:
    """Redraw the map figures of a finished ``table1`` folder from its saved maps (no training).

    The survey of each noise level is re-simulated (deterministic under its seed) and the
    maps of ``seed`` (default: the run's first seed) are loaded from ``<out_dir>/maps``.
    """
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
def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    """SVGP training options of ``auvgp table1``, shared with ``auvgp table2``."""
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


def train_config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The training settings of :func:`add_train_arguments`'s options (and torch's CPU thread count)."""
    if args.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {args.threads}")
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
