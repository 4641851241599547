"""The simulated survey behind Tables I and II: its settings, its data and its CLI options.

One fixed terrain (the seed of a table changes the DR corruption and the sonar noise, never the
seabed: one "real" survey corrupted several times), the paper's lawnmower survey over it (outer
loops = training beams, centre = unseen), and the uncertain inputs of every beam
(``auvgp_env.uncertainty.propagate``). ``auvgp table1`` and ``auvgp table2`` share these.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from auvgp_env.sim.mission import Mission
from auvgp_env.sim.simulate import simulate_survey
from auvgp_env.sim.sonar import SonarConfig
from auvgp_env.sim.terrain import Terrain
from auvgp_env.sim.terrain_gen import make_terrain, terrain_names
from auvgp_env.sim.terrain_io import get_terrain
from auvgp_env.uncertainty.inputs import UncertainInputs
from auvgp_env.uncertainty.propagate import PropagationConfig, propagate_mission

__all__ = [
    "SurveyOptions",
    "SurveyData",
    "build_terrain",
    "survey_sonar",
    "simulate_survey_data",
    "add_survey_arguments",
    "survey_from_args",
]


@dataclass(frozen=True)
class SurveyOptions:
    """Terrain and survey settings of the experiment (m, m/s, deg, Hz).

    Attributes:
        terrain: terrain generator name (``auvgp_env.sim.terrain_gen``; ``"default"`` is the embedded
            default seabed) or a grid file path (``auvgp_env.sim.terrain_io``).
        terrain_seed: seed of a procedural terrain (fixed across the seeds of the table).
        terrain_size_m: ``(sx, sy)`` size of a procedural terrain (m); None = generator default.
        terrain_resolution_m: grid spacing of a procedural terrain (m); None = generator default.
        n_beams: MBES beams per ping (the paper's Kongsberg EM2040 has 400+; reduced for speed).
        swath_deg: full MBES opening angle (deg).
        ping_rate_hz: pings per second (sets the simulation time step).
        speed: vehicle speed (m/s).
        altitude: survey altitude above the seabed (m).
        overlap: swath overlap between neighbouring lines (fraction).
        centre_fraction: side of the unseen centre rectangle as a fraction of the survey side.
    """

    terrain: str = "default"
    terrain_seed: int = 0
    terrain_size_m: tuple[float, float] | None = None
    terrain_resolution_m: float | None = None
    n_beams: int = 32
    swath_deg: float = 120.0
    ping_rate_hz: float = 1.0
    speed: float = 1.5
    altitude: float = 20.0
    overlap: float = 0.2
    centre_fraction: float = 0.5

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict."""
        d = asdict(self)
        if d["terrain_size_m"] is not None:
            d["terrain_size_m"] = [float(v) for v in d["terrain_size_m"]]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SurveyOptions:
        """Inverse of :meth:`to_dict` (unknown keys rejected with a ValueError)."""
        names = {f.name for f in fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise ValueError(f"unknown survey option(s) {bad}; valid: {sorted(names)}")
        d = dict(d)
        if d.get("terrain_size_m") is not None:
            d["terrain_size_m"] = tuple(float(v) for v in d["terrain_size_m"])
        return cls(**d)


def build_terrain(opts: SurveyOptions) -> Terrain:
    """The seabed of ``opts``: a procedural generator by name, else a grid file (``get_terrain``)."""
    kw: dict[str, Any] = {}
    if opts.terrain_size_m is not None:
        kw["size_m"] = tuple(float(v) for v in opts.terrain_size_m)
    if opts.terrain_resolution_m is not None:
        kw["resolution_m"] = float(opts.terrain_resolution_m)
    if opts.terrain in terrain_names():
        return make_terrain(opts.terrain, seed=int(opts.terrain_seed), **kw)
    if kw:
        raise ValueError("terrain_size_m / terrain_resolution_m apply to procedural terrains only, "
                         f"not to the file {opts.terrain!r}")
    return get_terrain(opts.terrain)


def survey_sonar(opts: SurveyOptions) -> SonarConfig:
    """The MBES of the survey (beams, swath in deg, ping rate in Hz); the Table II transects use it too."""
    return SonarConfig(n_beams=int(opts.n_beams), swath_deg=float(opts.swath_deg), ping_rate_hz=float(opts.ping_rate_hz))


@dataclass
class SurveyData:
    """One corrupted survey and its uncertain inputs, split into training and centre beams.

    Attributes:
        mission: the simulated survey.
        ui: the uncertain inputs of every valid beam (map frame, m and m²).
        train: ``(N,)`` bool, beams of the outer loops (training section).
        extent: ``(xmin, xmax, ymin, ymax)`` survey area (m, map frame): the evaluation grid.
        centre_extent: bounding box of the centre (validation) lawnmower's GT poses (m).
    """

    mission: Mission
    ui: UncertainInputs
    train: NDArray[np.bool_]
    extent: tuple[float, float, float, float]
    centre_extent: tuple[float, float, float, float]


def simulate_survey_data(terrain: Terrain, yaw_noise: float, seed: int, opts: SurveyOptions) -> SurveyData:
    """Simulate the survey with DR yaw-rate noise ``yaw_noise`` (rad/s) under ``seed``, propagate UIs."""
    if not (math.isfinite(yaw_noise) and yaw_noise >= 0):
        raise ValueError(f"yaw noise must be a finite rate >= 0 (rad/s), got {yaw_noise}")
    mission = simulate_survey(
        terrain, seed=int(seed), yaw_rate_std=float(yaw_noise), speed=float(opts.speed), altitude=float(opts.altitude),
        sonar=survey_sonar(opts), overlap=float(opts.overlap), centre_fraction=float(opts.centre_fraction),
    )
    # The EKF's W follows the yaw-noise level (paper: "adapted proportionally"), read from the metadata.
    ui = propagate_mission(mission, PropagationConfig())
    train = mission.section[ui.ping_index] == 0
    if not train.any() or train.all():
        raise ValueError("the survey has no training or no centre beams; enlarge the terrain or lower the altitude")
    x0, x1, y0, y1 = (float(v) for v in mission.metadata.get("survey_extent", terrain.extent))
    c = mission.poses_gt[mission.section == 1, :2]
    cext = (float(c[:, 0].min()), float(c[:, 0].max()), float(c[:, 1].min()), float(c[:, 1].max()))
    return SurveyData(mission, ui, train, (x0, x1, y0, y1), cext)


# ---------------------------------------------------------------------------------------------- CLI
def add_survey_arguments(parser: argparse.ArgumentParser) -> None:
    """Terrain/survey options shared by ``auvgp table1`` and ``auvgp table2``."""
    parser.add_argument("--terrain", default="default", help="terrain generator name ('default' = embedded default) or grid file")
    parser.add_argument("--terrain-seed", type=int, default=0, help="seed of a procedural terrain (fixed across seeds)")
    parser.add_argument("--terrain-size", type=float, nargs=2, default=None, metavar=("SX", "SY"),
                        help="size of a procedural terrain (m); default the generator's 1000 x 1000 m")
    parser.add_argument("--terrain-resolution", type=float, default=None, help="grid spacing of a procedural terrain (m)")
    parser.add_argument("--beams", type=int, default=32, help="MBES beams per ping in the simulated survey")
    parser.add_argument("--swath-deg", type=float, default=120.0, help="MBES full opening angle (deg)")
    parser.add_argument("--ping-rate", type=float, default=1.0, help="pings per second (Hz)")
    parser.add_argument("--speed", type=float, default=1.5, help="vehicle speed (m/s)")
    parser.add_argument("--altitude", type=float, default=20.0, help="survey altitude above the seabed (m)")


def survey_from_args(args: argparse.Namespace) -> SurveyOptions:
    """:class:`SurveyOptions` from the options of :func:`add_survey_arguments`."""
    return SurveyOptions(
        terrain=args.terrain, terrain_seed=args.terrain_seed,
        terrain_size_m=tuple(args.terrain_size) if args.terrain_size else None,
        terrain_resolution_m=args.terrain_resolution, n_beams=args.beams, swath_deg=args.swath_deg,
        ping_rate_hz=args.ping_rate, speed=args.speed, altitude=args.altitude,
    )
