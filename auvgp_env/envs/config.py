"""``SharedConfig``: the arguments every auvgp environment takes, validated (see docs/environments.md)."""

from __future__ import annotations

import math
import numbers
import os
from dataclasses import asdict, dataclass, fields
from typing import Any

from agents.measurement_model import BEAM_LIKELIHOODS
from agents.motion_model import DEFAULT_PROCESS_NOISE_STD
from agents.particle_filter import check_filter_memory
from agents.pf_agent import LIKELIHOODS
from auvgp_env.limits import check_count, check_memory, parse_size
from auvgp_env.sim.mission import mission_nbytes
from auvgp_env.sim.sonar import SonarConfig
from maps.predictor import predictor_names

__all__ = ["ORACLE_MAP", "ORACLE_VARIANCE", "SharedConfig", "real_number"]

# map_path value that uses the ground-truth terrain as the map (GroundTruthPredictor): no SVGP
# map at all, useful for tests and as an upper bound on what the filter can do.
ORACLE_MAP = "oracle"
ORACLE_VARIANCE = 0.25  # m²: the oracle map's constant variance, about a trained map's inside the survey


def real_number(name: str, value: Any, *, positive: bool, maximum: float | None = None) -> float:
    """``value`` as a finite float ``> 0`` (``positive``) or ``>= 0``, else a ValueError naming the kwarg ``name``.

    Strings, complex numbers, None and bools are refused rather than converted (``float("1")``
    would pass a string through; ``float(1j)`` is a TypeError).
    """
    bound = "> 0" if positive else ">= 0"
    upper = "" if maximum is None else f" and <= {maximum:g}"
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    v = float(value) if ok else math.nan
    if not (math.isfinite(v) and (v > 0 if positive else v >= 0) and (maximum is None or v <= maximum)):
        raise ValueError(f"{name} must be a finite number {bound}{upper}, got {value!r}")
    return v


