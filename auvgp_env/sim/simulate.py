"""Terrain + plan + vehicle + dead reckoning + sonar → :class:`~auvgp_env.sim.mission.Mission`.

The survey protocol of the paper (Sections III and V): a lawnmower survey made of concentric
outer loops (training section) and a centre lawnmower (validation section), with the vehicle's
dead reckoning corrupted by iid yaw-rate noise. ``simulate_transect`` flies a straight line, e.g.
over the unseen centre for particle-filter localization.

Randomness: one ``numpy.random.SeedSequence(seed)`` is split into independent child streams for
the odometry noise, the depth/attitude sensors and the sonar range noise, so the same seed gives
the same mission and changing one noise level does not change the other streams.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from typing import Any

import numpy as np

from auvgp_env.fileio import add_force_argument, check_output
from auvgp_env.limits import check_memory, parse_size
from auvgp_env.sim.crs import describe_crs
from auvgp_env.sim.dead_reckoning import DRNoise, corrupt_odometry, measure_depth_attitude
from auvgp_env.sim.mission import MISSION_SCHEMA_VERSION, Mission, mission_nbytes, terrain_crs
from auvgp_env.sim.navigation import PLATFORMS, SurveyPlatform, navigate
from auvgp_env.sim.planner import Extent, Plan, outer_loops_then_centre, transect
from auvgp_env.sim.sonar import SonarConfig, simulate_pings
from auvgp_env.sim.terrain import Terrain
from auvgp_env.sim.terrain_gen import terrain_names
from auvgp_env.sim.terrain_io import get_terrain
from auvgp_env.sim.vehicle import VehicleConfig, follow_plan
from auvgp_env.version import __version__

__all__ = ["simulate_survey", "simulate_transect", "simulate_plan", "add_cli_arguments", "cli_main"]

DEFAULT_ALTITUDE = 20.0  # m above the seabed when neither altitude nor depth is given
# Pings per metre of plan are 1 / (speed * dt) on straight legs; turns slowed by the turn-rate
# bound add some. 1.5x covers the outer-loops survey with margin (it is an estimate for a guard).
_TURN_SLACK = 1.5
# The ray caster's chunk temporaries (2**17 rays): about 13 MB measured, whatever the mission length.
_RAYCAST_FIXED_BYTES = 16 * 1024**2


def check_plan_memory(plan: Plan, vehicle: VehicleConfig, sonar: SonarConfig, max_memory: int | str | None = None,
                      flag: str = "--max-memory") -> None:
    """Refuse (``ResourceLimitError``) a plan whose mission would not fit the memory limit, before flying it."""
    n_pings = _TURN_SLACK * plan.length / (vehicle.speed * sonar.ping_period) + 1
    check_memory(mission_nbytes(n_pings, sonar.n_beams) + _RAYCAST_FIXED_BYTES,
                 f"a mission of {plan.length:.3g} m with {sonar.n_beams} beams per ping (~{n_pings:.3g} pings)",
                 max_memory, flag)


def _noise(yaw_rate_std: float | None, dr_noise: DRNoise | None) -> DRNoise:
    if dr_noise is None:
        return DRNoise(yaw_rate_std=1e-3 if yaw_rate_std is None else yaw_rate_std)
    if yaw_rate_std is not None and float(yaw_rate_std) != dr_noise.yaw_rate_std:
        raise ValueError(
            f"yaw_rate_std={yaw_rate_std} contradicts dr_noise.yaw_rate_std={dr_noise.yaw_rate_std}; give one of them"
        )
    return dr_noise


def _check_heading(heading: float, name: str) -> None:
    """A finite heading, else a ValueError naming ``name`` (a NaN heading used to surface as a bad start_xy)."""
    try:
        ok = np.isfinite(float(heading))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{name} must be a finite angle, got {heading!r}")


def _vehicle(speed: float, altitude: float | None, depth: float | None, max_turn_rate_deg: float) -> VehicleConfig:
    if altitude is not None and depth is not None:
        raise ValueError("give either altitude (terrain following) or depth (constant depth), not both")
    if altitude is None and depth is None:
        altitude = DEFAULT_ALTITUDE
    return VehicleConfig(speed=speed, altitude=altitude, depth=depth, max_turn_rate_deg=max_turn_rate_deg)


def simulate_plan(
    terrain: Terrain,
    plan: Plan,
    *,
    seed: int = 0,
    vehicle: VehicleConfig,
    sonar: SonarConfig,
    dr_noise: DRNoise,
    kind: str,
    progress: bool = False,
    extra_metadata: dict[str, Any] | None = None,
    max_memory: int | str | None = None,
    platform: SurveyPlatform | None = None,
) -> Mission:
    """Fly ``plan`` over ``terrain`` and record everything into a :class:`Mission` (see module docstring).

    ``platform`` (default the AUV, dead reckoning) sets the navigation that ``poses_dr`` holds
    (:mod:`auvgp_env.sim.navigation`); its errors come from a fourth seed stream, so the other
    streams, and an AUV mission, do not change with it.

    ``max_memory`` (bytes or a size such as ``"8G"``) overrides the memory limit of
    :mod:`auvgp_env.limits`; the estimate is checked before anything is allocated.
    """
    check_plan_memory(plan, vehicle, sonar, max_memory)
    ss = np.random.SeedSequence(int(seed))
    rng_odom, rng_sensors, rng_sonar, rng_nav = (np.random.default_rng(s) for s in ss.spawn(4))
    traj = follow_plan(plan, vehicle, dt=sonar.ping_period, terrain=terrain)
    odom = corrupt_odometry(traj.odometry, rng_odom, dr_noise.yaw_rate_std, dr_noise.other_std)
    depth_att = measure_depth_attitude(traj.poses, rng_sensors, dr_noise)
    poses_dr, navigation = navigate(SurveyPlatform() if platform is None else platform, traj.poses, odom, traj.t,
                                    rng_nav, depth_att)
    pings = simulate_pings(terrain, traj.poses, sonar, rng_sonar, progress=progress)
    terrain_md: dict[str, Any] = {"name": terrain.name, "extent": list(terrain.extent)}
    try:
        terrain_md["params"] = dict(terrain.metadata)
    except AttributeError:
        terrain_md["params"] = {}
    md: dict[str, Any] = {
        "kind": kind,
        "schema_version": MISSION_SCHEMA_VERSION,
        "created_by": f"auvgp-env {__version__}",
        "seed": int(seed),
        "seed_streams": ["odometry", "sensors", "sonar"],
        "yaw_rate_std": dr_noise.yaw_rate_std,
        "dr_noise": dr_noise.to_dict(),
        "terrain": terrain_md,
        "vehicle": vehicle.to_dict(),
        "n_slowed_turns": traj.n_slowed_turns,
        "n_depth_limited": traj.n_depth_limited,
        "plan": {"waypoints": plan.waypoints.tolist(), "labels": plan.labels.tolist()},
        "navigation": navigation,
    }
    crs = terrain_crs(terrain_md["params"])
    if crs is not None:  # the terrain's frame (a real grid's CRS): maps trained on the mission inherit it
        md["projection"] = crs
    if extra_metadata:
        md.update(extra_metadata)
    return Mission(
        t=traj.t,
        poses_gt=traj.poses,
        poses_dr=poses_dr,
        odometry=odom,
        odometry_true=traj.odometry,
        depth_attitude=depth_att,
        beams=pings.beams,
        ranges=pings.ranges,
        valid=pings.valid,
        section=traj.section,
        sonar=sonar,
        metadata=md,
    )


def simulate_survey(
    terrain: Terrain,
    *,
    seed: int = 0,
    yaw_rate_std: float | None = None,
    speed: float = 1.5,
    altitude: float | None = None,
    depth: float | None = None,
    sonar: SonarConfig | None = None,
    overlap: float = 0.2,
    centre_fraction: float = 0.5,
    dr_noise: DRNoise | None = None,
    extent: Extent | None = None,
    max_turn_rate_deg: float = 6.0,
    progress: bool = False,
    max_memory: int | str | None = None,
    platform: SurveyPlatform | None = None,
) -> Mission:
    """Simulate the paper's survey over ``terrain``: outer loops (training) then a centre lawnmower (validation).

    Args:
        terrain: the seabed.
        seed: seed of all noise streams.
        yaw_rate_std: DR yaw-rate noise (rad/s); default 1e-3 (or ``dr_noise.yaw_rate_std``).
        speed: vehicle speed (m/s).
        altitude: height above the seabed (m); default 20 m when ``depth`` is not given either.
        depth: constant depth (m below the surface) instead of terrain following.
        sonar: MBES settings (default :class:`SonarConfig`); its ping rate sets the time step.
        overlap: swath overlap between neighbouring lines (fraction).
        centre_fraction: side of the centre (validation) rectangle as a fraction of the surveyed side.
        dr_noise: all navigation noise levels (default ``DRNoise(yaw_rate_std)``).
        extent: survey area ``(xmin, xmax, ymin, ymax)`` (m); default the terrain's extent.
        max_turn_rate_deg: vehicle turn-rate bound (deg/s).
        progress: show a tqdm progress bar over the ray casting.
        max_memory: memory limit (bytes or ``"8G"``); default :func:`auvgp_env.limits.max_memory_bytes`.
        platform: the survey platform and its navigation (:mod:`auvgp_env.sim.navigation`; default
            the AUV's dead reckoning, the paper's). A surface vessel sails at its ``draft`` (``depth``
            and ``altitude`` must be left unset), so its line spacing follows the water depth.
    """
    sonar = SonarConfig() if sonar is None else sonar
    noise = _noise(yaw_rate_std, dr_noise)
    if platform is not None and platform.at_surface:
        if altitude is not None or depth is not None:
            raise ValueError(f"a {platform.name!r} survey sails at the surface (its draft, {platform.draft} m): "
                             "leave altitude and depth unset")
        depth = platform.draft
    veh = _vehicle(speed, altitude, depth, max_turn_rate_deg)
    ext = terrain.extent if extent is None else tuple(np.asarray(extent, dtype=float).tolist())
    # Line spacing from the nominal altitude; in depth mode from the mean water depth below the track.
    if veh.altitude is not None:
        alt = veh.altitude
    else:
        assert veh.depth is not None  # VehicleConfig: exactly one of altitude and depth
        zmean = float(np.mean(terrain.z))
        alt = -veh.depth - zmean
        if not alt > 0:
            raise ValueError(f"depth {veh.depth} m is below the mean seabed ({zmean:.1f} m); choose a shallower depth")
    plan = outer_loops_then_centre(ext, sonar.swath_deg, alt, overlap=overlap, centre_fraction=centre_fraction)
    return simulate_plan(
        terrain, plan, seed=seed, vehicle=veh, sonar=sonar, dr_noise=noise, kind="survey", progress=progress,
        max_memory=max_memory, platform=platform, extra_metadata={"overlap": overlap, "centre_fraction": centre_fraction, "survey_extent": list(ext)},
    )


def simulate_transect(
    terrain: Terrain,
    start_xy: Extent,
    heading: float,
    length_m: float = 500.0,
    *,
    seed: int = 0,
    yaw_rate_std: float | None = None,
    speed: float = 1.5,
    altitude: float | None = None,
    depth: float | None = None,
    sonar: SonarConfig | None = None,
    dr_noise: DRNoise | None = None,
    progress: bool = False,
    max_memory: int | str | None = None,
) -> Mission:
    """Simulate a straight mission of ``length_m`` (m) from ``start_xy`` (m, map frame) at ``heading`` (rad, ENU yaw).

    Every ping is labelled section 1 (centre/validation), as the PF experiment of the paper flies
    over the unseen centre. Other arguments as :func:`simulate_survey`.
    """
    _check_heading(heading, "heading")
    sonar = SonarConfig() if sonar is None else sonar
    noise = _noise(yaw_rate_std, dr_noise)
    veh = _vehicle(speed, altitude, depth, 6.0)
    plan = transect(start_xy, heading, length_m, label="centre")
    m = simulate_plan(
        terrain, plan, seed=seed, vehicle=veh, sonar=sonar, dr_noise=noise, kind="transect", progress=progress,
        max_memory=max_memory, extra_metadata={"start_xy": [float(v) for v in np.asarray(start_xy).reshape(-1)],
                        "heading": float(heading), "length_m": float(length_m)},
    )
    _warn_off_terrain(m, terrain)
    return m


def _warn_off_terrain(m: Mission, terrain: Terrain) -> None:
    """One ``UserWarning`` line when part of the transect's track lies outside the terrain extent
    (there are no returns there, and a map of the terrain cannot localize the vehicle: issue 16)."""
    x0, x1, y0, y1 = (float(v) for v in terrain.extent)
    xy = m.poses_gt[:, :2]
    off = (xy[:, 0] < x0) | (xy[:, 0] > x1) | (xy[:, 1] < y0) | (xy[:, 1] > y1)
    if off.any():
        warnings.warn(f"the transect leaves the terrain: {100 * off.mean():.1f} % of its track ({int(off.sum())} of "
                      f"{off.size} pings) lies outside the terrain extent ({x0:g}, {x1:g}, {y0:g}, {y1:g}) m; "
                      "check --start, --heading-deg and --length", UserWarning, stacklevel=3)


# ---------------------------------------------------------------------- CLI
def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``auvgp simulate``."""
    parser.add_argument("--terrain", default="default", help="terrain name (generator, e.g. 'default') or grid file path")
    parser.add_argument("--terrain-seed", type=int, default=0, help="seed of a procedural terrain")
    parser.add_argument("--fill-holes", choices=("error", "nearest", "linear"), default=None,
                        help="terrain files: fill NaN/nodata cells by copying the nearest cell or interpolating "
                        "(default: refuse a grid with holes)")
    parser.add_argument("--metres-per-cell", type=float, default=None,
                        help="terrain files: cell size (m) of a grid without coordinates (.npy), or to rescale one")
    parser.add_argument("--yaw-noise", type=float, default=1e-3, help="DR iid yaw-rate noise std (rad/s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of all mission noise streams")
    parser.add_argument("--out", required=True, help="output mission file (.npz); its folder must exist")
    add_force_argument(parser)
    parser.add_argument("--transect", action="store_true", help="fly a straight transect instead of the survey")
    parser.add_argument("--start", type=float, nargs=2, metavar=("X", "Y"), default=None,
                        help="transect start (m, map frame); default: centred on the terrain")
    parser.add_argument("--heading-deg", type=float, default=0.0, help="transect heading (deg, ENU: 0 = east, 90 = north)")
    parser.add_argument("--length", type=float, default=500.0, help="transect length (m)")
    parser.add_argument("--beams", type=int, default=256, help="MBES beams per ping")
    parser.add_argument("--swath-deg", type=float, default=120.0, help="MBES swath (deg)")
    parser.add_argument("--range-noise", type=float, default=0.05, help="MBES range noise std (m)")
    parser.add_argument("--ping-rate", type=float, default=1.0, help="MBES ping rate (Hz) = 1 / time step")
    parser.add_argument("--altitude", type=float, default=None,
                        help=f"altitude above the seabed (m); {DEFAULT_ALTITUDE:g} m when neither --altitude "
                        "nor --depth is given")
    parser.add_argument("--depth", type=float, default=None, help="constant depth (m below surface) instead of altitude")
    parser.add_argument("--speed", type=float, default=1.5, help="vehicle speed (m/s)")
    parser.add_argument("--overlap", type=float, default=0.2, help="swath overlap between survey lines (fraction)")
    parser.add_argument("--centre-fraction", type=float, default=0.5,
                        help="side of the centre (validation) area as a fraction of the surveyed side")
    parser.add_argument("--platform", choices=PLATFORMS, default="auv",
                        help="survey platform (auvgp_env.sim.navigation): auv = dead reckoning (the paper), vessel = "
                        "surface vessel with GNSS (~1 m, sails at its draft), auv_usbl = dead reckoning tied to USBL "
                        "fixes every 10 s")
    parser.add_argument("--progress", action="store_true", help="show a progress bar")
    parser.add_argument("--max-memory", type=parse_size, default=None, metavar="SIZE",
                        help="memory limit such as 8G (default: $AUVGP_MAX_MEMORY or half the RAM)")


