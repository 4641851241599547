"""The paper's Table II: SVGP-PF localization over the unseen centre on DI vs UI maps.

Experiment (paper Sec. VI-B): a straight mission of ~500 m over the centre of the survey area
(terrain the maps never saw), flown with DR yaw-rate noise 1e-3 rad/s; the particle filter
(60 particles, residual resampling) starts from an estimate ~20 m from the true start pose. It is
run on the DI and the UI map trained from the same survey (yaw noise 1e-3 rad/s, one map pair
per survey seed), with identical filter settings, identical transects and identical filter
seeds, so every DI run has a paired UI run. RMSEs of position (3-D, m) and heading (rad) are
over every ping of the trajectory (``agents.localize.run_localization``).

Rows:

- ``DR``: dead reckoning integrated from the same offset initial estimate as the filter (what
  the vehicle believes without a map).
- ``DR (true start)``: the mission's own DR, started at the true pose (drift only).
- ``DI paper PF`` / ``UI paper PF``: the paper's filter (independent beams with the map's marginal
  variance, one update per ping) on the DI / UI map.
- ``DI SVGP-PF`` / ``UI SVGP-PF``: the baseline filter (``agents.correlated_measurement_model``:
  joint Gaussian per ping with the map's error covariance, tempered along the track; progressive
  updates) on the DI / UI map, calibrated on held-out survey lines when the maps are trained here.
- ``PF on true seabed`` (not in the paper): the same filter on the exact seabed
  (``maps.ground_truth.GroundTruthPredictor``, zero map variance), once per filter seed: what the
  filter achieves with a perfect map, separating filter limits from map limits.

Filter settings: ``agents.pf_agent.PFSettings``; the tuned ones (measurement noise, process noises) are chosen
once from candidate grids on separate tuning seeds by the mean RMSE_xyz over DI *and* UI maps
together, then kept for both (see docs/results.md). With ``tune_map_error_scale`` the SVGP-PF
rows then get a map error scale per map kind (``maps.calibration.with_error_scale``), chosen on
the same tuning seeds by the same rule: a calibration on held-out survey lines measures the map's
error where it was surveyed, and the transects fly over the unsurveyed centre.
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.dr_agent import DeadReckoningAgent
from agents.localize import LocalizationResult, initial_pose_from_prior, run_localization
from agents.pf_agent import LIKELIHOODS, PFSettings, make_pf_agent
from agents.resampling import resampler_names
from auvgp_env.experiments.calibrated_maps import train_calibrated_pair
from auvgp_env.experiments.figures import trajectory_figure_from_runs
from auvgp_env.experiments.report import format_mean_ci
from auvgp_env.experiments.survey import (
    SurveyOptions,
    add_survey_arguments,
    build_terrain,
    simulate_survey_data,
    survey_from_args,
    survey_sonar,
)
from auvgp_env.experiments.table1 import add_train_arguments, map_filename, train_config_from_args, train_pair
from auvgp_env.experiments.table1_result import Table1Result
from auvgp_env.fileio import ensure_output_dir, read_text, write_text
from auvgp_env.sim.mission import Mission
from auvgp_env.sim.simulate import simulate_transect
from auvgp_env.sim.terrain import Terrain
from maps.calibration import with_error_scale
from maps.ground_truth import GroundTruthPredictor
from maps.metrics import mean_ci95
from maps.predictor import MapPredictor, make_predictor, predictor_names
from maps.svgp_map import SVGPMap
from maps.train import TrainConfig

__all__ = [
    "METHODS",
    "INIT_ERRORS",
    "StartError",
    "source_config",
    "Table2Result",
    "transect_geometry",
    "simulate_transects",
    "table2",
    "add_cli_arguments",
    "cli_main",
]

# "DI/UI SVGP-PF": the baseline, the correlated likelihood; "DI/UI paper PF": the paper's likelihood.
METHODS = ("DR", "DR (true start)", "DI paper PF", "UI paper PF", "DI SVGP-PF", "UI SVGP-PF", "PF on true seabed")
PF_METHODS = {("DI", "paper"): "DI paper PF", ("UI", "paper"): "UI paper PF",
              ("DI", "correlated"): "DI SVGP-PF", ("UI", "correlated"): "UI SVGP-PF"}
MIN_TUNING_COVERAGE = 0.8  # tuning never selects settings whose 95 % ellipse covers the truth less often
COVERAGE_TARGET = 0.95  # a consistent filter's 95 % ellipse covers the truth on 95 % of pings
# The "band" rule's upper end: a filter whose ellipse covers the truth on more than 99 % of pings trusts
# its map less than it could (its ellipse is too large), as one below MIN_TUNING_COVERAGE trusts it too much.
MAX_TUNING_COVERAGE = 0.99
# How a run's initial estimate is displaced from the true start (StartError): the paper's fixed offset, or
# an x, y error drawn from the filter's own initial cloud (a consistency check from the first ping).
INIT_ERRORS = ("offset", "prior")
_PRIOR_STREAM = 0x5EED  # the "prior" draws' generator stream, apart from run_localization's own (seed alone)
SCALE_RULES = ("rmse", "coverage", "band")  # how the map error scale is picked among the candidates (_pick_candidate)
_RULE_NOTES = {"coverage": f", coverage nearest {COVERAGE_TARGET:g}",
               "band": f", the lowest RMSE with coverage in [{MIN_TUNING_COVERAGE:g}, {MAX_TUNING_COVERAGE:g}]"}
TUNE_SEED_OFFSET = 1000  # tuning filter/transect seeds are disjoint from the evaluation seeds
TRANSECT_SEED_OFFSET = 10_000

MapPairs = dict[int, tuple[SVGPMap, SVGPMap]]  # survey seed -> (DI map, UI map)


@dataclass(frozen=True)
class StartError:
    """How each run's initial estimate is displaced from the true start; DR and every filter of one
    filter seed start from the same estimate, so their differences stay paired.

    Attributes:
        kind: ``"offset"`` (the paper's: ``offset_m`` metres in a seeded random direction) or
            ``"prior"`` (an x, y error drawn from ``N(0, std_m² I)``, the filter's initial cloud:
            then a consistent filter's 95 % ellipse covers the truth on 95 % of the first pings, which
            a fixed 20 m offset inside a 15 m cloud never tests; ``agents.localize.initial_pose_from_prior``).
        offset_m: the fixed offset (m).
        std_m: the x, y std of the ``"prior"`` draw (m).
    """

    kind: str = "offset"
    offset_m: float = 20.0
    std_m: float = 15.0

    def __post_init__(self) -> None:
        if self.kind not in INIT_ERRORS:
            raise ValueError(f"init_error must be one of {list(INIT_ERRORS)}, got {self.kind!r}")
        for name in ("offset_m", "std_m"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"the initial error's {name} must be a finite distance >= 0 (m), got {v}")

    def initial_pose(self, mission: Mission, seed: int) -> NDArray[np.float64] | None:
        """The initial estimate ``(6,)`` of filter seed ``seed`` (map frame), or None for ``"offset"``:
        ``run_localization`` then draws its own direction from the seed, as every earlier table did."""
        if self.kind == "offset":
            return None
        rng = np.random.default_rng([int(seed), _PRIOR_STREAM])
        return initial_pose_from_prior(np.asarray(mission.poses_gt, dtype=np.float64)[0], self.std_m, rng)


def transect_geometry(centre_extent: Sequence[float], length_m: float) -> tuple[NDArray[np.float64], float, float]:
    """``(start_xy, heading, length)`` of a straight line along the diagonal of the centre rectangle.

    The line is centred on the rectangle; its length is ``length_m`` capped at 90 % of the
    diagonal so that the whole swath stays over the unseen centre (m, rad ENU yaw).
    """
    x0, x1, y0, y1 = (float(v) for v in centre_extent)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"centre extent must be a non-empty rectangle (m), got {centre_extent}")
    diag = math.hypot(x1 - x0, y1 - y0)
    length = min(float(length_m), 0.9 * diag)
    heading = math.atan2(y1 - y0, x1 - x0)
    c = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)])
    start = c - 0.5 * length * np.array([math.cos(heading), math.sin(heading)])
    return start, heading, length


def simulate_transects(terrain: Terrain, centre_extent: Sequence[float], survey: SurveyOptions, seeds: Sequence[int],
                       length_m: float = 500.0, yaw_noise: float = 1e-3) -> list[Mission]:
    """One transect mission per seed over the centre (transect seed = ``TRANSECT_SEED_OFFSET + seed``)."""
    start, heading, length = transect_geometry(centre_extent, length_m)
    return [
        simulate_transect(terrain, start, heading, length, seed=TRANSECT_SEED_OFFSET + int(s), yaw_rate_std=yaw_noise,
                          speed=float(survey.speed), altitude=float(survey.altitude), sonar=survey_sonar(survey))
        for s in seeds
    ]


def _row(map_seed: int, pf_seed: int, method: str, rmse_xyz: float, rmse_heading: float, final_error: float,
         seconds: float, res: LocalizationResult | None, **extra: float) -> dict[str, Any]:
    """One run of the table (m, rad, s); ``_res`` keeps the trajectory for the figure (not saved).
    ``coverage95`` and ``nees`` (x, y consistency, ``agents.localize.consistency``) come from ``res``."""
    cons = {"coverage95": float(res.coverage95) if res is not None else float("nan"),
            "nees": float(res.nees) if res is not None else float("nan")}
    return {"map_seed": map_seed, "pf_seed": pf_seed, "method": method, "rmse_xyz": rmse_xyz,
            "rmse_heading": rmse_heading, "final_error": final_error, "seconds": seconds, **cons, **extra,
            "_res": res}


def _run_all(map_seeds: Sequence[int], preds: dict[tuple[Any, ...], MapPredictor], missions: list[Mission],
             pf_seeds: Sequence[int], settings: PFSettings | dict[str, PFSettings], start: StartError,
             oracle: MapPredictor | None = None) -> list[dict[str, Any]]:
    """Every (map seed, filter seed, method) run → list of row dicts (+ trajectories under ``_res``).

    ``preds[(map seed, "DI" | "UI")]`` is the paper PF's map; ``preds[(map seed, kind, "calibrated")]``,
    when present, the one the correlated likelihood uses (calibrated, and error-scaled when tuned). ``settings``: one ``PFSettings`` (its
    ``likelihood`` decides the rows) or one per likelihood (``"paper"``, ``"correlated"``).
    ``oracle``: a predictor of the true seabed; adds one "PF on true seabed" run per filter seed
    (``map_seed`` −1) with the first settings, the filter's upper bound with a perfect map.
    ``start``: the initial estimate of each filter seed, shared by all its runs.
    """
    by_lik = settings if isinstance(settings, dict) else {settings.likelihood: settings}
    first = next(iter(by_lik.values()))
    rows: list[dict[str, Any]] = []
    for r, mission in zip(pf_seeds, missions):
        init = start.initial_pose(mission, int(r))
        dr = run_localization(mission, DeadReckoningAgent(), init, init_offset=start.offset_m, seed=int(r))
        if oracle is not None:
            res = run_localization(mission, make_pf_agent(oracle, first, mission.sonar), init,
                                   init_offset=start.offset_m, seed=int(r))
            rows.append(_row(-1, int(r), "PF on true seabed", res.rmse_xyz, res.rmse_heading,
                             float(res.position_error[-1]), res.seconds, res))
        for ms in map_seeds:
            rows.append(_row(ms, int(r), "DR", dr.rmse_xyz, dr.rmse_heading, float(dr.position_error[-1]),
                             dr.seconds, dr))
            rows.append(_row(ms, int(r), "DR (true start)", dr.dr_rmse_xyz, dr.dr_rmse_heading,
                             float(dr.dr_position_error[-1]), 0.0, None))
            for (lik, st), kind in itertools.product(by_lik.items(), ("DI", "UI")):
                pred = preds[_correlated_key(preds, ms, kind)] if lik == "correlated" else preds[(ms, kind)]
                res = run_localization(mission, make_pf_agent(pred, st, mission.sonar), init,
                                       init_offset=start.offset_m, seed=int(r))
                rows.append(_row(ms, int(r), PF_METHODS[(kind, lik)], res.rmse_xyz, res.rmse_heading,
                                 float(res.position_error[-1]), res.seconds, res,
                                 failed_updates=float(res.diagnostics.get("n_failed_updates", float("nan")))))
    return rows


@dataclass
class Table2Result:
    """Runs and aggregate of Table II.

    Attributes:
        runs: one dict per (map seed, filter seed, method): ``rmse_xyz`` (m), ``rmse_heading``
            (rad), ``final_error`` (m), ``seconds``.
        settings: the ``PFSettings`` of the baseline (correlated) rows, after tuning.
        settings_by_likelihood: the tuned ``PFSettings`` of each likelihood's rows.
        tuning: measurement-noise candidates → mean tuning RMSE_xyz (m) over DI and UI maps.
        config: the experiment's settings (seeds, transect, maps source).
        seconds: total wall time (s).
    """

    runs: list[dict[str, Any]]
    settings: PFSettings
    tuning: dict[str, Any] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0
    settings_by_likelihood: dict[str, PFSettings] = field(default_factory=dict)

    def methods(self) -> list[str]:
        """The ``METHODS`` that have runs, in table order."""
        have = {r["method"] for r in self.runs}
        return [m for m in METHODS if m in have]

    def stats(self, method: str, key: str) -> tuple[float, float]:
        """Mean and 95 % CI half-width of ``key`` over all runs of ``method`` (NaN runs left out)."""
        vals = [r.get(key, float("nan")) for r in self.runs if r["method"] == method]  # older runs: no coverage
        vals = [v for v in vals if v is not None and math.isfinite(float(v))]
        return mean_ci95(vals) if vals else (float("nan"), float("nan"))

    def paired_difference(self, key: str = "rmse_xyz", a: str = "UI SVGP-PF", b: str = "DI SVGP-PF") -> tuple[float, float]:
        """Mean ± 95 % CI of ``a`` − ``b`` over paired runs (same map seed, transect and filter seed);
        by default UI − DI of the baseline filter."""
        base = {(r["map_seed"], r["pf_seed"]): r[key] for r in self.runs if r["method"] == b}
        d = [r[key] - base[(r["map_seed"], r["pf_seed"])] for r in self.runs
             if r["method"] == a and (r["map_seed"], r["pf_seed"]) in base]
        return mean_ci95(d) if d else (float("nan"), float("nan"))

    def to_markdown(self) -> str:
        """Table II in the paper's layout (mean ± 95 % CI), plus the paired UI − DI difference."""
        n_maps = len({r["map_seed"] for r in self.runs if r["map_seed"] >= 0})  # -1: the true-seabed runs
        n_pf = len({r["pf_seed"] for r in self.runs})
        lines = [
            f"Table II: PF localisation and DR errors against GT; mean ± 95 % CI over {n_maps} map(s) × "
            f"{n_pf} filter seed(s).", "",
            "| AUV localization | RMSE_xyz (m) | RMSE_θ (rad) | final position error (m) | 95 % coverage | NEES (x, y), median |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for m in self.methods():
            a, b, c = self.stats(m, "rmse_xyz"), self.stats(m, "rmse_heading"), self.stats(m, "final_error")
            cv = self.stats(m, "coverage95")
            nees = [float(r.get("nees", float("nan"))) for r in self.runs if r["method"] == m]
            nees = [v for v in nees if not math.isnan(v)]  # inf stays: a collapsed cloud
            cons = ("n/a", "n/a") if not math.isfinite(cv[0]) or not nees else (
                format_mean_ci(*cv, 2), f"{float(np.median(nees)):.1f}")
            lines.append(f"| {m} | {format_mean_ci(*a, 3)} | {format_mean_ci(*b, 4)} | {format_mean_ci(*c, 3)} "
                         f"| {cons[0]} | {cons[1]} |")
        lines += ["", "95 % coverage: fraction of pings whose true x, y lie inside the filter's 95 % covariance "
                      "ellipse (consistent: 0.95); NEES: the median over the runs of the mean normalised x, y error "
                      "squared (consistent: 2).", ""]
        scale = self.config.get("map_error_scale")
        if isinstance(scale, dict) and any(float(v) != 1.0 for v in scale.values()):
            lines += ["The SVGP-PF rows fly on the maps with their calibrated error scaled by "
                      + ", ".join(f"{k} {float(v):g}" for k, v in scale.items())
                      + " (tuned per map kind on the tuning seeds"
                      + _RULE_NOTES.get(str(self.config.get("map_error_scale_rule")), "")
                      + "; the paper PF rows: as calibrated).", ""]
        if self.config.get("init_error") == "prior":
            lines += [f"Every run started from an x, y error drawn from the filter's initial cloud "
                      f"(std {float(self.config.get('init_error_std_m') or float('nan')):g} m; DR from the same "
                      "estimate), not from the paper's fixed offset.", ""]
        if self.config.get("calibrate_on_centre"):
            lines += ["The maps were calibrated on their held-out survey lines and on the survey's centre lines "
                      "(never trained on).", ""]
        for first, second, label in (("UI SVGP-PF", "DI SVGP-PF", "UI − DI (SVGP-PF)"), ("DI SVGP-PF", "DR", "DI SVGP-PF − DR"),
                            ("UI SVGP-PF", "DR", "UI SVGP-PF − DR"), ("UI paper PF", "DI paper PF", "UI − DI (paper PF)"),
                            ("DI SVGP-PF", "DI paper PF", "DI SVGP-PF − DI paper PF"),
                            ("UI SVGP-PF", "UI paper PF", "UI SVGP-PF − UI paper PF")):
            dx = self.paired_difference("rmse_xyz", first, second)
            dh = self.paired_difference("rmse_heading", first, second)
            if math.isfinite(dx[0]):
                lines.append(f"Paired {label}: RMSE_xyz {format_mean_ci(*dx, 3)} m, RMSE_θ {format_mean_ci(*dh, 4)} rad "
                             "(negative = the first better).")
        lines.append("")
        return "\n".join(lines)

    def to_csv(self) -> str:
        """One line per method: means and CI half-widths (m, rad, deg)."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["method", "n_runs", "rmse_xyz_m_mean", "rmse_xyz_m_ci95", "rmse_heading_rad_mean",
                    "rmse_heading_rad_ci95", "rmse_heading_deg_mean", "rmse_heading_deg_ci95",
                    "final_error_m_mean", "final_error_m_ci95", "coverage95_mean", "coverage95_ci95",
                    "nees_mean", "nees_ci95"])
        for m in self.methods():
            n = sum(1 for r in self.runs if r["method"] == m)
            a, b, c = self.stats(m, "rmse_xyz"), self.stats(m, "rmse_heading"), self.stats(m, "final_error")
            cv, ne = self.stats(m, "coverage95"), self.stats(m, "nees")
            w.writerow([m, n] + [f"{v:.6g}" for v in (*a, *b, math.degrees(b[0]), math.degrees(b[1]), *c, *cv, *ne)])
        return buf.getvalue()

    def save(self, out_dir: str | Path) -> list[Path]:
        """Write table2.md, table2.csv and table2.json (all runs) into ``out_dir``."""
        out = ensure_output_dir(out_dir)
        files = [out / "table2.md", out / "table2.csv", out / "table2.json"]
        texts = [self.to_markdown(), self.to_csv(), json.dumps({
            "runs": [{k: v for k, v in r.items() if not k.startswith("_")} for r in self.runs],
            "settings": asdict(self.settings), "tuning": self.tuning, "config": self.config,
            "settings_by_likelihood": {k: asdict(v) for k, v in self.settings_by_likelihood.items()},
            "seconds": self.seconds,
        }, indent=1, allow_nan=True)]
        for p, text in zip(files, texts):
            write_text(p, text, force=True, what="table file")
        return files


def calibrated_filename(kind: str, yaw_noise: float, seed: int) -> str:
    """File name of a calibrated map inside ``<out>/maps`` (next to ``map_filename``'s raw one)."""
    return map_filename(kind, yaw_noise, seed).replace(".map", "_calibrated.map")


def source_config(from_dir: str | Path) -> tuple[dict[str, Any], Path]:
    """``(config, file)``: the ``{"survey", "centre_extent", ...}`` config of a folder whose maps ``table2``
    reuses and the file it came from: a ``table1`` output (its ``table1.json``) or an earlier ``table2``
    run that trained its maps (its ``table2.json``).

    Neither file is a ``FileNotFoundError`` naming both; a ``table2.json`` without the survey or the
    centre extent is a ``ValueError``.
    """
    d = Path(from_dir)
    if (d / "table1.json").exists():
        return Table1Result.load(d).config, d / "table1.json"
    p = d / "table2.json"
    if not p.exists():
        raise FileNotFoundError(f"{d} has neither table1.json nor table2.json: pass the output folder of "
                                "`auvgp table1` or of an `auvgp table2` run that trained its maps")
    try:
        cfg = json.loads(read_text(p))["config"]
        if not isinstance(cfg.get("survey"), dict) or cfg.get("centre_extent") is None:
            raise KeyError("survey or centre_extent")
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"{p} is not a table2 result with a survey and a centre extent ({exc}); pass a folder "
                         "written by `auvgp table2`") from None
    return dict(cfg), p


def _load_or_train_maps(from_dir: str | Path | None, terrain: Terrain, survey: SurveyOptions, train_config: TrainConfig,
                        map_seeds: Sequence[int], yaw_noise: float, out: Path | None,
                        progress: bool, calibrate: bool = True, calibrate_on_centre: bool = False,
                        source_centre: Sequence[float] | None = None) -> tuple[MapPairs, MapPairs, list[float]]:
    """``(raw map pairs, calibrated map pairs, centre extent)`` by seed: read from ``from_dir`` (a
    ``source_config`` folder, whose recorded centre extent is ``source_centre``) or trained here.
    Trained here with ``calibrate``: every 4th survey line held out and each map calibrated on them
    (and on the survey's centre lines with ``calibrate_on_centre``;
    ``auvgp_env.experiments.calibrated_maps``); read from a folder: the ``*_calibrated.map`` files
    next to the raw ones when present. Seeds without calibrated maps are absent from the second
    dict (their correlated rows use the raw maps)."""
    maps: MapPairs = {}
    cal_maps: MapPairs = {}
    centre = None if source_centre is None else [float(v) for v in source_centre]
    if from_dir is not None:
        for s in map_seeds:
            pair = []
            for kind in ("di", "ui"):
                p = Path(from_dir) / "maps" / map_filename(kind, yaw_noise, s)
                if not p.exists():
                    raise FileNotFoundError(
                        f"{p} not found: the run in {from_dir} has no {kind.upper()} map for yaw noise "
                        f"{yaw_noise:g} rad/s and seed {s}; rerun table1 with that noise level and seed")
                pair.append(SVGPMap.load(p))
            maps[int(s)] = (pair[0], pair[1])
            cpaths = [Path(from_dir) / "maps" / calibrated_filename(kind, yaw_noise, s) for kind in ("di", "ui")]
            if all(cp.exists() for cp in cpaths):
                cal_maps[int(s)] = (SVGPMap.load(cpaths[0]), SVGPMap.load(cpaths[1]))
        if centre is None:  # a table1 folder written before the geometry was recorded
            centre = list(simulate_survey_data(terrain, yaw_noise, int(map_seeds[0]), survey).centre_extent)
    else:
        for s in map_seeds:
            t0 = time.perf_counter()
            data = simulate_survey_data(terrain, yaw_noise, int(s), survey)
            centre = list(data.centre_extent)
            cfg_s = replace(train_config, seed=int(s))
            if calibrate:
                (di, ui), cal_pair, _ = train_calibrated_pair(data, cfg_s, calibrate_on_centre=calibrate_on_centre)
                cal_maps[int(s)] = cal_pair
            else:
                di, ui = train_pair(data, cfg_s, progress=False)
            if out is not None:
                (out / "maps").mkdir(exist_ok=True)
                di.save(out / "maps" / map_filename("di", yaw_noise, s))
                ui.save(out / "maps" / map_filename("ui", yaw_noise, s))
                if calibrate:
                    cal_maps[int(s)][0].save(out / "maps" / calibrated_filename("di", yaw_noise, s))
                    cal_maps[int(s)][1].save(out / "maps" / calibrated_filename("ui", yaw_noise, s))
            maps[int(s)] = (di, ui)
            if progress:
                print(f"[table2] trained DI/UI maps of seed {s} in {time.perf_counter() - t0:.1f} s", flush=True)
    if centre is None:
        raise ValueError("could not determine the centre (validation) extent of the survey")
    return maps, cal_maps, [float(v) for v in centre]


def _tune(map_seeds: list[int], preds: dict[tuple[Any, ...], MapPredictor], transects: Callable[[], list[Mission]],
          seeds: list[int], settings: PFSettings, candidates: tuple[Sequence[float], Sequence[float], Sequence[float]],
          start: StartError, progress: bool,
          min_coverage: float = MIN_TUNING_COVERAGE) -> tuple[PFSettings, dict[str, float], dict[str, float]]:
    """The combination of ``candidates`` with the lowest mean RMSE_xyz over DI and UI maps among those
    whose mean 95 % coverage is at least ``min_coverage`` → ``(settings, tuning, coverage)``.

    ``candidates``: sqrt(Q_z) (m), yaw (rad/√s) and x/y (m/√s) process-noise values; an empty one
    keeps the value of ``settings``; the Cartesian product is tried on the tuning ``transects()``
    (simulated only when something is tuned) with filter ``seeds`` and ``settings.likelihood``.
    ``tuning``: candidate key → mean tuning RMSE_xyz (m); ``coverage``: key → mean 95 % coverage.
    When no candidate reaches ``min_coverage`` (an overconfident filter, e.g. the paper's
    likelihood), the one with the highest coverage is kept and a line says so: a lower RMSE
    bought with a filter that does not know its error is not a better filter.
    """
    tune_q, tune_yaw, tune_xy = candidates
    grid_axes = {
        "measurement_noise_std": [float(v) for v in tune_q] or [settings.measurement_noise_std],
        "yaw_noise": [float(v) for v in tune_yaw] or [settings.yaw_noise],
        "xy_noise": [float(v) for v in tune_xy] or [settings.xy_noise],
    }
    tuned_axes = [k for k, v in grid_axes.items() if len(v) > 1 or (k == "measurement_noise_std" and tune_q)]
    tuning: dict[str, float] = {}
    coverage: dict[str, float] = {}
    if not tuned_axes:
        return settings, tuning, coverage
    missions = transects()
    cands: dict[str, PFSettings] = {}
    for q, yw, xyn in itertools.product(*grid_axes.values()):
        cand = replace(settings, measurement_noise_std=q, yaw_noise=yw, xy_noise=xyn)
        cand.validate()
        # Only the measurement noise tuned: the key is its value (m), as the table prints it.
        key = f"{q:g}" if tuned_axes == ["measurement_noise_std"] else (
            f"sqrt_Qz={q:g} m, yaw={yw:g} rad/sqrt(s), xy={xyn:g} m/sqrt(s)")
        rows = [r for r in _run_all(map_seeds, preds, missions, seeds, cand, start)
                if r["method"] in PF_METHODS.values()]
        tuning[key] = float(np.mean([r["rmse_xyz"] for r in rows]))
        coverage[key] = float(np.mean([r["coverage95"] for r in rows]))
        cands[key] = cand
        if progress:
            print(f"[table2] tuning {settings.likelihood} {key}: mean RMSE_xyz over DI+UI {tuning[key]:.3f} m, "
                  f"95 % coverage {coverage[key]:.2f}", flush=True)
    best_key, reached = _pick_candidate({k: {"rmse_xyz": tuning[k], "coverage95": coverage[k]} for k in tuning},
                                        "rmse", min_coverage)
    if progress:
        why = "" if reached else f" (no candidate reached {min_coverage:.0%} coverage: the most consistent one)"
        print(f"[table2] tuned {settings.likelihood}: {best_key}{why} (kept for DI and UI)", flush=True)
    return cands[best_key], tuning, coverage


def _correlated_key(preds: dict[tuple[Any, ...], MapPredictor], ms: int, kind: str) -> tuple[Any, ...]:
    """The key of the predictor the correlated rows of (map seed, kind) fly on: calibrated when there is one."""
    return (ms, kind, "calibrated") if (ms, kind, "calibrated") in preds else (ms, kind)


def _with_scales(preds: dict[tuple[Any, ...], MapPredictor], map_seeds: Sequence[int],
                 scales: dict[str, float]) -> dict[tuple[Any, ...], MapPredictor]:
    """``preds`` with the correlated rows' predictor of every map seed and kind error-scaled by
    ``scales[kind]`` (``maps.calibration.with_error_scale``; the paper rows' maps unchanged)."""
    return {**preds, **{(ms, kind, "calibrated"): with_error_scale(preds[_correlated_key(preds, ms, kind)], k)
                        for ms in map_seeds for kind, k in scales.items()}}


def _checked_scales(candidates: Sequence[float]) -> list[float]:
    """The map error scale candidates as floats; ValueError unless each is finite and > 0."""
    ks = [float(v) for v in candidates]
    for k in ks:
        if not (math.isfinite(k) and k > 0):
            raise ValueError(f"map error scale candidates must be finite and > 0, got {k}")
    return ks


def _tune_map_error_scale(map_seeds: list[int], preds: dict[tuple[Any, ...], MapPredictor],
                          missions: list[Mission], seeds: list[int], settings: PFSettings,
                          candidates: Sequence[float], start: StartError, progress: bool,
                          min_coverage: float = MIN_TUNING_COVERAGE,
                          rule: str = "rmse") -> tuple[dict[str, float], dict[str, Any]]:
    """The map error scale of the correlated rows, chosen per map kind on the tuning ``missions``.

    For every candidate ``k`` (> 0) the correlated filter (``settings``, already tuned) flies on
    every map's predictor with its error scaled by ``k`` (``maps.calibration.with_error_scale``);
    per kind, the ``k`` that ``rule`` picks (:func:`_pick_candidate`: ``"rmse"``, the lowest mean
    RMSE_xyz; ``"coverage"``, the coverage nearest 0.95; ``"band"``, the lowest RMSE with coverage
    ≤ 0.99 too) among those whose mean 95 % coverage is at least ``min_coverage`` is kept, else
    the most consistent one, as in :func:`_tune`. Each run
    depends on its own map only, so one pass per ``k`` serves both kinds.
    → ``({"DI": k, "UI": k}, {kind: {str(k): {"rmse_xyz": m, "coverage95": c}}})``.
    """
    ks = _checked_scales(candidates)
    scores: dict[str, dict[str, dict[str, float]]] = {"DI": {}, "UI": {}}
    for k in ks:
        rows = _run_all(map_seeds, _with_scales(preds, map_seeds, {"DI": k, "UI": k}), missions, seeds, settings,
                        start)
        for kind in ("DI", "UI"):
            rs = [r for r in rows if r["method"] == PF_METHODS[(kind, "correlated")]]
            scores[kind][f"{k:g}"] = {"rmse_xyz": float(np.mean([r["rmse_xyz"] for r in rs])),
                                      "coverage95": float(np.mean([r["coverage95"] for r in rs]))}
            if progress:
                sc = scores[kind][f"{k:g}"]
                print(f"[table2] tuning the map error scale of {kind} maps, k = {k:g}: mean RMSE_xyz "
                      f"{sc['rmse_xyz']:.3f} m, 95 % coverage {sc['coverage95']:.2f}", flush=True)
    chosen: dict[str, float] = {}
    for kind, by_k in scores.items():
        best, reached = _pick_candidate(by_k, rule, min_coverage)
        chosen[kind] = float(best)
        if progress:
            why = "" if reached else f" (no candidate reached {min_coverage:.0%} coverage: the most consistent one)"
            print(f"[table2] tuned the map error scale of {kind} maps: k = {best}{why}", flush=True)
    return chosen, scores


def _checked_rule(rule: str) -> None:
    """ValueError unless ``rule`` is one of ``SCALE_RULES``."""
    if rule not in SCALE_RULES:
        raise ValueError(f"map_error_scale_rule must be one of {list(SCALE_RULES)}, got {rule!r}")


def _pick_candidate(by_k: dict[str, dict[str, float]], rule: str = "rmse",
                    min_coverage: float = MIN_TUNING_COVERAGE) -> tuple[str, bool]:
    """``(chosen key, whether any candidate reached min_coverage)`` among ``{k: {"rmse_xyz", "coverage95"}}``:
    the one selection rule of the noise tuning (:func:`_tune`, always ``"rmse"``) and the map error scale's.

    Only candidates with coverage ≥ ``min_coverage`` are eligible (none: the most consistent one).
    ``"rmse"``: the lowest RMSE. ``"coverage"``: the coverage nearest :data:`COVERAGE_TARGET`
    (distances compared at the 0.01 the coverage is reported to), ties broken by the lower RMSE —
    for a user who wants the filter's ellipse to mean what it says more than the last metre.
    ``"band"``: the lowest RMSE among those whose coverage is also ≤ :data:`MAX_TUNING_COVERAGE`
    (a consistent filter's band from both sides); when none is, the ``"rmse"`` choice.
    """
    _checked_rule(rule)
    ok = [key for key, sc in by_k.items() if sc["coverage95"] >= min_coverage]
    if not ok:
        return max(by_k, key=lambda key: by_k[key]["coverage95"]), False
    if rule == "band":
        ok = [key for key in ok if by_k[key]["coverage95"] <= MAX_TUNING_COVERAGE] or ok
    if rule in ("rmse", "band"):
        return min(ok, key=lambda key: by_k[key]["rmse_xyz"]), True
    return min(ok, key=lambda key: (round(abs(by_k[key]["coverage95"] - COVERAGE_TARGET), 2),
                                    by_k[key]["rmse_xyz"])), True


def _seeds(n_or_list: int | Sequence[int]) -> list[int]:
    """``0 … n−1`` for a count, else the given seeds."""
    return list(range(int(n_or_list))) if isinstance(n_or_list, (int, np.integer)) else [int(s) for s in n_or_list]


def _checked_inputs(settings: PFSettings, map_seeds: int | Sequence[int], pf_seeds: int | Sequence[int],
                    init_offset: float) -> tuple[list[int], list[int]]:
    """ValueError on bad settings, seeds or offset (m); else the map and filter seed lists."""
    settings.validate()
    ms_list, pf_list = _seeds(map_seeds), _seeds(pf_seeds)
    if not ms_list or not pf_list:
        raise ValueError("map_seeds and pf_seeds must be positive counts or non-empty lists")
    if not (math.isfinite(init_offset) and init_offset >= 0):
        raise ValueError(f"init_offset must be a distance >= 0 (m), got {init_offset}")
    return ms_list, pf_list


def table2(
    from_dir: str | Path | None = None,
    survey: SurveyOptions | None = None,
    train_config: TrainConfig | None = None,
    map_seeds: int | Sequence[int] = 5,
    pf_seeds: int | Sequence[int] = 3,
    yaw_noise: float = 1e-3,
    length_m: float = 500.0,
    init_offset: float = 20.0,
    init_error: str = "offset",
    settings: PFSettings | None = None,
    likelihoods: Sequence[str] = ("paper", "correlated"),
    calibrate: bool = True,
    calibrate_on_centre: bool = False,
    tune_measurement_noise: Sequence[float] = (),
    tune_yaw_noise: Sequence[float] = (),
    tune_xy_noise: Sequence[float] = (),
    tune_map_error_scale: Sequence[float] = (),
    map_error_scale_rule: str = "rmse",
    tune_seeds: int = 1,
    out_dir: str | Path | None = None,
    figures: bool = True,
    progress: bool = True,
) -> Table2Result:
    """Run Table II (see module docstring).

    Args:
        from_dir: a folder whose maps (and terrain/survey settings) are reused: a ``table1`` output or an
            earlier ``table2`` run that trained its maps (``source_config``);
            None trains the maps here with ``survey`` and ``train_config``.
        survey: the survey settings (ignored with ``from_dir``: read from its table1.json or table2.json).
        train_config: the training settings when training here.
        map_seeds: number of survey seeds (0 … n−1) or explicit seeds: one DI/UI map pair each.
        pf_seeds: number of filter seeds (0 … n−1) or explicit seeds; seed r sets the transect's
            DR/sonar noise, the initial-offset direction and the filter's randomness.
        yaw_noise: DR yaw-rate noise of the surveys and the transect (rad/s; paper 1e-3).
        length_m: transect length (m; capped at 90 % of the centre diagonal).
        init_offset: distance of the initial estimate from the true start (m; paper ~20).
        init_error: ``"offset"`` (the paper's: ``init_offset`` m in a seeded random direction) or
            ``"prior"`` (an x, y error drawn from the filter's initial cloud, the x, y std of
            ``settings.initial_cloud_std()``,
            for tuning and evaluation alike; :class:`StartError`): a consistency check, since a fixed
            offset inside the cloud is covered by its ellipse whatever the filter does next.
        settings: filter settings; ``tune_measurement_noise`` overrides its measurement noise.
        likelihoods: the filter likelihoods with rows in the table (``agents.pf_agent.LIKELIHOODS``;
            ``settings.likelihood`` is overridden per row), each tuned on its own. The paper's
            likelihood runs on the raw maps, the correlated one on the calibrated maps.
        calibrate: when training the maps here, hold out every 4th survey line and calibrate each
            map on them (``auvgp_env.experiments.calibrated_maps``); with ``from_dir``, calibrated
            maps are used when the folder has them (``*_calibrated.map``).
        calibrate_on_centre: calibrate each map on the survey's centre lines too (no map is trained
            on them): soundings across the area the transects fly, as a user would fly a few
            calibration lines over the area to be navigated. Needs maps trained here with ``calibrate``.
        tune_measurement_noise: candidate sqrt(Q_z) values (m).
        tune_yaw_noise: candidate yaw process-noise stds (rad/√s).
        tune_xy_noise: candidate x/y process-noise stds (m/√s). The combination (Cartesian
            product) with the lowest mean RMSE_xyz over the DI and UI maps together, on
            ``tune_seeds`` separate transects/filter seeds, is used for both maps; a combination
            whose 95 % coverage is below ``MIN_TUNING_COVERAGE`` is never chosen while another
            reaches it.
        tune_map_error_scale: candidate map error scales (> 0; ``maps.calibration.with_error_scale``)
            for the correlated rows, tuned after the noises and *per map kind* (the DI and UI maps'
            calibrations differ) on the same tuning transects with the same coverage rule; the
            paper's rows keep the map as it is. Empty: every map as calibrated (scale 1).
        map_error_scale_rule: how that scale is picked (``SCALE_RULES``): ``"rmse"`` (the lowest
            RMSE, as the other knobs), ``"coverage"`` (the 95 % coverage nearest 0.95, ties by
            RMSE) or ``"band"`` (the lowest RMSE with coverage ≤ ``MAX_TUNING_COVERAGE`` too, when
            any); all only among candidates with ≥ ``MIN_TUNING_COVERAGE`` coverage.
        out_dir: writes table2.md/.csv/.json and trajectory.png there.
        figures: write the trajectory figure (first map seed and filter seed).
        progress: print progress lines.
    """
    t_start = time.perf_counter()
    st = settings if settings is not None else PFSettings()
    ms_list, pf_list = _checked_inputs(st, map_seeds, pf_seeds, init_offset)
    cloud = st.initial_cloud_std()
    if init_error == "prior" and cloud[0] != cloud[1]:
        raise ValueError(f"init_error='prior' draws one x, y std from the filter's initial cloud, but its x and y stds "
                         f"differ ({cloud[0]:g}, {cloud[1]:g} m): give settings.initial_std equal x and y, or use "
                         "init_error='offset'")
    start_error = StartError(init_error, init_offset, float(cloud[0]))
    _checked_scales(tune_map_error_scale)  # before any map is trained
    _checked_rule(map_error_scale_rule)
    if calibrate_on_centre and (from_dir is not None or not calibrate):
        raise ValueError("calibrate_on_centre calibrates maps trained here: drop from_dir (--from) and keep "
                         "calibrate on (no --no-calibrate), or drop calibrate_on_centre (--calibrate-on-centre)")
    if from_dir is not None:
        source, source_file = source_config(from_dir)
        opts = SurveyOptions.from_dict(source["survey"])
        source_centre = source.get("centre_extent")
        if source_file.name == "table2.json" and out_dir is not None and \
                Path(out_dir).resolve() == Path(from_dir).resolve():
            raise ValueError(f"--out {out_dir} is the folder the maps are read from: its table files are inputs "
                             "of this run; write the new table to another folder")
    else:
        opts = survey if survey is not None else SurveyOptions()
        source_centre = None
    ter = build_terrain(opts)
    # The folder first (its parent must exist): a bad --out fails now, not after the runs.
    out = ensure_output_dir(out_dir) if out_dir is not None else None
    cfg = train_config if train_config is not None else TrainConfig()
    maps, cal_maps, centre = _load_or_train_maps(from_dir, ter, opts, cfg, ms_list, yaw_noise, out, progress,
                                                 calibrate=calibrate, calibrate_on_centre=calibrate_on_centre,
                                                 source_centre=source_centre)
    t0 = time.perf_counter()
    preds: dict[tuple[Any, ...], MapPredictor] = {
        (s, kind): make_predictor(st.predictor, m, resolution_m=st.raster_resolution)
        for s, pair in maps.items() for kind, m in zip(("DI", "UI"), pair)}
    preds.update({(s, kind, "calibrated"): make_predictor(st.predictor, m, resolution_m=st.raster_resolution)
                  for s, pair in cal_maps.items() for kind, m in zip(("DI", "UI"), pair)})
    if progress:
        print(f"[table2] {len(preds)} {st.predictor} predictors in {time.perf_counter() - t0:.1f} s", flush=True)
    tseeds = [TUNE_SEED_OFFSET + i for i in range(max(1, int(tune_seeds)))]
    tmissions: list[Mission] = []

    def transects() -> list[Mission]:  # simulated once, only if something is tuned
        if not tmissions:
            tmissions.extend(simulate_transects(ter, centre, opts, tseeds, length_m, yaw_noise))
        return tmissions

    by_lik: dict[str, PFSettings] = {}
    tuned: dict[str, Any] = {}
    for lik in likelihoods:
        # The paper's rows are the paper's filter: its likelihood and one update per ping.
        base_lik = replace(st, likelihood=lik, progressive=st.progressive and lik != "paper")
        s_lik, rm, cv = _tune(list(maps), preds, transects, tseeds, base_lik,
                              (tune_measurement_noise, tune_yaw_noise, tune_xy_noise), start_error, progress)
        by_lik[lik] = s_lik
        tuned[lik] = {"rmse_xyz": rm, "coverage95": cv}
    error_scale = {"DI": 1.0, "UI": 1.0}
    if tune_map_error_scale and "correlated" in by_lik:
        error_scale, tuned["correlated"]["map_error_scale"] = _tune_map_error_scale(
            list(maps), preds, transects(), tseeds, by_lik["correlated"], tune_map_error_scale, start_error, progress,
            rule=map_error_scale_rule)
        preds = _with_scales(preds, list(maps), error_scale)
    # The baseline's settings and tuning are the table's (the oracle row uses them too).
    base = "correlated" if "correlated" in by_lik else next(iter(by_lik))
    by_lik = {base: by_lik[base], **{k: v for k, v in by_lik.items() if k != base}}
    st, tuning = by_lik[base], tuned[base]["rmse_xyz"]
    t0 = time.perf_counter()
    missions = simulate_transects(ter, centre, opts, pf_list, length_m, yaw_noise)
    runs = _run_all(list(maps), preds, missions, pf_list, by_lik, start_error, oracle=GroundTruthPredictor(ter))
    if progress:
        print(f"[table2] {len(runs)} runs in {time.perf_counter() - t0:.1f} s", flush=True)
    start, heading, length = transect_geometry(centre, length_m)
    config = {
        "from_dir": str(from_dir) if from_dir is not None else None,
        "survey": opts.to_dict(),
        "train": asdict(cfg) if from_dir is None else "from table1",
        "map_seeds": ms_list, "pf_seeds": pf_list, "yaw_noise": float(yaw_noise),
        "transect": {"start_xy": start.tolist(), "heading_rad": heading, "length_m": length,
                     "n_pings": int(missions[0].n_pings), "seed": f"{TRANSECT_SEED_OFFSET} + filter seed"},
        "init_offset_m": float(init_offset), "init_error": init_error,
        "init_error_std_m": start_error.std_m if init_error == "prior" else None, "centre_extent": centre, "tuning_seeds": tseeds if tuning else [],
        "likelihoods": list(by_lik), "tuning_by_likelihood": tuned, "min_tuning_coverage": MIN_TUNING_COVERAGE,
        "calibrated_map_seeds": sorted(cal_maps),
        "calibrate_on_centre": bool(calibrate_on_centre),
        "map_error_scale": error_scale,
        "map_error_scale_rule": map_error_scale_rule,
        "max_tuning_coverage": MAX_TUNING_COVERAGE if map_error_scale_rule == "band" else None,
        "calibration": {str(s): {k: m.metadata.get("calibration", {}) for k, m in zip(("di", "ui"), pair)}
                        for s, pair in cal_maps.items()},
    }
    res = Table2Result(runs, st, tuning, config, time.perf_counter() - t_start, settings_by_likelihood=by_lik)
    if out is not None:
        res.save(out)
        if figures:
            trajectory_figure_from_runs(res.runs, maps, out / "trajectory.png")
    return res


# ---------------------------------------------------------------------------------------------- CLI
def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``auvgp table2``."""
    parser.add_argument("--from", dest="from_dir", default=None,
                        help="reuse the maps and terrain/survey settings of an `auvgp table1` output folder, or of an "
                        "`auvgp table2` run that trained its maps (its maps/ and table2.json)")
    add_survey_arguments(parser)
    add_train_arguments(parser)
    parser.add_argument("--yaw-noise", type=float, default=1e-3, help="DR yaw-rate noise of the maps' surveys and the transect (rad/s)")
    parser.add_argument("--seeds", type=int, default=5, help="map pairs (survey seeds 0..N-1)")
    parser.add_argument("--pf-seeds", type=int, default=3, help="filter seeds per map pair (0..N-1); each also draws a new transect")
    parser.add_argument("--length", type=float, default=500.0, help="transect length over the centre (m)")
    parser.add_argument("--init-offset", type=float, default=20.0, help="initial estimate's distance from the true start (m)")
    parser.add_argument("--init-error", choices=INIT_ERRORS, default="offset",
                        help="offset: the paper's fixed --init-offset in a random direction; prior: an x, y error drawn "
                        "from the filter's initial cloud (--init-std), a consistency check from the first ping")
    d = PFSettings()
    parser.add_argument("--particles", type=int, default=d.particles, help="particles J")
    parser.add_argument("--measurement-noise", type=float, nargs="+", default=[d.measurement_noise_std],
                        help="sqrt(Q_z), std of a beam's depth (m); several values: tuned on separate seeds, one kept for both maps")
    parser.add_argument("--tune-seeds", type=int, default=1, help="filter seeds (separate transects) used for tuning")
    parser.add_argument("--pf-beams", type=int, default=d.beams_per_ping, help="beams per ping used in each PF update")
    parser.add_argument("--xy-noise", type=float, nargs="+", default=[d.xy_noise],
                        help="x/y process noise std (m/sqrt(s)); several values: tuned jointly with the others")
    parser.add_argument("--yaw-process-noise", type=float, nargs="+", default=[d.yaw_noise],
                        help="yaw process noise std (rad/sqrt(s)); several values: tuned jointly with the others")
    parser.add_argument("--init-std", type=float, default=d.init_std, help="initial particle spread in x and y (m)")
    parser.add_argument("--depth-bias-std", type=float, default=d.depth_bias_std,
                        help="std of a per-ping depth offset integrated out of the likelihood (m; 0 = the paper's)")
    parser.add_argument("--no-calibrate", action="store_true",
                        help="train the maps on every training line (no held-out lines, no calibration)")
    parser.add_argument("--likelihoods", nargs="+", choices=LIKELIHOODS, default=list(LIKELIHOODS),
                        help="filter likelihoods with rows in the table: correlated (the baseline) and/or paper")
    parser.add_argument("--model-error-std", type=float, default=None, metavar="M",
                        help="correlated likelihood: std of the map's correlated model error (m); default: from the map")
    parser.add_argument("--error-correlation", type=float, default=None, metavar="M",
                        help="correlated likelihood: correlation length of the map error (m); default: from the map")
    parser.add_argument("--calibrate-on-centre", action="store_true",
                        help="calibrate each map on the survey's centre lines too (never trained on), "
                        "i.e. on soundings across the area the transects fly")
    parser.add_argument("--tune-map-error-scale", type=float, nargs="+", default=[], metavar="K",
                        help="candidate map error scales (> 0) for the correlated rows, tuned per map kind after the "
                        "noises on the tuning seeds (default: none, every map as calibrated)")
    parser.add_argument("--map-error-scale-rule", choices=SCALE_RULES, default="rmse",
                        help="how --tune-map-error-scale picks: the lowest RMSE, the 95 %% coverage nearest 0.95, "
                        "or the lowest RMSE among candidates with <= 99 %% coverage too (band; when any) "
                        "(all among candidates with >= 80 %% coverage)")
    parser.add_argument("--predictor", choices=predictor_names(), default=d.predictor, help="map query path")
    parser.add_argument("--resampler", choices=resampler_names(), default=d.resampler,
                        help="particle resampling scheme (the paper's: residual)")
    parser.add_argument("--raster-resolution", type=float, default=d.raster_resolution, help="raster grid spacing (m)")
    parser.add_argument("--no-figures", action="store_true", help="skip the trajectory figure")
    parser.add_argument("--out", required=True, help="output folder: table2.md/.csv/.json, trajectory.png")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def cli_main(args: argparse.Namespace) -> int:
    """Run Table II, print it and write the files."""
    for name in ("seeds", "pf_seeds", "particles"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.from_dir is not None and not Path(args.from_dir).is_dir():
        raise FileNotFoundError(f"--from folder not found: {args.from_dir}")
    st = PFSettings(particles=args.particles, measurement_noise_std=args.measurement_noise[0],
                    beams_per_ping=args.pf_beams, xy_noise=args.xy_noise[0], yaw_noise=args.yaw_process_noise[0],
                    init_std=args.init_std, resampler=args.resampler, predictor=args.predictor,
                    raster_resolution=args.raster_resolution,
                    depth_bias_std=args.depth_bias_std, model_error_std=args.model_error_std,
                    error_correlation_m=args.error_correlation)
    res = table2(
        from_dir=args.from_dir, survey=survey_from_args(args), train_config=train_config_from_args(args),
        map_seeds=args.seeds, pf_seeds=args.pf_seeds, yaw_noise=args.yaw_noise, length_m=args.length,
        init_offset=args.init_offset, init_error=args.init_error, settings=st, likelihoods=tuple(args.likelihoods),
        calibrate=not args.no_calibrate, calibrate_on_centre=args.calibrate_on_centre,
        map_error_scale_rule=args.map_error_scale_rule,
        tune_measurement_noise=args.measurement_noise if len(args.measurement_noise) > 1 else (),
        tune_yaw_noise=args.yaw_process_noise if len(args.yaw_process_noise) > 1 else (),
        tune_xy_noise=args.xy_noise if len(args.xy_noise) > 1 else (),
        tune_map_error_scale=tuple(args.tune_map_error_scale),
        tune_seeds=args.tune_seeds, out_dir=args.out, figures=not args.no_figures, progress=not args.quiet,
    )
    print(res.to_markdown())
    if res.tuning:
        st = res.settings
        print(f"tuned over {len(res.tuning)} settings -> sqrt(Q_z) {st.measurement_noise_std:g} m, yaw process noise "
              f"{st.yaw_noise:g} rad/sqrt(s), xy process noise {st.xy_noise:g} m/sqrt(s)")
    if args.tune_map_error_scale:
        k = res.config.get("map_error_scale", {})
        print(f"tuned map error scale of the correlated rows: DI {k.get('DI', 1.0):g}, UI {k.get('UI', 1.0):g}")
    print(f"wrote {Path(args.out) / 'table2.md'}, table2.csv, table2.json ({res.seconds:.1f} s)", file=sys.stderr)
    return 0