@dataclass(frozen=True)
class SharedConfig:
    """Arguments every auvgp environment takes (all JSON-serialisable; see docs/environments.md).

    Attributes:
        map_path: SVGP map file (``SVGPMap.save``), ``None`` for the bundled default map of
            ``map_kind``, or ``"oracle"`` for the true terrain with a constant 0.25 m² variance.
        map_kind: ``"di"`` or ``"ui"``: which bundled default map (ignored with ``map_path``).
        terrain: terrain name (``terrain_gen``) or grid file path: the ground truth the pings are
            simulated on (the default maps were made on ``"default"``).
        terrain_seed: seed of a procedural terrain.
        mission_length_m: length of the generated straight transect (m).
        init_offset_m: horizontal offset of the initial estimate from the true start (m; paper ~20).
        init_heading_std_deg: std of the initial estimate's heading error (deg; drawn per episode,
            the DR track starts with it; 0: the true heading, as the paper and the -v1 defaults).
        n_particles: particles J of the SVGP-PF.
        beams_per_ping: beams per ping, evenly across the swath (observation size and PF update).
        predictor: a ``maps.predictor.predictor_names()`` entry: ``"raster"`` (precomputed grid,
            fast) or ``"compiled"`` (exact SVGP predictive); ignored with the oracle map.
        raster_resolution_m: grid spacing of the raster predictor (m).
        episode_steps: most steps per episode. ``-v1`` ids: the one episode-length knob
            (``gym.make``'s ``max_episode_steps`` sets the same budget; the default transect is
            made long enough for it). ``-v0`` ids: the env truncates there and the registered
            ``TimeLimit`` (200) still applies, so pass the same ``max_episode_steps`` when raising it.
        heading_weight_m_per_rad: weight of the heading error in the reward (m per rad).
        reward_scale: factor applied to every reward (> 0; default 1: rewards in metres);
            ``info["reward_m"]`` keeps the unscaled reward in metres.
        speed: vehicle speed of generated missions (m/s).
        altitude: vehicle altitude above the seabed of generated missions (m).
        yaw_rate_std: DR iid yaw-rate noise std of generated missions (rad/s).
        measurement_noise_std: the PF's beam depth noise std sqrt(Q_z) (m).
        beam_likelihood: the PF's per-beam likelihood, one of
            ``agents.measurement_model.BEAM_LIKELIHOODS``: ``"gaussian"`` (the paper's),
            ``"student_t"`` or ``"outlier_mixture"`` (robust to gross outlier beams).
        likelihood: the PF's map likelihood, ``"correlated"`` (default: joint Gaussian per ping
            with the map's error covariance, tempered along the track) or ``"paper"`` (independent
            beams, the paper's); ``agents.pf_agent.LIKELIHOODS``.
        xy_process_noise: the PF's x/y random-walk process noise std (m/√s; the agent's default 0.1).
        yaw_process_noise: the PF's yaw random-walk process noise std (rad/√s; the agent's default
            0.01, ten times the default missions' gyro noise ``yaw_rate_std``). Lower values keep the
            filter's heading near the odometry's where the map would pull it away (docs/environments.md,
            surveyed patches); FilterTuning's ``process_noise_scale`` multiplies both.
        map_error_scale: the PF flies on the map with its calibrated error times this (> 0; 1: as
            calibrated; ``agents.pf_agent.PFSettings.map_error_scale``), for terrain the map's
            calibration lines never saw; the oracle map (no calibration) takes only 1.
        max_memory: memory limit for the filter and the missions (bytes or a size such as
            ``"8G"``); None: ``$AUVGP_MAX_MEMORY`` or half the RAM (``auvgp_env.limits``).
    """

    map_path: str | None = None
    map_kind: str = "ui"
    terrain: str = "default"
    terrain_seed: int = 0
    mission_length_m: float = 300.0
    init_offset_m: float = 20.0
    init_heading_std_deg: float = 0.0
    n_particles: int = 100
    beams_per_ping: int = 32
    predictor: str = "raster"
    raster_resolution_m: float = 2.0
    episode_steps: int = 200
    heading_weight_m_per_rad: float = 10.0
    reward_scale: float = 1.0
    speed: float = 1.5
    altitude: float = 20.0
    yaw_rate_std: float = 1e-3
    measurement_noise_std: float = 0.5
    beam_likelihood: str = "gaussian"
    likelihood: str = "correlated"
    map_error_scale: float = 1.0
    max_memory: int | str | None = None
    xy_process_noise: float = DEFAULT_PROCESS_NOISE_STD[0]
    yaw_process_noise: float = DEFAULT_PROCESS_NOISE_STD[5]

    def __post_init__(self) -> None:
        if self.map_path is not None and not isinstance(self.map_path, (str, os.PathLike)):
            raise ValueError(f"map_path must be a file path, None (bundled default) or 'oracle', got {self.map_path!r}")
        if self.map_path is not None:
            object.__setattr__(self, "map_path", os.fspath(self.map_path))
        if not isinstance(self.terrain, (str, os.PathLike)):
            raise ValueError(f"terrain must be a terrain name or a grid file path, got {self.terrain!r}")
        object.__setattr__(self, "terrain", os.fspath(self.terrain))
        for name, allowed in (("map_kind", ("di", "ui")), ("beam_likelihood", tuple(BEAM_LIKELIHOODS)),
                              ("predictor", tuple(predictor_names())), ("likelihood", tuple(LIKELIHOODS))):
            v = getattr(self, name)
            if not isinstance(v, str) or v not in allowed:
                raise ValueError(f"{name} must be one of {list(allowed)}, got {v!r}")
        if self.likelihood == "correlated" and self.beam_likelihood != "gaussian":
            raise ValueError(f"beam_likelihood={self.beam_likelihood!r} is a per-beam density and needs "
                             "likelihood='paper' (the correlated likelihood is a joint Gaussian); pass both")
        for name, lo in (("n_particles", 1), ("beams_per_ping", 1), ("episode_steps", 1), ("terrain_seed", 0)):
            object.__setattr__(self, name, check_count(getattr(self, name), name, lo))
        for name in ("mission_length_m", "raster_resolution_m", "speed", "altitude", "measurement_noise_std",
                     "reward_scale", "map_error_scale"):
            object.__setattr__(self, name, real_number(name, getattr(self, name), positive=True))
        if self.map_path == ORACLE_MAP and self.map_error_scale != 1.0:
            raise ValueError(f"map_error_scale={self.map_error_scale} scales a learned map's calibrated error; the "
                             "oracle map (the true seabed) has none: use map_error_scale=1 with map_path='oracle'")
        for name in ("init_offset_m", "heading_weight_m_per_rad", "yaw_rate_std", "xy_process_noise",
                     "yaw_process_noise"):
            object.__setattr__(self, name, real_number(name, getattr(self, name), positive=False))
        object.__setattr__(self, "init_heading_std_deg", real_number("init_heading_std_deg", self.init_heading_std_deg,
                                                                     positive=False, maximum=180.0))
        if self.max_memory is not None:
            object.__setattr__(self, "max_memory", parse_size(self.max_memory, "max_memory"))
        self.check_memory()

    def check_memory(self) -> None:
        """Refuse (``ResourceLimitError``) a configuration whose filter step or missions exceed the memory limit.

        ``n_particles=10**7`` used to hang at 17 GB. The limit is ``max_memory`` (bytes or ``"8G"``),
        else ``$AUVGP_MAX_MEMORY``, else half the RAM; the messages name the ``max_memory`` kwarg.
        """
        check_filter_memory(self.n_particles, self.beams_per_ping, limit=self.max_memory, flag="max_memory")
        n_pings = self.mission_length_m / (self.speed * SonarConfig().ping_period) + 1
        check_memory(mission_nbytes(n_pings, self.beams_per_ping),
                     f"missions of mission_length_m={self.mission_length_m:g} (~{n_pings:.3g} pings)",
                     self.max_memory, "max_memory")

    @classmethod
    def from_kwargs(cls, kwargs: dict[str, Any]) -> SharedConfig:
        """``SharedConfig(**kwargs)`` with unknown names a ValueError listing the valid ones (not a TypeError)."""
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(kwargs) - set(known))
        if unknown:
            raise ValueError(f"unknown environment arguments {unknown}; the shared ones are {known}")
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict of the arguments."""
        return asdict(self)
