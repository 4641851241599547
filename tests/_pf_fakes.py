"""Test-only helpers for the particle-filter tests: a fake map predictor and synthetic missions.

The fake predictor is a bilinear lookup of a :class:`auvgp_env.sim.terrain.Terrain` with a constant
variance (NaN outside the grid, like a raster map). Synthetic missions ray-cast a multibeam
against the terrain along a ground-truth trajectory integrated from odometry with the project's
motion model, so the filter's motion model is exact for the noise-free odometry.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.dead_reckoning import integrate_odometry
from auvgp_env.sim.sonar import SonarConfig, simulate_pings
from auvgp_env.sim.terrain import Terrain
from maps.train import TrainConfig, train_map


class FakePredictor:
    """``MapPredictor`` over a Terrain: bilinear mean, constant variance (m²), NaN off the grid."""

    def __init__(self, terrain: Terrain, variance: float = 0.05, noise: float = 0.0) -> None:
        self.terrain = terrain
        self.variance = float(variance)
        self.noise = float(noise)
        self.extent = terrain.extent
        self.calls = 0

    def predict(self, xy: ArrayLike, include_noise: bool = False) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        self.calls += 1
        xy = np.asarray(xy, dtype=np.float64)
        mu = self.terrain.height(xy[..., 0], xy[..., 1])
        var = np.full(mu.shape, self.variance + (self.noise if include_noise else 0.0))
        var = np.where(np.isfinite(mu), var, np.nan)
        return mu, var


def bumpy_terrain(seed: int = 0, size_m: float = 400.0, res_m: float = 2.0, n_bumps: int = 60) -> Terrain:
    """Feature-rich seabed: Gaussian bumps (amplitude ±6 m, widths 8-25 m) on a -40 m plane."""
    rng = np.random.default_rng(seed)
    x = np.arange(0.0, size_m + 1e-9, res_m)
    y = np.arange(0.0, size_m + 1e-9, res_m)
    X, Y = np.meshgrid(x, y)
    z = np.full(X.shape, -40.0)
    cx, cy = rng.uniform(0, size_m, n_bumps), rng.uniform(0, size_m, n_bumps)
    amp, wid = rng.uniform(-6, 6, n_bumps), rng.uniform(8, 25, n_bumps)
    for i in range(n_bumps):  # grid construction, not a filter hot path
        z += amp[i] * np.exp(-((X - cx[i]) ** 2 + (Y - cy[i]) ** 2) / (2 * wid[i] ** 2))
    return Terrain(z, x, y, name="bumpy")


def flat_terrain(size_m: float = 400.0, res_m: float = 4.0, depth: float = -40.0) -> Terrain:
    """A featureless plane at ``depth`` (m): no horizontal information at all."""
    x = np.arange(0.0, size_m + 1e-9, res_m)
    y = np.arange(0.0, size_m + 1e-9, res_m)
    return Terrain(np.full((y.size, x.size), depth), x, y, name="flat")


def small_sonar(**overrides: Any) -> SonarConfig:
    """The project's ``SonarConfig`` with the filter tests' smaller defaults (64 beams, 0.1 m noise)."""
    return SonarConfig(**{"n_beams": 64, "range_noise_std": 0.1, "max_range": 120.0, **overrides})


@dataclass
class FakeMission:
    """Duck-typed stand-in for ``auvgp_env.sim.mission.Mission`` (same attribute names)."""

    t: NDArray[np.float64]
    poses_gt: NDArray[np.float64]
    poses_dr: NDArray[np.float64]
    odometry: NDArray[np.float64]
    depth_attitude: NDArray[np.float64]
    beams: NDArray[np.float64]
    ranges: NDArray[np.float64]
    valid: NDArray[np.bool_]
    sonar: SonarConfig
    metadata: dict[str, Any] = field(default_factory=dict)


def ping(terrain: Terrain, poses: NDArray[np.float64], sonar: SonarConfig, rng: np.random.Generator):
    """Ray-cast pings ``(T, B, 3)`` (sensor frame), ranges and valid mask at poses ``(T, 6)``."""
    p = simulate_pings(terrain, poses, sonar, rng)
    return p.beams, p.ranges, p.valid


def transect(
    terrain: Terrain,
    start_xy: tuple[float, float] = (100.0, 100.0),
    heading: float = np.pi / 4,
    n_steps: int = 150,
    speed: float = 1.0,
    depth: float = -20.0,
    yaw_rate: float = 0.0,
    yaw_rate_noise: float = 1e-3,
    speed_noise: float = 0.01,
    sonar: SonarConfig | None = None,
    seed: int = 0,
) -> FakeMission:
    """A straight (or gently turning) constant-depth transect at 1 Hz with noisy odometry."""
    rng = np.random.default_rng(seed)
    sonar = sonar or small_sonar()
    t = np.arange(n_steps, dtype=np.float64) / sonar.ping_rate_hz
    odom = np.zeros((n_steps, 6))
    odom[1:, 0] = speed
    odom[1:, 5] = yaw_rate
    pose0 = np.array([start_xy[0], start_xy[1], depth, 0.0, 0.0, heading])
    gt = integrate_odometry(pose0, odom, t)
    meas = odom.copy()
    meas[1:, 0] += rng.standard_normal(n_steps - 1) * speed_noise
    meas[1:, 5] += rng.standard_normal(n_steps - 1) * yaw_rate_noise
    dr = integrate_odometry(pose0, meas, t)
    da = gt[:, 2:5] + rng.standard_normal((n_steps, 3)) * np.array([0.02, 5e-4, 5e-4])
    beams, ranges, valid = ping(terrain, gt, sonar, rng)
    return FakeMission(t, gt, dr, meas, da, beams, ranges, valid, sonar, {"terrain": terrain.name})


def as_namespace(m: FakeMission) -> SimpleNamespace:
    """The same mission as a plain namespace (what a loaded Mission looks like to the agents)."""
    return SimpleNamespace(**m.__dict__)


def quick_svgp_map(terrain: Terrain, n_points: int = 3000, n_inducing: int = 200, steps: int = 60, seed: int = 0):
    """A small ``maps.svgp_map.SVGPMap`` fitted (``maps.train.train_map``, full-batch Adam) to noisy terrain samples."""

    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = terrain.extent
    xy = np.column_stack([rng.uniform(x0, x1, n_points), rng.uniform(y0, y1, n_points)])
    z = terrain.height(xy[:, 0], xy[:, 1]) + rng.normal(0, 0.1, n_points)
    cfg = TrainConfig(mode="di", num_inducing=n_inducing, batch_size=n_points, lr=0.05, max_steps=steps,
                      use_stopping=False, seed=seed, dtype="float64")
    return train_map(xy, z, config=cfg, progress=False)
