"""``auvgp demo`` (``make demo``): the whole method, end to end, on the embedded default terrain.

Stages, each printed with its wall time (and a progress bar where one helps):

1. terrain: ``make_terrain("default")`` (through ``auvgp_env.experiments.table1.build_terrain``);
2. survey + uncertain inputs: the paper's lawnmower survey (outer loops = training, centre =
   unseen) with DR yaw-rate noise 1e-3 rad/s, then the EKF + sigma-point propagation of every
   beam (``auvgp_env.experiments.table1.simulate_survey_data``);
3. maps: a DI and a UI SVGP map on the training beams (``auvgp_env.experiments.table1.train_pair``), saved
   under ``<out>/maps`` with the names ``auvgp table1`` uses;
4. Table I: reconstruction/prediction consistency errors, steps, Tr(K_ss)
   (``auvgp_env.experiments.table1.evaluate_pair``, ``Table1Result``) and the map figures;
5. Table II: the SVGP-PF on both maps and dead reckoning over straight transects across the
   unseen centre (``auvgp_env.experiments.table2.table2`` reading the maps of stage 3) and the track figure;
6. environments: a few steps of each Gymnasium environment on the demo's own UI map with its
   baseline agent (SVGP-PF through ``EstimateToAction``, ``FilterTuningEnv.baseline_action``,
   ``ActiveLocalizationEnv.straight_action``);
7. ``<out>/report.md`` with both tables, the figures, the stage timings and every parameter,
   with each reduction against the paper stated.

Sizes: ``tiny`` (seconds; the test), ``small`` (default; a few minutes on two cores),
``full`` (the paper's training settings; long on a CPU). ``--inducing/--steps/--beams``
override the preset.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import shlex
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "DemoConfig",
    "DemoResult",
    "PRESETS",
    "preset",
    "run_demo",
    "add_cli_arguments",
    "config_from_args",
    "cli_main",
]

YAW_NOISE = 1e-3  # rad/s: the paper's middle DR disruption level, used for maps and transects alike


@dataclass(frozen=True)
class DemoConfig:
    """Every setting of the demo (m, s, rad; counts are counts).

    Attributes:
        size: preset name this config came from (``tiny``/``small``/``full``, ``custom`` after overrides).
        terrain_size_m: ``(sx, sy)`` of the default procedural terrain (m); None = its 1000 × 1000 m.
        terrain_resolution_m: terrain grid spacing (m); None = the generator's 2 m.
        n_beams: MBES beams per ping in the simulated survey and transects.
        yaw_noise: DR iid yaw-rate noise std (rad/s).
        num_inducing: S, inducing points per map.
        max_steps: optimisation steps per map (the cap when ``use_stopping``).
        batch_size: m, minibatch size (points per step).
        optimizer: ``"ngd"`` (natural gradients for q(u), converges in far fewer steps) or ``"adam"`` (paper).
        inducing_init: ``"kmeans"`` or ``"random"`` (paper).
        dtype: ``"float32"`` or ``"float64"`` training precision.
        use_stopping: stop on the paper's ExpMA criterion before ``max_steps``.
        grid: side of the Table I evaluation grid (cells; paper 100).
        pf_seeds: filter seeds (each also draws a new transect) for Table II.
        particles: J, SVGP-PF particles (paper 60).
        pf_beams: beams per ping used in each PF update.
        transect_length_m: Table II transect length over the centre (m; paper ~500).
        init_offset_m: initial estimate's distance from the true start (m; paper ~20).
        measurement_noise: candidate sqrt(Q_z) (m); several → tuned on a separate seed, one kept for both maps.
        raster_resolution_m: grid spacing of the PF's raster map predictor (m).
        env_steps: steps of each Gymnasium environment (0 = skip).
        env_mission_length_m: transect length of TerrainLocalization/FilterTuning episodes (m).
        threads: torch CPU threads.
    """

    size: str = "small"
    # 600 m: the survey takes ~1.6 h instead of ~3.5 h over 1 km², so the DR drift at 1e-3 rad/s
    # (DR point-cloud error ~2.5 m, the paper's 2.35 m) leaves maps the filter can use; over the
    # full 1 km² the drift reaches ~50 m and the filter diverges on either map (see the report).
    terrain_size_m: tuple[float, float] | None = (600.0, 600.0)
    terrain_resolution_m: float | None = None
    n_beams: int = 32
    yaw_noise: float = YAW_NOISE
    num_inducing: int = 256
    max_steps: int = 300
    batch_size: int = 2000
    optimizer: str = "ngd"
    inducing_init: str = "kmeans"
    dtype: str = "float32"
    use_stopping: bool = False
    grid: int = 100
    pf_seeds: int = 5
    particles: int = 60
    pf_beams: int = 32
    transect_length_m: float = 500.0
    init_offset_m: float = 20.0
    measurement_noise: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    raster_resolution_m: float = 2.0
    env_steps: int = 50
    env_mission_length_m: float = 300.0
    threads: int = 1

    def validate(self) -> None:
        """ValueError naming the first bad setting and its allowed range."""
        for name in ("n_beams", "num_inducing", "max_steps", "batch_size", "pf_seeds", "particles", "pf_beams",
                     "threads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if int(self.grid) < 2:
            raise ValueError(f"grid must be >= 2 cells per side, got {self.grid}")
        if int(self.env_steps) < 0:
            raise ValueError(f"env_steps must be >= 0 (0 skips the environments), got {self.env_steps}")
        for name in ("transect_length_m", "raster_resolution_m", "env_mission_length_m"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive distance (m), got {v}")
        for name in ("yaw_noise", "init_offset_m"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if not self.measurement_noise or not all(math.isfinite(q) and q > 0 for q in self.measurement_noise):
            raise ValueError(f"measurement_noise must be one or more positive stds (m), got {self.measurement_noise}")
        self.train_config(0).validate()

    def survey(self) -> Any:
        """The ``auvgp_env.experiments.table1.SurveyOptions`` of the demo's survey (the default terrain)."""
        from auvgp_env.experiments.survey import SurveyOptions

        return SurveyOptions(terrain="default", terrain_seed=0, terrain_size_m=self.terrain_size_m,
                             terrain_resolution_m=self.terrain_resolution_m, n_beams=int(self.n_beams))

    def train_config(self, seed: int) -> Any:
        """The ``maps.train.TrainConfig`` of both maps (the mode is set per map by ``train_pair``)."""
        from maps.train import TrainConfig

        return TrainConfig(num_inducing=int(self.num_inducing), max_steps=int(self.max_steps),
                           batch_size=int(self.batch_size), optimizer=self.optimizer,  # type: ignore[arg-type]
                           inducing_init=self.inducing_init, dtype=self.dtype,  # type: ignore[arg-type]
                           use_stopping=bool(self.use_stopping), seed=int(seed))

    def pf_settings(self) -> Any:
        """The ``auvgp_env.experiments.table2.PFSettings`` of Table II (first measurement-noise candidate)."""
        from agents.pf_agent import PFSettings

        return PFSettings(particles=int(self.particles), measurement_noise_std=float(self.measurement_noise[0]),
                          beams_per_ping=int(self.pf_beams), raster_resolution=float(self.raster_resolution_m))


