"""``SharedConfig``: the arguments every auvgp environment takes, validated (see docs/environments.md)."""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass
from typing import Any

from maps.predictor import predictor_names

__all__ = ["ORACLE_MAP", "ORACLE_VARIANCE", "SharedConfig"]

# map_path value that uses the ground-truth terrain as the map (GroundTruthPredictor): no SVGP
# map at all, useful for tests and as an upper bound on what the filter can do.
ORACLE_MAP = "oracle"
ORACLE_VARIANCE = 0.25  # m²: the oracle map's constant variance, about a trained map's inside the survey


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
        n_particles: particles J of the SVGP-PF.
        beams_per_ping: beams per ping, evenly across the swath (observation size and PF update).
        predictor: a ``maps.predictor.predictor_names()`` entry: ``"raster"`` (precomputed grid,
            fast) or ``"compiled"`` (exact SVGP predictive); ignored with the oracle map.
        raster_resolution_m: grid spacing of the raster predictor (m).
        episode_steps: most steps per episode (the env truncates there; pass the same value as
            ``max_episode_steps`` to ``gym.make`` when raising it above the registered limit).
        heading_weight_m_per_rad: weight of the heading error in the reward (m per rad).
        speed: vehicle speed of generated missions (m/s).
        altitude: vehicle altitude above the seabed of generated missions (m).
        yaw_rate_std: DR iid yaw-rate noise std of generated missions (rad/s).
        measurement_noise_std: the PF's beam depth noise std sqrt(Q_z) (m).
    """

    map_path: str | None = None
    map_kind: str = "ui"
    terrain: str = "default"
    terrain_seed: int = 0
    mission_length_m: float = 300.0
    init_offset_m: float = 20.0
    n_particles: int = 100
    beams_per_ping: int = 32
    predictor: str = "raster"
    raster_resolution_m: float = 2.0
    episode_steps: int = 200
    heading_weight_m_per_rad: float = 10.0
    speed: float = 1.5
    altitude: float = 20.0
    yaw_rate_std: float = 1e-3
    measurement_noise_std: float = 0.5

    def __post_init__(self) -> None:
        if self.map_path is not None and not isinstance(self.map_path, (str, os.PathLike)):
            raise ValueError(f"map_path must be a file path, None (bundled default) or 'oracle', got {self.map_path!r}")
        if self.map_path is not None:
            object.__setattr__(self, "map_path", os.fspath(self.map_path))
        if self.map_kind not in ("di", "ui"):
            raise ValueError(f"map_kind must be 'di' or 'ui', got {self.map_kind!r}")
        if self.predictor not in predictor_names():
            raise ValueError(f"predictor must be one of {list(predictor_names())}, got {self.predictor!r}")
        for name, lo in (("n_particles", 1), ("beams_per_ping", 1), ("episode_steps", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or int(v) < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name in ("mission_length_m", "raster_resolution_m", "speed", "altitude", "measurement_noise_std"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        for name in ("init_offset_m", "heading_weight_m_per_rad", "yaw_rate_std"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict of the arguments."""
        return asdict(self)
