"""``SVGPPFAgent``: the paper's SVGP particle filter behind the :class:`agents.base.Agent` interface.

Two levels of settings: :class:`PFAgentConfig` holds every knob of the agent (vectors per DoF,
the sonar mount); :class:`PFSettings` is the flat, JSON-able handful that the CLIs, Table II and
the environments expose. :func:`make_pf_agent` is the one way from ``PFSettings`` to an agent.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.base import Observation
from agents.correlated_measurement_model import CorrelatedGPMeasurementModel
from agents.diagnostics import FilterDiagnostics
from agents.measurement_model import BEAM_LIKELIHOODS, GPMeasurementModel, MeasurementModel
from agents.motion_model import DEFAULT_ATTITUDE_NOISE_STD, DEFAULT_PROCESS_NOISE_STD, OdometryMotionModel
from agents.particle_filter import FilterConfig, ParticleFilter
from agents.resampling import resampler_names
from auvgp_env.sim.sonar import SonarConfig
from maps.calibration import with_error_scale
from maps.predictor import MapPredictor, predictor_names

__all__ = ["LIKELIHOODS", "PROGRESSIVE_ESS", "add_likelihood_arguments", "likelihood_settings", "PFAgentConfig", "PFSettings", "SVGPPFAgent", "make_pf_agent"]

# "correlated": joint Gaussian per ping with the map's error covariance, tempered along the track
# (agents.correlated_measurement_model; the default baseline); "paper": independent beams with
# the map's marginal variance (agents.measurement_model, the paper's Algorithm 1).
LIKELIHOODS = ("correlated", "paper")
# ESS floor (fraction of J) of the progressive updates of PFSettings(progressive=True).
PROGRESSIVE_ESS = 0.3

# Initial-cloud std of z (m), roll and pitch (rad): small, those come from the vehicle's sensors.
_INIT_STD_Z_ROLL_PITCH = (0.1, 0.01, 0.01)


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
        beam_likelihood: ``"gaussian"`` (the paper's), ``"student_t"`` or ``"outlier_mixture"``
            (``agents.measurement_model.BEAM_LIKELIHOODS``; robust ones need ``depth_bias_std = 0``).
        student_t_nu: degrees of freedom of ``"student_t"``.
        outlier_weight: weight of the uniform outlier component of ``"outlier_mixture"``.
        likelihood: ``"correlated"`` (default) or ``"paper"`` (``LIKELIHOODS``).
        model_error_std: std (m) of the map's correlated model error (correlated likelihood;
            None: from the map, see ``agents.correlated_measurement_model``).
        error_correlation_m: its correlation length (m) (None: from the map).
        track_tempering: temper updates by the new map seen since the last one (correlated).
        likelihood_form: ``"shared"`` (one correlation per ping) or ``"per_particle"`` (exact).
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
    beam_likelihood: str = "gaussian"
    student_t_nu: float = 4.0
    outlier_weight: float = 0.05
    likelihood: str = "correlated"
    model_error_std: float | None = None
    error_correlation_m: float | None = None
    track_tempering: bool = True
    likelihood_form: str = "shared"

    def measurement_model(self, predictor: MapPredictor) -> MeasurementModel:
        """The updater of this config on ``predictor``: correlated or the paper's (``likelihood``)."""
        if self.likelihood == "paper":
            return GPMeasurementModel(
                predictor, self.measurement_noise_std, self.mount_xyz, self.mount_rpy, self.beams_per_ping,
                self.include_map_noise, self.offmap_beam_loglik, self.depth_bias_std,
                self.beam_likelihood, self.student_t_nu, self.outlier_weight,
            )
        if self.likelihood != "correlated":
            raise ValueError(f"likelihood must be one of {list(LIKELIHOODS)}, got {self.likelihood!r}")
        return CorrelatedGPMeasurementModel(
            predictor, self.measurement_noise_std, self.mount_xyz, self.mount_rpy, self.beams_per_ping,
            self.include_map_noise, self.offmap_beam_loglik, self.depth_bias_std, self.beam_likelihood,
            self.model_error_std, self.error_correlation_m, self.likelihood_form, self.track_tempering,
        )

    @classmethod
    def from_sonar(cls, sonar: SonarConfig, **overrides: Any) -> PFAgentConfig:
        """A config whose mount comes from a ``SonarConfig`` (``mount_xyz``, ``mount_rpy``)."""
        base = cls(mount_xyz=tuple(np.asarray(sonar.mount_xyz, dtype=float).tolist()),
                   mount_rpy=tuple(np.asarray(sonar.mount_rpy, dtype=float).tolist()))
        return replace(base, **overrides)