PRESETS: dict[str, DemoConfig] = {
    # Seconds: a 300 m square at 4 m, 8 beams, S = 16, 30 steps (the end-to-end test).
    "tiny": DemoConfig(size="tiny", terrain_size_m=(300.0, 300.0), terrain_resolution_m=4.0, n_beams=8,
                       num_inducing=16, max_steps=30, batch_size=256, grid=30, pf_seeds=1, particles=30,
                       pf_beams=8, transect_length_m=200.0, measurement_noise=(0.5,), env_steps=5,
                       env_mission_length_m=150.0),
    # About a minute on two shared cores: a 600 m square of the default seabed, reduced map and swath.
    "small": DemoConfig(size="small"),
    # The paper's training settings (S = 1000, m = 4000, Adam 0.1, random init, ExpMA stopping, float64).
    "full": DemoConfig(size="full", terrain_size_m=None, n_beams=64, num_inducing=1000, max_steps=10000, batch_size=4000,
                       optimizer="adam", inducing_init="random", dtype="float64", use_stopping=True,
                       pf_seeds=5, pf_beams=64, env_steps=200),
}


def preset(size: str, **overrides: Any) -> DemoConfig:
    """The preset ``size`` with ``overrides`` (None values ignored); ``size`` becomes ``custom`` if any apply."""
    if size not in PRESETS:
        raise ValueError(f"unknown demo size {size!r}; choose one of {sorted(PRESETS)}")
    base = PRESETS[size]
    changed = {k: v for k, v in overrides.items() if v is not None and getattr(base, k) != v}
    cfg = replace(base, **changed, size=f"{size}+custom" if changed else size) if changed else base
    cfg.validate()
    return cfg


@dataclass
class DemoResult:
    """What ``run_demo`` produced.

    Attributes:
        config: the :class:`DemoConfig` run.
        seed: the demo seed (survey, training, first filter seed, environments).
        table1: the ``auvgp_env.experiments.table1.Table1Result`` (one row: yaw noise 1e-3, this seed).
        table2: the ``auvgp_env.experiments.table2.Table2Result``.
        envs: one dict per environment run (id, agent, steps, rewards, errors, seconds).
        timings: stage name → wall time (s), in order.
        files: name → path of every file written.
        report: path of ``report.md``.
        numerical_warnings: GPyTorch ``NumericalWarning``s caught (negative predictive variances
            rounded up to 1e-6 by GPyTorch), counted instead of printed.
        seconds: total wall time (s).
        command: the command line quoted in the report.
    """

    config: DemoConfig
    seed: int
    table1: Any
    table2: Any
    envs: list[dict[str, Any]] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)
    report: Path | None = None
    numerical_warnings: int = 0
    seconds: float = 0.0
    command: str = ""


class _Stages:
    """Times named stages and prints one line per stage (start and end)."""

    def __init__(self, log: Callable[[str], None], total: int) -> None:
        self.log = log
        self.total = total
        self.timings: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        i = len(self.timings) + 1
        self.log(f"[demo] {i}/{self.total} {name} ...")
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dt = time.perf_counter() - t0
            self.timings[name] = dt
            self.log(f"[demo] {i}/{self.total} {name}: {dt:.1f} s")


