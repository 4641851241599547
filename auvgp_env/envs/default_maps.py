"""The bundled default DI and UI maps of the embedded default terrain; ``auvgp default-maps``.

The environments need a map. So that ``gym.make("auvgp_env/TerrainLocalization-v0")`` works on a
fresh install with no training, two small SVGP maps ship in ``auvgp_env/data/``:
``default_di.map`` (deterministic inputs) and ``default_ui.map`` (uncertain inputs). They are
made reproducibly by :func:`build_default_maps`, following the paper's protocol (Sec. V) at a
small scale:

1. the default survey (``simulate_survey`` over ``make_terrain("default")``, seeded, DR yaw-rate
   noise 1e-3 rad/s, a reduced swath of ``n_beams`` beams so the files stay small),
2. ``propagate_mission`` over the whole mission (the EKF needs the uninterrupted odometry),
3. the beams of the outer (training) loops only: DR-georeferenced points for DI, the sigma-point
   means and ``Sigma_xy`` for UI. Every ``holdout_every``-th straight survey line of that section
   is held out (``maps.survey_lines``, the split of ``train-map --holdout-lines``); the rest is
   evenly thinned to ``max_points``,
4. ``maps.train.train_map`` with ``num_inducing`` inducing points (S = 400, k-means initialised,
   natural-gradient variational updates, 400 steps, float32, one torch thread), same seed for both,
5. calibration on the held-out lines (``maps.calibrate.calibrate_map``, as ``auvgp calibrate-map``
   does: a variance scale and, when it lowers the AIC, a correlated model-error variance), stored
   in ``metadata["calibration"]`` so that every predictor of the map applies it,
6. ``SVGPMap.save``.

The unseen centre of the survey is therefore where the maps are most uncertain, as in the paper.
The calibration scores held-out soundings against the map's own learned noise (calibrate-map's
default): the correlated filter adds that noise back as white noise plus model error, so a fit
against the sonar's noise would count it twice.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from numpy.typing import NDArray

from auvgp_env.sim.mission import SECTION_OUTER, Mission
from auvgp_env.sim.navigation import SurveyPlatform
from auvgp_env.sim.simulate import simulate_survey
from auvgp_env.sim.sonar import SonarConfig
from auvgp_env.sim.terrain import Terrain
from auvgp_env.sim.terrain_gen import make_terrain
from auvgp_env.uncertainty.inputs import UncertainInputs
from auvgp_env.uncertainty.propagate import propagate_mission
from maps.calibrate import calibrate_map, calibrated_copy
from maps.survey_lines import heldout_pings, holdout_record
from maps.svgp_map import SVGPMap
from maps.train import TrainConfig, train_map

__all__ = [
    "DefaultMapsConfig",
    "default_map_path",
    "build_default_maps",
    "recipe_survey",
    "add_cli_arguments",
    "cli_main",
    "MAP_KINDS",
]

MAP_KINDS = ("di", "ui")
TRAIN_ON = ("outer", "all")


def _data_dir() -> Path:
    """Directory of the bundled data files (inside the installed package)."""
    return Path(str(resources.files("auvgp_env") / "data"))


def default_map_path(kind: str = "ui") -> Path:
    """Path of the bundled default map of ``kind`` ``"di"`` or ``"ui"`` (may not exist before generation)."""
    if kind not in MAP_KINDS:
        raise ValueError(f"map kind must be 'di' or 'ui', got {kind!r}")
    return _data_dir() / f"default_{kind}.map"


@dataclass(frozen=True)
class DefaultMapsConfig:
    """Settings of :func:`build_default_maps` (defaults make the shipped files).

    Attributes:
        terrain_seed: seed of the default procedural terrain.
        survey_seed: seed of the survey noise streams.
        yaw_rate_std: DR iid yaw-rate noise std (rad/s), the paper's middle level.
        n_beams: MBES beams per ping in the survey.
        max_points: training beams kept (evenly thinned by index).
        num_inducing: S, inducing points.
        max_steps: training steps (Adam, lr 0.1, minibatches of ``batch_size``).
        batch_size: minibatch size m.
        dtype: training dtype; float32 makes files half the size.
        seed: training seed (the same for DI and UI).
        optimizer: ``"ngd"`` (natural gradients for the variational distribution: converges in
            far fewer steps than the paper's Adam, which matters for a budget of ~2 minutes) or ``"adam"``.
        ngd_lr: NGD step size.
        inducing_init: ``"kmeans"`` (spreads S over the data) or ``"random"`` (paper).
        use_stopping: stop early on the ExpMA criterion (False: exactly ``max_steps``).
        holdout_every: hold out every K-th straight survey line of the training section and
            calibrate the maps on them (``train-map --holdout-lines K``); 0 = train on all, no calibration.
        model_error: ``calibrate-map --model-error``: ``"auto"`` (model-error term when the AIC
            prefers it), ``"none"`` (variance scale only), ``"white"`` or ``"correlated"``.
        platform: the survey platform (``auvgp_env.sim.navigation``): ``"auv"`` (the AUV's own
            dead-reckoned survey, the paper's and the bundled maps'), ``"vessel"`` (a surface vessel
            with GNSS) or ``"auv_usbl"`` (an AUV tied to USBL fixes): registered prior maps.
        train_on: ``"outer"`` (the paper: the outer loops, the centre left unseen) or ``"all"``
            (both sections, as a prior map of the whole surveyed area); held-out lines are taken
            from the same part.
    """

    terrain_seed: int = 0
    survey_seed: int = 0
    yaw_rate_std: float = 1e-3
    n_beams: int = 32
    max_points: int = 40000
    num_inducing: int = 400
    max_steps: int = 400
    batch_size: int = 2000
    dtype: str = "float32"
    seed: int = 0
    optimizer: str = "ngd"
    ngd_lr: float = 0.1
    inducing_init: str = "kmeans"
    use_stopping: bool = False
    holdout_every: int = 4
    model_error: str = "auto"
    platform: str = "auv"
    train_on: str = "outer"

    def __post_init__(self) -> None:
        SurveyPlatform(self.platform)  # a clear error naming the valid platforms
        if self.train_on not in TRAIN_ON:
            raise ValueError(f"train_on must be one of {', '.join(TRAIN_ON)}, got {self.train_on!r}")


def build_default_maps(
    out_dir: str | os.PathLike[str] | None = None,
    config: DefaultMapsConfig = DefaultMapsConfig(),
    kinds: tuple[str, ...] = MAP_KINDS,
    progress: bool = False,
    terrain: str = "default",
) -> dict[str, Path]:
    """Simulate, propagate, train and save the default maps; returns ``{kind: path}``.

    ``out_dir`` defaults to the package's ``data`` directory. Same config → identical files.
    ``terrain``: the generator family (``auvgp_env.sim.terrain_gen``) of the seabed, seed
    ``config.terrain_seed``; another family than ``"default"`` gives that seabed's maps by the same
    recipe (``auvgp_env.experiments.split_maps``: the RL splits' per-terrain maps).
    """
    for k in kinds:
        if k not in MAP_KINDS:
            raise ValueError(f"map kind must be 'di' or 'ui', got {k!r}")
    out = Path(out_dir) if out_dir is not None else _data_dir()
    out.mkdir(parents=True, exist_ok=True)
    seabed = make_terrain(terrain, seed=config.terrain_seed)
    mission = recipe_survey(config, seabed, progress)
    ui = propagate_mission(mission)
    rows, held_rows, holdout = _split_rows(mission, ui, config)
    paths: dict[str, Path] = {}
    provenance: dict[str, Any] = {
        "default_maps_config": asdict(config),
        "terrain": {"name": terrain, "seed": config.terrain_seed, "extent": list(seabed.extent)},
        "mission_pings": mission.n_pings,
        "n_training_beams": int(rows.size),
        "n_heldout_beams": int(held_rows.size),
    }
    threads = torch.get_num_threads()
    # One thread: the same files whatever the core count, and fair to shared CPUs. Not the same bits on another
    # CPU model (its BLAS kernels round differently): the shipped files are the reference, not a rebuild.
    torch.set_num_threads(1)
    try:
        for kind in kinds:
            paths[kind] = _train_one(kind, ui, rows, held_rows, holdout, config, out, provenance, seabed.extent,
                                     progress)
    finally:
        torch.set_num_threads(threads)
    return paths


def recipe_survey(config: DefaultMapsConfig, seabed: Terrain, progress: bool = False) -> Mission:
    """The survey the maps of ``config`` are made from, over ``seabed``: its training section is the
    outer loops, or every ping with ``train_on="all"`` (held-out lines are then taken from all of it)."""
    mission = simulate_survey(
        seabed, seed=config.survey_seed, yaw_rate_std=config.yaw_rate_std,
        sonar=SonarConfig(n_beams=config.n_beams), progress=progress,
        platform=SurveyPlatform(config.platform),
    )
    if config.train_on == "all":
        mission = dataclasses.replace(mission, section=np.full(mission.n_pings, SECTION_OUTER, dtype=mission.section.dtype))
    return mission


def _split_rows(mission: Mission, ui: UncertainInputs, config: DefaultMapsConfig
                ) -> tuple[NDArray[np.int64], NDArray[np.int64], dict[str, Any] | None]:
    """UI rows (beams) to train on (thinned to ``max_points``), held-out rows, and the holdout record.

    The training section's beams, minus those of every ``holdout_every``-th straight line
    (``maps.survey_lines``, as ``train-map --holdout-lines``). The held-out rows are all kept:
    the calibration costs one prediction per sounding, and its fit is better with more lines' worth.
    """
    train_pings, _ = mission.split()
    held_ping = np.zeros(mission.n_pings, dtype=bool)
    holdout: dict[str, Any] | None = None
    lines = held_ids = None
    if config.holdout_every:
        lines, held_ids, held_ping = heldout_pings(mission, config.holdout_every)
    rows = np.flatnonzero(train_pings[ui.ping_index] & ~held_ping[ui.ping_index])
    held_rows = np.flatnonzero(train_pings[ui.ping_index] & held_ping[ui.ping_index])
    if rows.size > config.max_points:
        rows = rows[np.round(np.linspace(0, rows.size - 1, config.max_points)).astype(np.int64)]
    if lines is not None and held_ids is not None:
        holdout = holdout_record(mission, "", lines, held_ids, config.holdout_every, int(rows.size),
                                 int(held_rows.size))
        # The survey is simulated in memory: no file to name (an absolute path would also make the
        # bundled files depend on the working directory); the command that writes the same mission.
        holdout["mission"] = (f"in memory; the same as auvgp simulate --beams {config.n_beams} --seed "
                              f"{config.survey_seed} --yaw-noise {config.yaw_rate_std:g}")
    return rows, held_rows, holdout


def _train_one(kind: str, ui: UncertainInputs, rows: NDArray[np.int64], held_rows: NDArray[np.int64],
               holdout: dict[str, Any] | None, config: DefaultMapsConfig, out: Path,
               provenance: dict[str, Any], extent: Sequence[float], progress: bool) -> Path:
    """Train, calibrate on the held-out lines (if any) and save one default map."""
    mode: Literal["di", "ui"] = "di" if kind == "di" else "ui"
    tc = TrainConfig(
        mode=mode, num_inducing=config.num_inducing, batch_size=config.batch_size,
        max_steps=config.max_steps, seed=config.seed, dtype=config.dtype,  # type: ignore[arg-type]
        optimizer=config.optimizer, ngd_lr=config.ngd_lr, inducing_init=config.inducing_init,  # type: ignore[arg-type]
        use_stopping=config.use_stopping,
    )
    # DI: the DR-georeferenced beams; UI: the sigma-point means (what each map is trained on).
    pts = ui.dr_points if kind == "di" else ui.mean
    cov = None if kind == "di" else ui.cov_xy[rows]
    m = train_map(pts[rows, :2], pts[rows, 2], cov, tc, progress=progress)
    # Keep the map's extent the whole surveyed square: the environments use it as "the map".
    m.metadata["extent"] = [float(v) for v in extent]
    m.metadata["default_map"] = provenance
    m.metadata.pop("elbo_trace", None)  # keeps the shipped files small
    m.metadata.pop("wall_s", None)  # the only field that differs between two runs of the same config
    if holdout is not None and held_rows.size:
        m.metadata["holdout"] = holdout
        lines = _line_of_rows(ui, held_rows, holdout)
        cal, report = calibrate_map(m, pts[held_rows, :2], pts[held_rows, 2], lines,
                                    model_error=config.model_error)  # type: ignore[arg-type]
        m = calibrated_copy(m, cal, report)
    p = out / f"default_{kind}.map"
    m.save(p)
    return p


def _line_of_rows(ui: UncertainInputs, rows: NDArray[np.int64], holdout: dict[str, Any]) -> NDArray[np.int64]:
    """Survey-line id of each held-out UI row (from the record's ping ranges; a handful of lines)."""
    ping = ui.ping_index[rows]
    lid = np.full(rows.size, -1, dtype=np.int64)
    for i, (first, last) in zip(holdout["line_ids"], holdout["ping_ranges"]):
        lid[(ping >= first) & (ping <= last)] = int(i)
    return lid


# ---------------------------------------------------------------------- CLI
def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``auvgp default-maps``."""
    d = DefaultMapsConfig()
    parser.add_argument("--out-dir", default=None,
                        help="output directory (default: the installed package's auvgp_env/data)")
    parser.add_argument("--kinds", nargs="+", choices=MAP_KINDS, default=list(MAP_KINDS),
                        help="which maps to build: di (deterministic inputs), ui (uncertain inputs)")
    parser.add_argument("--num-inducing", type=int, default=d.num_inducing, help="inducing points S (count)")
    parser.add_argument("--max-steps", type=int, default=d.max_steps, help="training steps (count)")
    parser.add_argument("--max-points", type=int, default=d.max_points, help="training beams kept (count)")
    parser.add_argument("--beams", type=int, default=d.n_beams, help="MBES beams per ping of the survey (count)")
    parser.add_argument("--yaw-noise", type=float, default=d.yaw_rate_std, help="DR iid yaw-rate noise std (rad/s)")
    parser.add_argument("--seed", type=int, default=d.seed, help="training seed (survey and terrain seeds stay 0)")
    parser.add_argument("--holdout-lines", type=int, default=d.holdout_every, metavar="K",
                        help="hold out every K-th straight survey line and calibrate the maps on them "
                             "(as train-map --holdout-lines K + calibrate-map); 0: train on all, no calibration")
    parser.add_argument("--progress", action="store_true", help="show progress bars")


def _calibration_line(path: Path) -> str:
    """``"; held-out lines: within 1σ 0.31 → 0.65, ..."`` for a calibrated map file, else ``""``."""
    cal = SVGPMap.load(path).metadata.get("calibration")
    if not cal:
        return ""
    r = cal["report"]
    b, a = r["before"], r["after"]
    return (f"; held-out lines: within 1σ {b['within_1sigma']:.3f} → {a['within_1sigma']:.3f}, "
            f"2σ {b['within_2sigma']:.3f} → {a['within_2sigma']:.3f} (s = {cal['variance_scale']:.3g}, "
            f"τ² = {cal['model_error_var_m2']:.3g} m²)")


def cli_main(args: argparse.Namespace) -> int:
    """Run ``auvgp default-maps``."""
    cfg = DefaultMapsConfig(
        n_beams=args.beams, max_points=args.max_points, num_inducing=args.num_inducing,
        max_steps=args.max_steps, yaw_rate_std=args.yaw_noise, seed=args.seed, holdout_every=args.holdout_lines,
    )
    t0 = time.perf_counter()
    paths = build_default_maps(args.out_dir, cfg, tuple(args.kinds), progress=args.progress)
    for kind, p in paths.items():
        print(f"wrote {kind.upper()} map {p} ({p.stat().st_size / 1024:.0f} KiB){_calibration_line(p)}")
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0
