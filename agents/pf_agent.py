"""``SVGPPFAgent``: the paper's SVGP particle filter behind the :class:`agents.base.Agent` interface."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.base import Observation
from agents.measurement_model import GPMeasurementModel
from agents.motion_model import DEFAULT_ATTITUDE_NOISE_STD, DEFAULT_PROCESS_NOISE_STD, OdometryMotionModel
from agents.particle_filter import FilterConfig, FilterDiagnostics, ParticleFilter
from maps.predictor import MapPredictor

__all__ = ["PFAgentConfig", "SVGPPFAgent"]


@dataclass
class PFAgentConfig:
    """Settings of :class:`SVGPPFAgent`.

    Attributes:
        filter: the :class:`FilterConfig` (particle count, resampler, knobs, failure handling);
            60 particles by default, as in the paper.
        measurement_noise_std: ``sqrt(Q_z)``, std of a beam's measured z (m).
        beams_per_ping: beams used per update, evenly across the swath (None = all).
        process_noise_std: ``(6,)`` random-walk std per sqrt-second (m, rad).
        attitude_noise_std: ``(3,)`` per-particle noise on measured depth (m), roll, pitch (rad).
        initial_std: ``(6,)`` std of the initial particle cloud around the initial estimate (m, rad).
        mount_xyz: sonar position in the body frame (m).
        mount_rpy: sonar orientation relative to the body (rad).
        include_map_noise: add the map's likelihood noise to its variance.
        offmap_beam_loglik: log-density of a beam the map cannot predict (see GPMeasurementModel).
        depth_bias_std: std (m) of a per-ping depth offset integrated out of the likelihood
            (0 = the paper's likelihood; see GPMeasurementModel).
    """

    filter: FilterConfig = field(default_factory=lambda: FilterConfig(n_particles=60))
    measurement_noise_std: float = 0.5
    beams_per_ping: int | None = 32
    process_noise_std: tuple[float, ...] = DEFAULT_PROCESS_NOISE_STD
    attitude_noise_std: tuple[float, ...] = DEFAULT_ATTITUDE_NOISE_STD
    initial_std: tuple[float, ...] = (15.0, 15.0, 0.1, 0.01, 0.01, 0.05)
    mount_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    include_map_noise: bool = False
    offmap_beam_loglik: float = -np.inf
    depth_bias_std: float = 0.0

    @classmethod
    def from_sonar(cls, sonar: Any, **overrides: Any) -> PFAgentConfig:
        """A config whose mount comes from a ``SonarConfig`` (``mount_xyz``, ``mount_rpy``)."""
        base = cls(mount_xyz=tuple(np.asarray(sonar.mount_xyz, dtype=float).tolist()),
                   mount_rpy=tuple(np.asarray(sonar.mount_rpy, dtype=float).tolist()))
        return replace(base, **overrides)


class SVGPPFAgent:
    """Particle-filter localization on a probabilistic map (paper section IV).

    Args:
        predictor: the map (``maps.predictor.MapPredictor``: raster, compiled, ground truth ...).
        config: :class:`PFAgentConfig`; defaults follow the paper (60 particles, residual resampling).

    ``filter`` is the underlying :class:`ParticleFilter` (its knobs may be changed between steps).
    """

    def __init__(self, predictor: MapPredictor, config: PFAgentConfig | None = None) -> None:
        self.config = config if config is not None else PFAgentConfig()
        c = self.config
        self.predictor = predictor
        self.filter = ParticleFilter(
            OdometryMotionModel(c.process_noise_std, c.attitude_noise_std),
            GPMeasurementModel(
                predictor, c.measurement_noise_std, c.mount_xyz, c.mount_rpy, c.beams_per_ping,
                c.include_map_noise, c.offmap_beam_loglik, c.depth_bias_std,
            ),
            c.filter,
        )
        self._ready = False

    def reset(
        self,
        initial: ArrayLike | Observation | None = None,
        seed: int | None = None,
        initial_std: ArrayLike | None = None,
    ) -> None:
        """Spread the particles around ``initial`` (a ``(6,)`` pose, or an Observation: its DR pose
        with the measured depth and attitude). ``initial_std`` ``(6,)`` (m, rad) overrides the config."""
        if initial is None:
            raise ValueError("SVGPPFAgent.reset needs an initial pose estimate (6,) or a first observation")
        if isinstance(initial, dict):
            pose = np.asarray(initial["dr_pose"], dtype=np.float64).copy()
            da = np.asarray(initial.get("depth_attitude", pose[2:5]), dtype=np.float64)
            if np.all(np.isfinite(da)):
                pose[2:5] = da
        else:
            pose = np.asarray(initial, dtype=np.float64).reshape(-1)
        std = np.asarray(self.config.initial_std if initial_std is None else initial_std, dtype=np.float64)
        self.filter.reset(pose, std, seed=np.random.default_rng(seed))
        self._ready = True

    def act(self, observation: Observation) -> NDArray[np.float64]:
        """Predict with the step's odometry, update with its ping; returns ``[x, y, yaw]`` (m, rad)."""
        if not self._ready:
            raise ValueError("SVGPPFAgent.reset(initial, seed) must be called before act()")
        dt = float(np.asarray(observation["dt"]).reshape(-1)[0])
        self.filter.predict(observation["odometry"], dt, observation.get("depth_attitude"))
        self.filter.update(observation["beams"], np.asarray(observation["valid"]) > 0.5)
        e = self.filter.estimate
        return e[[0, 1, 5]]

    @property
    def estimate(self) -> NDArray[np.float64]:
        """Weighted-mean pose ``(6,)`` (map frame)."""
        return self.filter.estimate

    @property
    def covariance(self) -> NDArray[np.float64]:
        """``(6, 6)`` particle covariance (m², rad²)."""
        return self.filter.covariance

    @property
    def diagnostics(self) -> FilterDiagnostics:
        """The filter's counters and last-update statistics."""
        return self.filter.diagnostics