def _save_terrain_npz(terrain: Any, path: Path) -> Path:
    """Write ``terrain`` as the ``.npz`` grid ``auvgp_env.sim.terrain_io`` reads (z, x, y in m) for the envs."""
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, z=np.asarray(terrain.z), x=np.asarray(terrain.x), y=np.asarray(terrain.y))
    return path


def _means_figure(grids: dict[str, Any], extent: Any, centre_extent: Any, path: Path) -> Path:
    """DI and UI posterior means (shared depth scale) and both consistency-error maps (m)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from maps.figures import DEPTH_CMAP, ERROR_CMAP, save_figure

    def rng(*arrs: Any) -> tuple[float, float]:
        v = np.concatenate([np.asarray(a, dtype=np.float64).ravel() for a in arrs])
        v = v[np.isfinite(v)]
        return (float(v.min()), float(v.max())) if v.size else (0.0, 1.0)

    dlo, dhi = rng(grids["truth"], grids["mean_di"], grids["mean_ui"])
    _, ehi = rng(grids["error_di"], grids["error_ui"])
    panels = [("true seabed on the evaluation grid", grids["truth"], DEPTH_CMAP, dlo, dhi, "depth z (m)"),
              ("DI SVGP posterior mean", grids["mean_di"], DEPTH_CMAP, dlo, dhi, "depth z (m)"),
              ("UI SVGP posterior mean", grids["mean_ui"], DEPTH_CMAP, dlo, dhi, "depth z (m)"),
              ("consistency error, DI mean vs GT", grids["error_di"], ERROR_CMAP, 0.0, max(ehi, 1e-6), "error (m)"),
              ("consistency error, UI mean vs GT", grids["error_ui"], ERROR_CMAP, 0.0, max(ehi, 1e-6), "error (m)")]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.0 * len(panels), 3.9), dpi=80)
    x0, x1, y0, y1 = (float(v) for v in centre_extent)
    for ax, (title, img, cmap, lo, hi, label) in zip(axes, panels):
        im = ax.imshow(np.asarray(img), origin="lower", extent=tuple(extent), cmap=cmap, vmin=lo, vmax=hi,
                       interpolation="nearest")
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="w", lw=0.8, ls="--")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x east (m)", fontsize=8)
        ax.set_ylabel("y north (m)", fontsize=8)
        ax.tick_params(labelsize=7)
        cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
        cb.set_label(label, fontsize=8)
        cb.ax.tick_params(labelsize=7)
    fig.suptitle("DI vs UI maps (dashed: the unseen centre)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def _env_frames_figure(frames: list[tuple[str, Any]], path: Path) -> Path:
    """The last rendered frame of each environment side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from maps.figures import save_figure

    fig, axes = plt.subplots(1, len(frames), figsize=(4.8 * len(frames), 4.2), dpi=80, squeeze=False)
    for ax, (title, img) in zip(axes[0], frames):
        ax.imshow(img)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    return save_figure(fig, path)


def _run_envs(cfg: DemoConfig, seed: int, map_path: Path, terrain_arg: str, measurement_noise: float,
              progress: bool) -> tuple[list[dict[str, Any]], list[tuple[str, Any]]]:
    """A few steps of each environment with its baseline agent on the demo's UI map → (rows, frames)."""
    import gymnasium as gym
    from tqdm.auto import tqdm

    import auvgp_env  # noqa: F401  (registers the ids)
    from auvgp_env.envs.active_localization import ActiveLocalizationEnv
    from auvgp_env.envs.filter_tuning import FilterTuningEnv
    from auvgp_env.envs.terrain_localization import EstimateToAction

    n = int(cfg.env_steps)
    common = dict(map_path=str(map_path), terrain=terrain_arg, terrain_seed=0, n_particles=int(cfg.particles),
                  beams_per_ping=int(cfg.pf_beams), raster_resolution_m=float(cfg.raster_resolution_m),
                  init_offset_m=float(cfg.init_offset_m), yaw_rate_std=float(cfg.yaw_noise),
                  measurement_noise_std=float(measurement_noise), episode_steps=n, max_episode_steps=n,
                  render_mode="rgb_array")
    specs = [
        ("auvgp_env/TerrainLocalization-v0", "SVGP-PF via EstimateToAction", {"mission_length_m": cfg.env_mission_length_m}),
        ("auvgp_env/FilterTuning-v0", "baseline_action() (the paper's filter)", {"mission_length_m": cfg.env_mission_length_m}),
        ("auvgp_env/ActiveLocalization-v0", "straight_action() (straight line)", {}),
    ]
    rows: list[dict[str, Any]] = []
    frames: list[tuple[str, Any]] = []
    for env_id, agent_name, extra in specs:
        t0 = time.perf_counter()
        env = gym.make(env_id, **common, **extra)
        try:
            obs, info = env.reset(seed=int(seed))
            if env_id.endswith("TerrainLocalization-v0"):
                policy = EstimateToAction.svgp_pf(env)
                policy.reset(obs, info)
                act: Callable[[Any], Any] = policy.act
            elif env_id.endswith("FilterTuning-v0"):
                a = FilterTuningEnv.baseline_action()
                act = lambda _obs, a=a: a  # noqa: E731
            else:
                a = ActiveLocalizationEnv.straight_action()
                act = lambda _obs, a=a: a  # noqa: E731
            rewards: list[float] = []
            pos_err: list[float] = []
            dr_err: list[float] = []
            reason = "step budget"
            bar = tqdm(total=n, desc=env_id.split("/")[1], unit="step", disable=not progress, leave=True,
                       dynamic_ncols=True)
            for _ in range(n):
                obs, reward, terminated, truncated, info = env.step(act(obs))
                rewards.append(float(reward))
                pos_err.append(float(info.get("position_error", float("nan"))))
                dr_err.append(float(info.get("dr_position_error", float("nan"))))
                bar.update(1)
                if terminated or truncated:
                    reason = "terminated (left the map)" if terminated else "truncated (mission/step budget)"
                    break
            bar.close()
            frames.append((f"{env_id.split('/')[1]}, step {len(rewards)}", env.render()))
        finally:
            env.close()
        rows.append({
            "env": env_id, "agent": agent_name, "steps": len(rewards), "end": reason,
            "return": float(np.sum(rewards)), "mean_reward": float(np.mean(rewards)) if rewards else float("nan"),
            "final_position_error_m": pos_err[-1] if pos_err else float("nan"),
            "final_dr_position_error_m": dr_err[-1] if dr_err else float("nan"),
            "seconds": time.perf_counter() - t0,
        })
    return rows, frames