def _summary(m: Mission) -> str:
    area = m.coverage_area()
    drift = float(m.dr_drift()[-1])
    train, val = m.split()
    return "\n".join([
        f"mission: {m.metadata.get('kind')} on terrain {m.metadata['terrain']['name']!r}",
        f"pings: {m.n_pings} ({int(train.sum())} training, {int(val.sum())} validation)",
        f"beams: {m.n_beams} per ping, {m.n_valid} valid of {m.n_pings * m.n_beams}",
        f"area: {area:.0f} m^2 ({area / 1e6:.3f} km^2)",
        f"duration: {m.duration:.0f} s",
        f"final DR drift: {drift:.2f} m (yaw-rate noise {m.metadata['yaw_rate_std']:g} rad/s)",
        f"map frame CRS: {describe_crs(m.crs)}",
    ])


def _terrain_file_options(args: argparse.Namespace) -> dict[str, Any]:
    """``--fill-holes`` / ``--metres-per-cell`` as load_terrain keywords; refused for a generated terrain."""
    opts = {k: v for k, v in (("fill_holes", getattr(args, "fill_holes", None)),
                              ("metres_per_cell", getattr(args, "metres_per_cell", None))) if v is not None}
    if opts and args.terrain in terrain_names():
        flags = ", ".join("--" + k.replace("_", "-") for k in opts)
        raise ValueError(f"{flags} apply to terrain files; {args.terrain!r} is a generated terrain")
    return opts