@dataclass(frozen=True)
class PFSettings:
    """The flat, JSON-able particle-filter settings of the CLIs, Table II and the envs (m, rad, s).

    Attributes:
        particles: J (paper: 60).
        measurement_noise_std: sqrt(Q_z), std of one beam's measured depth (m).
        beams_per_ping: beams used per update, evenly across the swath.
        xy_noise: x/y random-walk std per sqrt-second (m/√s).
        yaw_noise: yaw random-walk std per sqrt-second (rad/√s); 0.01 ≙ the paper's yaw
            variance 1e-4 at 1 Hz.
        init_std: std of the initial particle cloud in x and y (m).
        init_yaw_std_deg: std of the initial cloud in yaw (deg).
        resampler: one of ``agents.resampling.resampler_names()`` (``residual``: the paper).
        predictor: one of ``maps.predictor.predictor_names()`` (``raster``: precomputed grid;
            ``compiled``: exact SVGP predictive); the factory's caller builds it.
        raster_resolution: raster grid spacing (m).
        depth_bias_std: std (m) of a per-ping depth offset integrated out of the likelihood
            (0: the paper's likelihood; beyond the paper, see ``agents.measurement_model``).
        initial_std: ``(6,)`` initial-cloud std (m, rad) replacing the one built from
            ``init_std`` and ``init_yaw_std_deg`` (None: built from them); the environments
            use it for their yaw std of 0.05 rad.
        beam_likelihood: ``"gaussian"`` (the paper's), ``"student_t"`` (ν = 4) or
            ``"outlier_mixture"`` (ε = 0.05 over 100 m): robust to gross outlier beams; the
            robust ones need ``depth_bias_std = 0`` (``agents.measurement_model``) and
            ``likelihood="paper"``.
        likelihood: ``"correlated"`` (the default baseline: joint Gaussian per ping with the map's
            error covariance, tempered along the track) or ``"paper"`` (independent beams).
        model_error_std: the correlated likelihood's model-error std (m); None: from the map.
        error_correlation_m: its correlation length (m); None: from the map.
        progressive: progressive updates (``FilterConfig.progressive_ess`` = ``PROGRESSIVE_ESS``):
            a ping that would collapse the cloud is applied in stages with regularised
            resampling; False: the paper's single update per ping.
        map_error_scale: the map's error (its calibrated variance and covariance) multiplied by
            this (> 0; 1: as calibrated), for either likelihood (``maps.calibration.with_error_scale``):
            a calibration on held-out survey lines measures the error where the map was surveyed,
            and a filter flying over unsurveyed terrain may need more (Table II tunes it per map).
    """

    particles: int = 60
    measurement_noise_std: float = 0.5
    beams_per_ping: int = 32
    xy_noise: float = DEFAULT_PROCESS_NOISE_STD[0]
    yaw_noise: float = DEFAULT_PROCESS_NOISE_STD[5]
    init_std: float = 15.0
    init_yaw_std_deg: float = 3.0
    resampler: str = "residual"
    predictor: str = "raster"
    raster_resolution: float = 1.0
    depth_bias_std: float = 0.0
    initial_std: tuple[float, ...] | None = None
    beam_likelihood: str = "gaussian"
    likelihood: str = "correlated"
    model_error_std: float | None = None
    error_correlation_m: float | None = None
    progressive: bool = True
    map_error_scale: float = 1.0

    def validate(self) -> None:
        """ValueError naming the first bad field."""
        if int(self.particles) < 1:
            raise ValueError(f"particles must be >= 1, got {self.particles}")
        if self.predictor not in predictor_names():
            raise ValueError(f"predictor must be one of {list(predictor_names())}, got {self.predictor!r}")
        if self.resampler not in resampler_names():
            raise ValueError(f"resampler must be one of {list(resampler_names())}, got {self.resampler!r}")
        for name in ("measurement_noise_std", "raster_resolution", "init_std", "map_error_scale"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v}")
        if int(self.beams_per_ping) < 1:
            raise ValueError(f"beams_per_ping must be >= 1, got {self.beams_per_ping}")
        b = float(self.depth_bias_std)
        if not (math.isfinite(b) and b >= 0):
            raise ValueError(f"depth_bias_std must be a finite std >= 0 (m; 0 = off), got {b}")
        if self.beam_likelihood not in BEAM_LIKELIHOODS:
            raise ValueError(f"beam_likelihood must be one of {list(BEAM_LIKELIHOODS)}, got {self.beam_likelihood!r}")
        if self.beam_likelihood != "gaussian" and b > 0:
            raise ValueError(f"depth_bias_std > 0 (got {b} m) is supported only with beam_likelihood='gaussian', "
                             f"got {self.beam_likelihood!r}")
        if self.likelihood not in LIKELIHOODS:
            raise ValueError(f"likelihood must be one of {list(LIKELIHOODS)}, got {self.likelihood!r}")
        if self.likelihood == "correlated" and self.beam_likelihood != "gaussian":
            raise ValueError(f"beam_likelihood {self.beam_likelihood!r} is a per-beam density; it needs "
                             "likelihood='paper' (the correlated likelihood is a joint Gaussian)")
        for name in ("model_error_std", "error_correlation_m"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(float(v)) and float(v) >= (0 if name == "model_error_std" else 1e-9)):
                raise ValueError(f"{name} must be a finite value {'>= 0' if name == 'model_error_std' else '> 0'} "
                                 f"(m) or None (from the map), got {v}")
        if self.initial_std is not None:
            s = np.asarray(self.initial_std, dtype=np.float64)
            if s.shape != (6,) or not np.all(np.isfinite(s)) or np.any(s < 0):
                raise ValueError(f"initial_std must be 6 finite stds >= 0 (m, rad) or None, got {self.initial_std}")

    def process_noise(self) -> tuple[float, ...]:
        """``(6,)`` random-walk std per sqrt-second: x, y from ``xy_noise``, yaw from ``yaw_noise``."""
        return (self.xy_noise, self.xy_noise, 0.0, 0.0, 0.0, self.yaw_noise)

    def initial_cloud_std(self) -> tuple[float, ...]:
        """``(6,)`` initial-cloud std (m, rad): ``initial_std``, else from ``init_std`` and ``init_yaw_std_deg``."""
        if self.initial_std is not None:
            return tuple(float(v) for v in self.initial_std)
        return (self.init_std, self.init_std, *_INIT_STD_Z_ROLL_PITCH, float(np.radians(self.init_yaw_std_deg)))