def run_demo(config: DemoConfig | None = None, out_dir: str | Path = "demo_out", seed: int = 0, envs: bool = True,
             progress: bool = True, log: Callable[[str], None] | None = None,
             command: str | None = None) -> DemoResult:
    """Run the demo (module docstring) and write ``<out_dir>/report.md`` with tables and figures.

    Args:
        config: settings (default the ``small`` preset).
        out_dir: output folder (created; files of an earlier run with the same names are replaced).
        seed: seeds the survey's DR/sonar noise, both maps' training, the first filter seed
            (seeds ``seed … seed + pf_seeds − 1``) and the environments' resets.
        envs: run the Gymnasium environments stage.
        progress: tqdm progress bars (training steps, environment steps).
        log: where stage lines go (default: print to stdout, flushed).
        command: the command line quoted in the report (default: a ``run_demo(...)`` call).
    """
    cfg = config if config is not None else PRESETS["small"]
    cfg.validate()
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    say = log if log is not None else (lambda s: print(s, flush=True))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    do_envs = bool(envs) and cfg.env_steps > 0
    stage = _Stages(say, 6 if do_envs else 5)

    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(int(cfg.threads))
    from gpytorch.utils.warnings import NumericalWarning

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")  # every occurrence, so the count below is a true count
            res = _pipeline(cfg, out, seed, do_envs, progress, say, stage)
    finally:
        torch.set_num_threads(threads)
    # GPyTorch's rounding of tiny negative variances is counted; anything else is shown once.
    shown: set[tuple[Any, ...]] = set()
    for w in caught:
        if issubclass(w.category, NumericalWarning):
            res.numerical_warnings += 1
            continue
        key = (w.category, str(w.message), w.filename, w.lineno)
        if key not in shown:
            shown.add(key)
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    res.command = command if command is not None else f"run_demo(size={cfg.size!r}, seed={seed})"
    t0 = time.perf_counter()
    res.seconds = t0 - t_start
    _write_report(res, out)
    res.files["report.md"] = out / "report.md"
    res.report = out / "report.md"
    say(f"[demo] wrote {res.report} in {time.perf_counter() - t0:.1f} s")
    res.seconds = time.perf_counter() - t_start
    return res