def cli_main(args: argparse.Namespace) -> int:
    """Run ``auvgp simulate``."""
    terrain = get_terrain(args.terrain, seed=args.terrain_seed, **_terrain_file_options(args))
    inputs = [args.terrain]  # a terrain grid file must not be the output (a generator name is no file)
    check_output(args.out, inputs=inputs, force=args.force, what="mission")  # before minutes of simulation
    sonar = SonarConfig(n_beams=args.beams, swath_deg=args.swath_deg, range_noise_std=args.range_noise,
                        ping_rate_hz=args.ping_rate)
    common = dict(seed=args.seed, yaw_rate_std=args.yaw_noise, speed=args.speed, altitude=args.altitude,
                  depth=args.depth, sonar=sonar, progress=args.progress, max_memory=args.max_memory)
    if args.transect:
        if args.platform != "auv":
            raise ValueError(f"--platform {args.platform} sets a survey's navigation; a --transect is the AUV's own "
                             "dead reckoning (leave --platform unset)")
        _check_heading(args.heading_deg, "--heading-deg")
        if not (np.isfinite(args.length) and args.length > 0):
            raise ValueError(f"--length must be a positive transect length (m), got {args.length}")
        heading = float(np.deg2rad(args.heading_deg))
        if args.start is None:
            xmin, xmax, ymin, ymax = terrain.extent
            c = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2])
            start = c - 0.5 * args.length * np.array([np.cos(heading), np.sin(heading)])
        else:
            start = np.asarray(args.start)
        m = simulate_transect(terrain, start, heading, args.length, **common)
    else:
        m = simulate_survey(terrain, overlap=args.overlap, centre_fraction=args.centre_fraction,
                            platform=SurveyPlatform(args.platform), **common)
    m.save(args.out, force=args.force, inputs=inputs)
    print(_summary(m))
    print(f"wrote {args.out}")
    sys.stdout.flush()
    return 0