def add_likelihood_arguments(parser: argparse.ArgumentParser) -> None:
    """``--likelihood``, ``--model-error-std``, ``--error-correlation`` and ``--map-error-scale`` (shared by
    the PF CLIs)."""
    parser.add_argument("--likelihood", choices=LIKELIHOODS, default="correlated",
                        help="map likelihood: correlated (joint Gaussian per ping with the map's error covariance, "
                        "tempered along the track; the default baseline) or paper (independent beams, the map's "
                        "marginal variance, the paper's Algorithm 1)")
    parser.add_argument("--model-error-std", type=float, default=None, metavar="M",
                        help="correlated likelihood: std of the map's correlated model error (m); default: the map's "
                        "learned noise minus the sonar's Q_z (a map calibrated by `auvgp calibrate-map` adds its own "
                        "fitted model error to its variance)")
    parser.add_argument("--error-correlation", type=float, default=None, metavar="M",
                        help="correlated likelihood: correlation length of the map error (m); default: from the map "
                        "(calibration, else its inducing-point spacing)")
    parser.add_argument("--map-error-scale", type=float, default=1.0, metavar="K",
                        help="multiply the map's calibrated error (variance and covariance) by K > 0 for either "
                        "likelihood (default 1: as calibrated); a map calibrated on its own survey lines may need "
                        "K > 1 over terrain it never surveyed")


def likelihood_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The ``PFSettings`` fields of :func:`add_likelihood_arguments`' options."""
    return {"likelihood": getattr(args, "likelihood", "correlated"),
            "model_error_std": getattr(args, "model_error_std", None),
            "error_correlation_m": getattr(args, "error_correlation", None),
            "map_error_scale": float(getattr(args, "map_error_scale", 1.0))}


def make_pf_agent(predictor: MapPredictor, settings: PFSettings, sonar: SonarConfig) -> SVGPPFAgent:
    """The SVGP-PF agent of ``settings`` on ``predictor``, with the sonar mount of ``sonar``.

    The one factory from settings to an agent (the CLI, Table II and the environments use it);
    the caller builds ``predictor`` (``maps.predictor.make_predictor(settings.predictor, ...)``).
    Raises ValueError on invalid settings.
    """
    settings.validate()
    predictor = with_error_scale(predictor, float(settings.map_error_scale))
    cfg = PFAgentConfig.from_sonar(
        sonar,
        filter=FilterConfig(n_particles=int(settings.particles), resampler=settings.resampler,
                            progressive_ess=PROGRESSIVE_ESS if settings.progressive else 0.0),
        measurement_noise_std=float(settings.measurement_noise_std),
        beams_per_ping=int(settings.beams_per_ping),
        process_noise_std=settings.process_noise(),
        initial_std=settings.initial_cloud_std(),
        depth_bias_std=float(settings.depth_bias_std),
        beam_likelihood=settings.beam_likelihood,
        likelihood=settings.likelihood,
        model_error_std=settings.model_error_std,
        error_correlation_m=settings.error_correlation_m,
    )
    return SVGPPFAgent(predictor, cfg)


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
            c.measurement_model(predictor),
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