def _pipeline(cfg: DemoConfig, out: Path, seed: int, do_envs: bool, progress: bool, say: Callable[[str], None],
              stage: _Stages) -> DemoResult:
    """Stages 1-6 (see the module docstring); the report is written by the caller."""
    from auvgp_env.experiments.survey import build_terrain, simulate_survey_data
    from auvgp_env.experiments.table1 import evaluate_pair, map_filename, train_pair
    from auvgp_env.experiments.table1_result import Table1Result
    from auvgp_env.experiments.table2 import table2
    from maps.figures import table1_figures

    opts = cfg.survey()
    files: dict[str, Path] = {}
    with stage("terrain (embedded default seabed)"):
        terrain = build_terrain(opts)
        say(f"       {terrain.name}: extent {tuple(round(v, 1) for v in terrain.extent)} m, grid {terrain.shape}, "
            f"depth {terrain.depth_range[0]:.1f} … {terrain.depth_range[1]:.1f} m")
    with stage(f"simulate survey (DR yaw noise {cfg.yaw_noise:g} rad/s) + propagate uncertain inputs"):
        data = simulate_survey_data(terrain, cfg.yaw_noise, seed, opts)
        say(f"       {data.mission.n_pings} pings, {int(data.train.sum())} training beams (outer loops), "
            f"{int((~data.train).sum())} unseen centre beams, max DR drift {float(data.mission.dr_drift().max()):.1f} m")
    with stage(f"train DI and UI SVGP maps (S={cfg.num_inducing}, {cfg.max_steps} steps)"):
        di, ui = train_pair(data, cfg.train_config(seed), progress=progress)
        (out / "maps").mkdir(parents=True, exist_ok=True)
        map_files: dict[str, dict[str, dict[str, str]]] = {}
        for kind, m in (("di", di), ("ui", ui)):
            p = out / "maps" / map_filename(kind, cfg.yaw_noise, seed)
            m.save(p)
            files[f"{kind}_map"] = p
            map_files[kind] = {f"{cfg.yaw_noise:g}": {str(seed): str(p.relative_to(out))}}
        say(f"       DI {di.metadata.get('steps')} steps in {di.metadata.get('wall_s', float('nan')):.1f} s, "
            f"UI {ui.metadata.get('steps')} steps in {ui.metadata.get('wall_s', float('nan')):.1f} s")
    with stage("evaluate both maps (Table I) + map figures"):
        row, grids = evaluate_pair(data, terrain, di, ui, grid=int(cfg.grid), seed=seed)
        row = {"yaw_noise": float(cfg.yaw_noise), "seed": float(seed), **row}
        tag = f"yaw{cfg.yaw_noise:g}_seed{seed}"
        figs = table1_figures(data, grids, out, tag=tag)
        files["fig_maps"], files["fig_variance"] = figs[0], figs[1]
        files["fig_means"] = _means_figure(grids, data.extent, data.centre_extent, out / f"means_{tag}.png")
        t1 = Table1Result(
            rows=[row], yaw_noises=[float(cfg.yaw_noise)],
            config={"survey": opts.to_dict(),
                    "train": {k: v for k, v in asdict(cfg.train_config(seed)).items() if k not in ("mode", "seed")},
                    "train_seed": "= survey seed", "grid": int(cfg.grid), "seeds": [seed],
                    "extent": list(data.extent), "centre_extent": list(data.centre_extent),
                    "figures": [str(p) for p in figs], "made_by": "auvgp demo"},
            map_files=map_files, seconds=float(sum(stage.timings.values())),
        )
        for p in t1.save(out):
            files[p.name] = p
    with stage(f"localize over the unseen centre: SVGP-PF on DI and UI maps + DR (Table II, {cfg.pf_seeds} seed(s))"):
        tune = tuple(float(q) for q in cfg.measurement_noise) if len(cfg.measurement_noise) > 1 else ()
        # Reads the maps and the geometry just written, exactly as `auvgp table2 --from <out>` would.
        t2 = table2(from_dir=out, map_seeds=[seed], pf_seeds=list(range(seed, seed + int(cfg.pf_seeds))),
                    yaw_noise=float(cfg.yaw_noise), length_m=float(cfg.transect_length_m),
                    init_offset=float(cfg.init_offset_m), settings=cfg.pf_settings(), tune_measurement_noise=tune,
                    out_dir=out, figures=True, progress=progress)
        for name in ("table2.md", "table2.csv", "table2.json", "trajectory.png"):
            files[name] = out / name
    env_rows: list[dict[str, Any]] = []
    if do_envs:
        with stage(f"Gymnasium environments ({cfg.env_steps} steps each, baseline agents, demo UI map)"):
            if cfg.terrain_size_m is None and cfg.terrain_resolution_m is None:
                terrain_arg = "default"
            else:  # a resized default terrain has no name the envs know: hand them the grid itself
                terrain_arg = str(_save_terrain_npz(terrain, out / "terrain.npz").resolve())
                files["terrain.npz"] = Path(terrain_arg)
            env_rows, frames = _run_envs(cfg, seed, files["ui_map"].resolve(), terrain_arg,
                                         t2.settings.measurement_noise_std, progress)
            for r in env_rows:
                say(f"       {r['env']}: {r['steps']} steps, return {r['return']:.1f}, final position error "
                    f"{r['final_position_error_m']:.1f} m ({r['seconds']:.1f} s)")
            files["fig_envs"] = _env_frames_figure(frames, out / "environments.png")
    return DemoResult(config=cfg, seed=seed, table1=t1, table2=t2, envs=env_rows, files=files,
                      timings=dict(stage.timings))


# ---------------------------------------------------------------------------------------------- report
_PAPER = {
    "area": "≈1.4 km² real survey (Hugin AUV, EM2040 MBES)",
    "beams": "4.04 M beams (2.65 M training)",
    "num_inducing": "1000", "batch_size": "4000", "optimizer": "Adam, lr 0.1", "inducing_init": "random",
    "max_steps": "until the ExpMA criterion", "dtype": "float64 (GPU)",
    "seeds": "several DR corruptions per noise level", "noise": "0, 1e-3, 2e-3 rad/s",
    "particles": "60", "transect": "≈500 m", "pf_runs": "several",
}


