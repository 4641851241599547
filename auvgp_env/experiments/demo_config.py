"""The settings of ``auvgp demo`` (``DemoConfig``, the ``tiny``/``small``/``full`` presets) and its result."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from agents.pf_agent import PFSettings
from auvgp_env.experiments.demo_rl import RLDemoConfig, RLDemoResult
from auvgp_env.experiments.survey import SurveyOptions
from auvgp_env.experiments.table1_result import Table1Result
from auvgp_env.experiments.table2 import Table2Result
from maps.train import TrainConfig

__all__ = ["YAW_NOISE", "DemoConfig", "PRESETS", "preset", "DemoResult"]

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
        rl: the RL stage's budget and sizes (``auvgp_env.experiments.demo_rl``; ``rl.timesteps`` 0 skips it).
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
    rl: RLDemoConfig = RLDemoConfig()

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
        self.rl.validate()

    def survey(self) -> SurveyOptions:
        """The survey settings of the demo's survey (the default terrain)."""
        return SurveyOptions(terrain="default", terrain_seed=0, terrain_size_m=self.terrain_size_m,
                             terrain_resolution_m=self.terrain_resolution_m, n_beams=int(self.n_beams))

    def train_config(self, seed: int) -> TrainConfig:
        """The training settings of both maps (the mode is set per map by ``train_pair``)."""
        return TrainConfig(num_inducing=int(self.num_inducing), max_steps=int(self.max_steps),
                           batch_size=int(self.batch_size), optimizer=self.optimizer,  # type: ignore[arg-type]
                           inducing_init=self.inducing_init, dtype=self.dtype,  # type: ignore[arg-type]
                           use_stopping=bool(self.use_stopping), seed=int(seed))

    def pf_settings(self) -> PFSettings:
        """The particle-filter settings of Table II (first measurement-noise candidate)."""
        return PFSettings(particles=int(self.particles), measurement_noise_std=float(self.measurement_noise[0]),
                          beams_per_ping=int(self.pf_beams), raster_resolution=float(self.raster_resolution_m))


PRESETS: dict[str, DemoConfig] = {
    # Seconds: a 300 m square at 4 m, 8 beams, S = 16, 30 steps (the end-to-end test).
    "tiny": DemoConfig(size="tiny", terrain_size_m=(300.0, 300.0), terrain_resolution_m=4.0, n_beams=8,
                       num_inducing=16, max_steps=30, batch_size=256, grid=30, pf_seeds=1, particles=30,
                       pf_beams=8, transect_length_m=200.0, measurement_noise=(0.5,), env_steps=5,
                       env_mission_length_m=150.0,
                       # RL in seconds: 64 PPO steps of 15-step episodes, 10 particles, 3 test episodes.
                       rl=RLDemoConfig(timesteps=64, n_envs=1, n_steps=32, batch_size=16, n_epochs=2, net=(8,),
                                       episode_steps=15, particles=10, beams=8, eval_freq=32, val_episodes=1,
                                       test_episodes=3, knob_episodes=1, knob_grid=((-1.0, 0.0), (0.0,), (0.0,), (0.0,)))),
    # About two minutes on two shared cores: a 600 m square of the default seabed, reduced map and
    # swath; RL: hyperparams/ppo.yml's 20,480 PPO steps (~60 s) and 50 paired test episodes (~25 s).
    "small": DemoConfig(size="small"),
    # The paper's training settings (S = 1000, m = 4000, Adam 0.1, random init, ExpMA stopping, float64).
    "full": DemoConfig(size="full", terrain_size_m=None, n_beams=64, num_inducing=1000, max_steps=10000, batch_size=4000,
                       optimizer="adam", inducing_init="random", dtype="float64", use_stopping=True,
                       pf_seeds=5, pf_beams=64, env_steps=200,
                       rl=RLDemoConfig(timesteps=102_400, eval_freq=10_240, test_episodes=100)),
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
        table1: Table I (one row: yaw noise 1e-3, this seed).
        table2: Table II.
        envs: one dict per environment run (id, agent, steps, rewards, errors, seconds).
        rl: the RL stage's tables (None when skipped).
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
    table1: Table1Result
    table2: Table2Result
    envs: list[dict[str, Any]] = field(default_factory=list)
    rl: RLDemoResult | None = None
    timings: dict[str, float] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)
    report: Path | None = None
    numerical_warnings: int = 0
    seconds: float = 0.0
    command: str = ""