def _param_rows(res: DemoResult) -> list[list[Any]]:
    c = res.config
    d = res.table1.rows[0]
    t2cfg = res.table2.config
    area = (f"{c.terrain_size_m[0]:g} × {c.terrain_size_m[1]:g} m" if c.terrain_size_m else "1000 × 1000 m")
    res_m = f"{c.terrain_resolution_m:g} m" if c.terrain_resolution_m else "2 m"
    pf = res.table2.settings
    tc = c.train_config(res.seed)
    stop = "ExpMA criterion, cap " if c.use_stopping else "fixed "
    return [
        ["terrain", f"embedded default (`make_terrain('default')`), {area} at {res_m}", _PAPER["area"]],
        ["MBES beams per ping", c.n_beams, "EM2040 full swath"],
        ["beams (training / unseen centre)", f"{int(d['n_train_beams'])} / {int(d['n_centre_beams'])}", _PAPER["beams"]],
        ["DR yaw-rate noise (rad/s)", f"{c.yaw_noise:g}", _PAPER["noise"]],
        ["largest DR drift over the survey (m)", f"{d['dr_drift_max_m']:.1f}", "not stated"],
        ["survey seeds (Table I rows)", f"1 (seed {res.seed})", _PAPER["seeds"]],
        ["inducing points S", c.num_inducing, _PAPER["num_inducing"]],
        ["minibatch m", c.batch_size, _PAPER["batch_size"]],
        ["optimiser", (f"NGD for q(u) (step {tc.ngd_lr:g}), Adam lr {tc.lr:g} for the rest" if c.optimizer == "ngd"
                       else f"Adam, lr {tc.lr:g}"), _PAPER["optimizer"]],
        ["inducing init", c.inducing_init, _PAPER["inducing_init"]],
        ["learning steps", f"{stop}{c.max_steps}", _PAPER["max_steps"]],
        ["training precision", c.dtype, _PAPER["dtype"]],
        ["evaluation grid", f"{c.grid} × {c.grid}", "100 × 100"],
        ["PF particles J", pf.particles, _PAPER["particles"]],
        ["PF beams per update", pf.beams_per_ping, "full swath"],
        ["PF measurement noise sqrt(Q_z) (m)", f"{pf.measurement_noise_std:g}"
         + (f" (tuned over {', '.join(sorted(res.table2.tuning, key=float))} m)" if res.table2.tuning else ""),
         "not stated"],
        ["PF map query", f"{pf.predictor} grid at {pf.raster_resolution:g} m", "exact SVGP on the GPU"],
        ["transect", f"{t2cfg['transect']['length_m']:.0f} m over the centre, {t2cfg['transect']['n_pings']} pings",
         _PAPER["transect"]],
        ["initial offset (m)", f"{c.init_offset_m:g}", "≈20"],
        ["filter seeds (Table II runs per method)", c.pf_seeds, _PAPER["pf_runs"]],
        ["environment steps", c.env_steps if res.envs else "skipped", "—"],
        ["torch threads", c.threads, "—"],
    ]


def _reductions(res: DemoResult) -> list[str]:
    c = res.config
    out = ["a simulated survey of the embedded default seabed replaces the real Hugin survey; "
           f"{c.n_beams} beams per ping instead of the EM2040's full swath, so far fewer training beams"]
    if c.terrain_size_m:
        out.append(f"a smaller area: {c.terrain_size_m[0]:g} × {c.terrain_size_m[1]:g} m instead of ≈1.4 km²")
    if c.num_inducing < 1000:
        out.append(f"S = {c.num_inducing} inducing points instead of 1000: the maps are smoother than the paper's")
    if c.batch_size < 4000:
        out.append(f"minibatch m = {c.batch_size} instead of 4000")
    if not c.use_stopping:
        out.append(f"a fixed {c.max_steps} learning steps instead of training to the ExpMA criterion "
                   "(the 'Learning steps' column therefore shows the cap, not a convergence count)")
    if c.optimizer != "adam":
        out.append("natural-gradient updates of q(u) (converge in far fewer steps) instead of Adam for every parameter")
    if c.inducing_init != "random":
        out.append(f"{c.inducing_init} initial inducing locations instead of random ones")
    if c.dtype != "float64":
        out.append(f"{c.dtype} training")
    out.append("one survey seed and one noise level (1e-3 rad/s) instead of several seeds at 0, 1e-3 and 2e-3 rad/s: "
               "no confidence intervals in Table I")
    if c.grid < 100:
        out.append(f"a {c.grid} × {c.grid} evaluation grid instead of 100 × 100")
    if c.particles != 60:
        out.append(f"{c.particles} particles instead of 60")
    length = float(res.table2.config["transect"]["length_m"])
    if length < 450.0:
        out.append(f"a {length:.0f} m transect (capped at 90 % of the centre's diagonal) instead of ≈500 m")
    out.append(f"{c.pf_seeds} filter seed(s) over one map pair in Table II; the PF queries a "
               f"{c.raster_resolution_m:g} m raster of the map instead of the exact SVGP predictive")
    return out


def _summary(res: DemoResult) -> list[str]:
    """Plain statements read off this run's numbers (one seed: no significance claimed)."""
    r = res.table1.rows[0]

    def better(a: float, b: float) -> str:
        return "UI" if b < a else ("DI" if a < b else "neither")

    lines = [
        f"Reconstruction RMSE: DR point cloud {r['recon_dr_pcl']:.2f} m, DI map {r['recon_di']:.2f} m, "
        f"UI map {r['recon_ui']:.2f} m.",
        f"Prediction RMSE (paper's definition, full-cloud minus reconstruction error, so it can be negative): "
        f"DI {r['pred_di']:.2f} m, UI {r['pred_ui']:.2f} m (lower: {better(r['pred_di'], r['pred_ui'])}).",
        f"RMSE against the true seabed over the unseen centre: DI {r['gt_centre_di']:.2f} m, "
        f"UI {r['gt_centre_ui']:.2f} m (lower: {better(r['gt_centre_di'], r['gt_centre_ui'])}).",
    ]
    t2 = res.table2
    dr = t2.stats("DR", "rmse_xyz")[0]
    di = t2.stats("DI SVGP-PF", "rmse_xyz")[0]
    ui = t2.stats("UI SVGP-PF", "rmse_xyz")[0]
    verdict = ("both filters beat DR" if di < dr and ui < dr else "only the UI filter beats DR" if ui < dr
               else "only the DI filter beats DR" if di < dr else "neither filter beats DR on these maps")
    lines.append(f"Localization RMSE_xyz over the unseen centre: DR {dr:.2f} m, DI SVGP-PF {di:.2f} m, "
                 f"UI SVGP-PF {ui:.2f} m: {verdict}.")
    if any(x["method"] == "PF on true seabed" for x in t2.runs):
        gt = t2.stats("PF on true seabed", "rmse_xyz")[0]
        lines.append(f"The same filter on the exact seabed reaches {gt:.2f} m: the gap between that and the SVGP-PF "
                     "rows is what the maps cost, the gap between it and 0 is the filter's own limit on this transect.")
    lines.append("One survey seed and few filter seeds: differences of this size are within run-to-run spread "
                 "unless the confidence intervals in Table II say otherwise; `auvgp table1`/`table2` run the full protocol.")
    return lines


def _write_report(res: DemoResult, out: Path) -> None:
    from auvgp_env.experiments.report import Report, markdown_table

    c = res.config
    rep = Report("auvgp demo: SVGP maps with uncertain inputs and SVGP-PF localization")
    b = rep.section("What ran")
    b.append(f"`{res.command}` (preset `{c.size}`) in {res.seconds:.1f} s wall. One survey of the embedded default terrain with DR drift "
             f"(yaw-rate noise {c.yaw_noise:g} rad/s) → uncertain inputs of every beam → a DI and a UI SVGP map on "
             "the outer (training) loops → Table I → SVGP-PF localization on both maps and dead reckoning over "
             "straight transects across the unseen centre → Table II"
             + (" → a few steps of each Gymnasium environment." if res.envs else "."))
    b = rep.section("Summary")
    b.append("\n".join(f"- {line}" for line in _summary(res)))
    b = rep.section("Stage timings")
    b.append(markdown_table(["stage", "wall time (s)"], [[k, v] for k, v in res.timings.items()]
                            + [["total (`run_demo`, before writing this report)", res.seconds]], digits=1))
    b = rep.section("Table I: map reconstruction and prediction")
    b.append(res.table1.to_markdown())
    b.append("Reconstruction RMSE: consistency error against the ground-truth point cloud of the training beams; "
             "prediction RMSE: against the full GT point cloud minus the reconstruction error (the paper's "
             "definition). Tr(K_ss): prior kernel trace over the inducing points.")
    b.append(Report.image(res.files["fig_maps"], out, "a) ground truth, b) DR point cloud of the training beams, "
                          "c) UI posterior mean, d) consistency error of the UI map (paper Fig. 3)"))
    b.append(Report.image(res.files["fig_means"], out, "true seabed, DI and UI posterior means, consistency errors "
                          "of both maps"))
    b.append(Report.image(res.files["fig_variance"], out, "DI and UI posterior variance (paper Fig. 4; dashed: the "
                          "unseen centre)"))
    b = rep.section("Table II: localization over the unseen centre")
    b.append(res.table2.to_markdown())
    if res.table2.tuning:
        b.append("Measurement-noise tuning (mean RMSE_xyz over DI and UI on a separate seed, m): "
                 + ", ".join(f"{k} m → {v:.3f}" for k, v in res.table2.tuning.items()))
    b.append(Report.image(res.files["trajectory.png"], out, "GT (black), DR (red), SVGP-PF (green) and final PF 2σ "
                          "ellipse (blue) over the DI and UI map means (paper Fig. 6)"))
    if res.envs:
        b = rep.section("Gymnasium environments")
        b.append(markdown_table(
            ["environment", "baseline agent", "steps", "end", "return", "final position error (m)",
             "final DR position error (m)", "wall (s)"],
            [[r["env"], r["agent"], r["steps"], r["end"], r["return"], r["final_position_error_m"],
              r["final_dr_position_error_m"], r["seconds"]] for r in res.envs], digits=2))
        b.append("All three run on the demo's own UI map (`map_path`); rewards are minus the pose error "
                 "(m, heading weighted 10 m/rad). FilterTuning reports no DR error (nan).")
        b.append(Report.image(res.files["fig_envs"], out, "last rendered frame of each environment"))
    b = rep.section("Parameters (this run vs the paper)")
    b.append(markdown_table(["setting", "this run", "paper"], _param_rows(res), align_right=[False, False, False]))
    b = rep.section("Reductions against the paper")
    b.append("\n".join(f"- {r}" for r in _reductions(res)))
    fb = [k.upper() for k in ("di", "ui") if res.table1.rows[0].get(f"fallback_{k}", 0.0)]
    if fb:
        b.append(f"The float32 training of the {' and '.join(fb)} map broke down numerically and was redone in "
                 "float64 (`auvgp_env.experiments.table1`'s documented fallback).")
    if res.numerical_warnings:
        b.append(f"GPyTorch rounded tiny negative predictive variances up to 1e-6 in {res.numerical_warnings} "
                 "call(s) (`NumericalWarning`, counted here instead of printed).")
    b = rep.section("Files")
    b.append("\n".join(f"- `{Path(os.path.relpath(Path(p).resolve(), out.resolve())).as_posix()}`"
                       for p in list(res.files.values()) + [out / "report.md"]))
    b.append(f"Reproduce Table II from these maps: `auvgp table2 --from {out} --out {out}/table2_again`.")
    rep.save(out / "report.md")


# ---------------------------------------------------------------------------------------------- CLI
def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``auvgp demo``."""
    s = PRESETS["small"]
    parser.add_argument("--out", default="demo_out", help="output folder (report.md, tables, maps, figures)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the survey noise, the training, the first filter seed and the environments")
    parser.add_argument("--size", choices=sorted(PRESETS), default="small",
                        help="preset: tiny (seconds: 300 m square, 8 beams, S=16, 30 steps), small (about a minute: "
                             f"600 m square of the default seabed, {s.n_beams} beams, S={s.num_inducing}, "
                             f"{s.max_steps} NGD steps), full (the whole 1 km² default terrain and the paper's training: "
                             "S=1000, m=4000, Adam, ExpMA stopping; an hour or more on a CPU)")
    def per_preset(attr: str) -> str:
        return ", ".join(f"{k} {getattr(v, attr)}" for k, v in PRESETS.items())

    # SUPPRESS: an option left out keeps the preset's value (listed in the help instead of "None").
    parser.add_argument("--inducing", type=int, default=argparse.SUPPRESS,
                        help=f"inducing points S per map (count); default: the preset's ({per_preset('num_inducing')})")
    parser.add_argument("--steps", type=int, default=argparse.SUPPRESS,
                        help="learning steps per map (count; the cap under ExpMA stopping); default: the preset's "
                             f"({per_preset('max_steps')})")
    parser.add_argument("--beams", type=int, default=argparse.SUPPRESS,
                        help="MBES beams per ping in the survey and transects, also used per PF update (count); "
                             f"default: the preset's ({per_preset('n_beams')})")
    parser.add_argument("--pf-seeds", type=int, default=argparse.SUPPRESS,
                        help="filter seeds in Table II (count; each also draws a new transect); default: the preset's "
                             f"({per_preset('pf_seeds')})")
    parser.add_argument("--env-steps", type=int, default=argparse.SUPPRESS,
                        help="steps of each Gymnasium environment (count); default: the preset's "
                             f"({per_preset('env_steps')})")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch CPU threads (count; 1 is fastest for S of a few hundred on a shared machine)")
    parser.add_argument("--no-envs", action="store_true", help="skip the Gymnasium environments stage")
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True,
                        help="tqdm progress bars for training and environment steps")


def config_from_args(args: argparse.Namespace) -> tuple[DemoConfig, str]:
    """The :class:`DemoConfig` of parsed ``auvgp demo`` options and the equivalent command line."""
    if args.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {args.threads}")
    given = {k: getattr(args, k, None) for k in ("inducing", "steps", "beams", "pf_seeds", "env_steps")}
    cfg = preset(args.size, num_inducing=given["inducing"], max_steps=given["steps"], n_beams=given["beams"],
                 pf_beams=given["beams"], pf_seeds=given["pf_seeds"], env_steps=given["env_steps"])
    cfg = replace(cfg, threads=int(args.threads))
    cmd = ["auvgp", "demo", "--out", str(args.out), "--seed", str(args.seed), "--size", args.size]
    for flag, v in (("--inducing", given["inducing"]), ("--steps", given["steps"]), ("--beams", given["beams"]),
                    ("--pf-seeds", given["pf_seeds"]), ("--env-steps", given["env_steps"])):
        if v is not None:
            cmd += [flag, str(v)]
    if args.threads != 1:
        cmd += ["--threads", str(args.threads)]
    if args.no_envs:
        cmd.append("--no-envs")
    return cfg, shlex.join(cmd)


def cli_main(args: argparse.Namespace) -> int:
    """Run the demo, print both tables and the report path."""
    cfg, command = config_from_args(args)
    res = run_demo(cfg, out_dir=args.out, seed=args.seed, envs=not args.no_envs, progress=args.progress,
                   command=command)
    print()
    print(res.table1.to_markdown())
    print(res.table2.to_markdown())
    if res.envs:
        from auvgp_env.experiments.report import markdown_table

        print(markdown_table(["environment", "baseline agent", "steps", "return", "final position error (m)"],
                             [[r["env"], r["agent"], r["steps"], r["return"], r["final_position_error_m"]]
                              for r in res.envs], digits=2))
        print()
    print(f"report: {res.report} ({res.seconds:.1f} s)")
    return 0
