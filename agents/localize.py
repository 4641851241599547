"""Run a localization agent over a mission and score it against ground truth; ``auvgp localize``.

Position error is the 3-D distance between the estimate and ``mission.poses_gt`` (m); heading
error is the wrapped yaw difference (rad). RMSEs are over every ping, as in the paper's Table II
(position and heading compared separately). The dead-reckoning error of the mission itself is
reported alongside.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.base import Agent, observations_from_mission
from agents.measurement_model import BEAM_LIKELIHOODS
from agents.particle_filter import check_filter_memory
from agents.pf_agent import PFSettings, add_likelihood_arguments, likelihood_settings, make_pf_agent
from agents.resampling import resampler_names
from auvgp_env.fileio import add_force_argument, atomic_write, check_output, write_text
from auvgp_env.limits import parse_size
from auvgp_env.sim.dead_reckoning import check_increasing_times
from auvgp_env.sim.geometry import georeference, wrap_angle
from auvgp_env.sim.mission import Mission
from maps.predictor import make_predictor, predictor_names
from maps.svgp_map import SVGPMap

__all__ = [
    "LocalizationResult",
    "check_result_paths",
    "CHI2_2DOF_95",
    "consistency",
    "initial_pose_offset",
    "initial_pose_from_prior",
    "offmap_pings",
    "run_localization",
    "add_cli_arguments",
    "settings_from_args",
    "cli_main",
]


@dataclass
class LocalizationResult:
    """Trajectory and errors of one localization run (map frame; m, rad, s).

    Attributes:
        t: ``(T,)`` ping times (s).
        estimates: ``(T, 6)`` agent pose after each ping.
        covariances: ``(T, 6, 6)`` agent covariance after each ping.
        poses_gt: ``(T, 6)`` ground truth.
        position_error: ``(T,)`` ``|est[:3] - gt[:3]|`` (m).
        heading_error: ``(T,)`` wrapped ``est_yaw - gt_yaw`` (rad).
        dr_position_error, dr_heading_error: the same for the mission's own dead reckoning.
        rmse_xyz, rmse_heading, dr_rmse_xyz, dr_rmse_heading: RMSEs over all pings (m, rad).
        final_covariance: ``(6, 6)`` last covariance.
        initial_pose: ``(6,)`` pose the agent was reset with.
        diagnostics: the agent's diagnostics as a dict (empty for agents without any).
        seconds: wall-clock time of the run (s).
        n_failed: failed measurement updates (every kind, off-map included; 0 without diagnostics).
        n_offmap: failed updates whose ping the map could only answer with its prior.
        lost: the filter was lost at some point of the run (dead-reckoning fallback).
        n_offmap_pings: pings whose true swath lies mostly (> half its valid beams) outside the
            map extent: the transect left the map (0 when the agent's map has no extent).
        coverage95: fraction of pings whose true x, y lie inside the agent's 95 % covariance
            ellipse (x, y block; NEES ≤ χ²₂(0.95) = 5.991); a consistent filter gives ≈ 0.95.
            NaN for an agent without a covariance (dead reckoning).
        nees: mean over the pings of the x, y normalised estimation error squared
            ``eᵀ C⁻¹ e`` (consistent: ≈ 2, its degrees of freedom); NaN without a covariance.
    """

    t: NDArray[np.float64]
    estimates: NDArray[np.float64]
    covariances: NDArray[np.float64]
    poses_gt: NDArray[np.float64]
    position_error: NDArray[np.float64]
    heading_error: NDArray[np.float64]
    dr_position_error: NDArray[np.float64]
    dr_heading_error: NDArray[np.float64]
    rmse_xyz: float
    rmse_heading: float
    dr_rmse_xyz: float
    dr_rmse_heading: float
    final_covariance: NDArray[np.float64]
    initial_pose: NDArray[np.float64]
    diagnostics: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0
    n_failed: int = 0
    n_offmap: int = 0
    lost: bool = False
    n_offmap_pings: int = 0
    coverage95: float = float("nan")
    nees: float = float("nan")

    def warnings(self, failed_fraction: float = 0.2) -> list[str]:
        """One-line warnings: the filter got lost, more than ``failed_fraction`` of the updates
        failed, or the transect left the map (empty when the run was healthy)."""
        out = []
        T = max(int(self.t.size), 1)
        if self.lost:
            out.append(f"warning: the filter was lost (dead-reckoning fallback; {self.n_failed} of {T} updates "
                       f"failed, {self.n_offmap} off the map): its estimate is not map-aided")
        elif self.n_failed > failed_fraction * T:
            out.append(f"warning: {self.n_failed} of {T} updates failed ({100 * self.n_failed / T:.0f} % > "
                       f"{100 * failed_fraction:.0f} %; {self.n_offmap} off the map)")
        if self.n_offmap_pings:
            out.append(f"warning: {self.n_offmap_pings} of {T} pings ({100 * self.n_offmap_pings / T:.0f} %) have "
                       "their swath outside the map extent: the transect leaves the map")
        return out

    def summary(self) -> dict[str, Any]:
        """JSON-able summary (RMSEs, final errors, final std, diagnostics)."""
        sd = np.sqrt(np.clip(np.diag(self.final_covariance), 0.0, None))
        return {
            "n_pings": int(self.t.size),
            "rmse_xyz_m": self.rmse_xyz,
            "rmse_heading_rad": self.rmse_heading,
            "dr_rmse_xyz_m": self.dr_rmse_xyz,
            "dr_rmse_heading_rad": self.dr_rmse_heading,
            "final_position_error_m": float(self.position_error[-1]),
            "final_heading_error_rad": float(self.heading_error[-1]),
            "final_std": {k: float(v) for k, v in zip(("x", "y", "z", "roll", "pitch", "yaw"), sd)},
            "diagnostics": {k: (float(v) if isinstance(v, (int, float, np.floating, np.integer)) else v)
                            for k, v in self.diagnostics.items()},
            "seconds": self.seconds,
            "n_failed": int(self.n_failed),
            "n_offmap": int(self.n_offmap),
            "lost": bool(self.lost),
            "n_offmap_pings": int(self.n_offmap_pings),
            "coverage95": float(self.coverage95),
            "nees": float(self.nees),
        }

    def save(self, path: str | Path, *, force: bool = True,
             inputs: Iterable[str | os.PathLike[str] | None] = ()) -> tuple[Path, Path]:
        """Write the trajectory and errors to ``path`` (``.npz``, or ``.csv``) plus ``<stem>.json`` summary.

        Both files follow the output rule of ``auvgp_env.fileio.atomic_write`` (never one of
        ``inputs``, never a special file, an existing file only with ``force``, the folder must
        exist); both are checked before either is written.
        """
        inputs = tuple(inputs)
        path, js = check_result_paths(path, inputs=inputs, force=force)
        if path.suffix == ".npz":
            arrays: dict[str, Any] = dict(
                t=self.t, estimates=self.estimates, covariances=self.covariances, poses_gt=self.poses_gt,
                position_error=self.position_error, heading_error=self.heading_error,
                dr_position_error=self.dr_position_error, dr_heading_error=self.dr_heading_error,
                initial_pose=self.initial_pose,
            )
            atomic_write(path, lambda f: np.savez_compressed(f, **arrays), force=force, inputs=inputs,
                         what="localization result")
        else:
            cols = np.column_stack([self.t, self.estimates, self.poses_gt, self.position_error, self.heading_error])
            header = ",".join(["t"] + [f"est_{n}" for n in "x y z roll pitch yaw".split()]
                              + [f"gt_{n}" for n in "x y z roll pitch yaw".split()]
                              + ["position_error", "heading_error"])
            atomic_write(path, lambda f: np.savetxt(f, cols, delimiter=",", header=header, comments=""), force=force,
                         inputs=inputs, what="localization result")
        write_text(js, json.dumps(self.summary(), indent=2), force=force, inputs=inputs, what="localization summary")
        return path, js


def check_result_paths(path: str | Path, *, inputs: Iterable[str | os.PathLike[str] | None] = (),
                       force: bool = False) -> tuple[Path, Path]:
    """``(path, <stem>.json)`` of a localization result, both checked by ``auvgp_env.fileio.check_output``.

    Raises ``ValueError`` when ``path`` does not end in ``.npz`` or ``.csv`` and what
    ``check_output`` raises (input, special file, existing without ``force``, missing folder).
    """
    inputs = tuple(inputs)
    check_output(path, inputs=inputs, force=force, what="localization result")  # folders, devices: named first
    path = Path(path)
    if path.suffix not in (".npz", ".csv"):
        raise ValueError(f"--out must end in .npz or .csv, got {path.name!r}")
    js = path.with_suffix(".json")
    check_output(js, inputs=inputs, force=force, what="localization summary")
    return path, js


def initial_pose_offset(pose_gt: ArrayLike, offset_m: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """``pose_gt`` ``(6,)`` moved ``offset_m`` metres horizontally in a random direction (paper: ~20 m).

    Draws exactly one ``rng.uniform(0, 2π)`` (the direction, rad ENU); the environments and
    ``run_localization`` rely on that single draw for their seeded episodes.
    """
    p = np.asarray(pose_gt, dtype=np.float64).copy()
    a = rng.uniform(0.0, 2.0 * np.pi)
    p[:2] += float(offset_m) * np.array([np.cos(a), np.sin(a)])
    return p


def initial_pose_from_prior(pose_gt: ArrayLike, std_m: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """``pose_gt`` ``(6,)`` with an x, y error drawn from ``N(0, std_m² I)`` (m, map frame); the rest unchanged.

    The start of a consistency check: when ``std_m`` is the filter's own initial spread
    (``PFSettings.init_std``), the truth lies inside the first ping's 95 % ellipse on 95 % of the
    draws. A fixed offset (:func:`initial_pose_offset`) cannot test that: 20 m against a 15 m
    spread is always inside (NEES 1.8 < 5.99). Draws exactly one ``rng.standard_normal(2)``.
    """
    s = float(std_m)
    if not (math.isfinite(s) and s >= 0):
        raise ValueError(f"the initial x, y error std must be a finite distance >= 0 (m), got {std_m}")
    p = np.asarray(pose_gt, dtype=np.float64).copy()
    p[:2] += s * rng.standard_normal(2)
    return p


CHI2_2DOF_95 = 5.991464547107979  # 95 % quantile of a chi-square with 2 degrees of freedom


def consistency(estimates: ArrayLike, covariances: ArrayLike, truth: ArrayLike) -> tuple[float, float]:
    """``(coverage95, mean NEES)`` of x, y estimates ``(T, ≥2)`` with covariances ``(T, ≥2, ≥2)``
    (m, m²) against ``truth`` ``(T, ≥2)``: the fraction of steps whose truth lies in the 95 %
    ellipse, and the mean ``eᵀ C⁻¹ e`` (≈ 2 when consistent). A step whose covariance is not
    positive definite (a collapsed particle cloud) covers nothing: NEES inf unless the error is 0.
    ``(nan, nan)`` when no step has a covariance (an agent without one, e.g. dead reckoning).
    """
    e = np.asarray(estimates, dtype=np.float64)[:, :2] - np.asarray(truth, dtype=np.float64)[:, :2]
    C = np.asarray(covariances, dtype=np.float64)[:, :2, :2]
    det = C[:, 0, 0] * C[:, 1, 1] - C[:, 0, 1] * C[:, 1, 0]
    pd = np.isfinite(det) & (det > 0) & (C[:, 0, 0] > 0)
    if e.shape[0] == 0 or not pd.any():
        return float("nan"), float("nan")
    # 2 x 2 inverse in closed form: no per-step Python loop, no LinAlgError.
    with np.errstate(divide="ignore", invalid="ignore"):
        q = (C[:, 1, 1] * e[:, 0] ** 2 - (C[:, 0, 1] + C[:, 1, 0]) * e[:, 0] * e[:, 1] + C[:, 0, 0] * e[:, 1] ** 2) / det
    q = np.where(pd, q, np.where(np.all(e == 0.0, axis=1), 0.0, np.inf))
    return float(np.mean(q <= CHI2_2DOF_95)), float(np.mean(q))


def run_localization(
    mission: Mission,
    agent: Agent,
    initial_pose: ArrayLike | None = None,
    init_offset: float = 20.0,
    seed: int = 0,
    beams_per_ping: int | None = None,
) -> LocalizationResult:
    """Step ``agent`` through every ping of ``mission`` and score it against ``mission.poses_gt``.

    Args:
        mission: an ``auvgp_env.sim.mission.Mission`` (or anything with the same arrays).
        agent: an :class:`agents.base.Agent`; reset with ``initial_pose`` and ``seed``.
        initial_pose: ``(6,)`` initial estimate; default: the first ground-truth pose moved
            ``init_offset`` m in a seeded random direction.
        init_offset: horizontal offset of the default initial estimate (m).
        seed: seeds the offset direction and the agent.
        beams_per_ping: observation-level swath subsampling (None = every beam; the PF agent
            also subsamples to its own ``beams_per_ping``).
    """
    gt = np.asarray(mission.poses_gt, dtype=np.float64)
    T = gt.shape[0]
    if T == 0:
        raise ValueError("mission has no pings")
    # A repeated stamp would count one ping's evidence twice (dt = 0); a backwards one fails deep
    # inside the motion model. Either is refused here, naming the ping.
    check_increasing_times(np.asarray(mission.t, dtype=np.float64), "mission t")
    rng = np.random.default_rng(seed)
    if initial_pose is None:
        if not np.isfinite(init_offset) or init_offset < 0:
            raise ValueError(f"init_offset must be a finite distance >= 0 (m), got {init_offset}")
        initial_pose = initial_pose_offset(gt[0], init_offset, rng)
    init = np.asarray(initial_pose, dtype=np.float64).reshape(6)
    agent.reset(init, seed=int(rng.integers(2**31)))
    est = np.empty((T, 6))
    cov = np.empty((T, 6, 6))
    t0 = time.perf_counter()
    for k, obs in enumerate(observations_from_mission(mission, beams_per_ping)):
        agent.act(obs)
        est[k] = agent.estimate
        cov[k] = agent.covariance
    secs = time.perf_counter() - t0
    dr = np.asarray(mission.poses_dr, dtype=np.float64)
    pe = np.linalg.norm(est[:, :3] - gt[:, :3], axis=1)
    he = wrap_angle(est[:, 5] - gt[:, 5])
    dpe = np.linalg.norm(dr[:, :3] - gt[:, :3], axis=1)
    dhe = wrap_angle(dr[:, 5] - gt[:, 5])
    diag = getattr(agent, "diagnostics", None)
    dd = diag.as_dict() if diag is not None else {}
    cov95, nees = consistency(est, cov, gt)
    return LocalizationResult(
        t=np.asarray(mission.t, dtype=np.float64), estimates=est, covariances=cov, poses_gt=gt,
        position_error=pe, heading_error=he, dr_position_error=dpe, dr_heading_error=dhe,
        rmse_xyz=float(np.sqrt(np.mean(pe ** 2))), rmse_heading=float(np.sqrt(np.mean(he ** 2))),
        dr_rmse_xyz=float(np.sqrt(np.mean(dpe ** 2))), dr_rmse_heading=float(np.sqrt(np.mean(dhe ** 2))),
        final_covariance=cov[-1].copy(), initial_pose=init,
        diagnostics=dd, seconds=secs, n_failed=int(dd.get("n_failed_updates", 0)),
        n_offmap=int(dd.get("n_offmap_updates", 0)), lost=bool(dd.get("n_lost", 0)),
        n_offmap_pings=offmap_pings(mission, getattr(getattr(agent, "predictor", None), "extent", None)),
        coverage95=cov95, nees=nees,
    )


def offmap_pings(mission: Mission, extent: ArrayLike | None) -> int:
    """Pings whose ground-truth swath has more than half of its valid beams outside ``extent``
    ``(xmin, xmax, ymin, ymax)`` (m, map frame); 0 when ``extent`` is None."""
    if extent is None:
        return 0
    x0, x1, y0, y1 = (float(v) for v in np.asarray(extent, dtype=np.float64).reshape(4))
    sonar = getattr(mission, "sonar", None)
    mount = (0.0, 0.0, 0.0) if sonar is None else sonar.mount_xyz
    rpy = (0.0, 0.0, 0.0) if sonar is None else sonar.mount_rpy
    pts = georeference(np.asarray(mission.poses_gt, dtype=np.float64),
                       np.asarray(mission.beams, dtype=np.float64), mount, rpy)  # (T, B, 3); NaN: no return
    valid = np.asarray(mission.valid, dtype=bool) & np.all(np.isfinite(pts), axis=-1)
    with np.errstate(invalid="ignore"):
        out = (pts[..., 0] < x0) | (pts[..., 0] > x1) | (pts[..., 1] < y0) | (pts[..., 1] > y1)
    n_valid = valid.sum(axis=1)
    n_out = (out & valid).sum(axis=1)
    return int(np.count_nonzero((n_valid > 0) & (2 * n_out > n_valid)))


# ---------------------------------------------------------------------- CLI
def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``auvgp localize``."""
    parser.add_argument("--map", required=True, help="SVGP map file (maps.svgp_map.SVGPMap.save output)")
    parser.add_argument("--mission", required=True, help="mission file (auvgp_env.sim.mission.Mission.save output)")
    parser.add_argument("--particles", type=int, default=60, help="number of particles J")
    parser.add_argument("--predictor", choices=predictor_names(), default="raster",
                        help="map query path: precomputed raster grid (fast) or exact compiled SVGP predictive")
    parser.add_argument("--raster-resolution", type=float, default=1.0, help="raster grid spacing (m)")
    parser.add_argument("--init-offset", type=float, default=20.0,
                        help="horizontal offset of the initial estimate from the true start pose (m)")
    parser.add_argument("--init-std", type=float, default=15.0, help="initial particle spread std in x and y (m)")
    parser.add_argument("--init-yaw-std-deg", type=float, default=3.0, help="initial particle spread std in yaw (deg)")
    parser.add_argument("--measurement-noise", type=float, default=0.5,
                        help="std of a beam's measured depth, sqrt(Q_z) (m)")
    parser.add_argument("--beams", type=int, default=32, help="beams per ping used in each update, evenly across the swath")
    parser.add_argument("--yaw-noise", type=float, default=0.01,
                        help="yaw process noise std per sqrt-second (rad/sqrt(s)); 0.01 = paper's variance 1e-4 at 1 Hz")
    parser.add_argument("--xy-noise", type=float, default=0.1, help="x/y process noise std per sqrt-second (m/sqrt(s))")
    parser.add_argument("--resampler", choices=resampler_names(), default="residual",
                        help="resampling scheme (the paper uses residual)")
    parser.add_argument("--beam-likelihood", choices=BEAM_LIKELIHOODS, default="gaussian",
                        help="per-beam likelihood: gaussian (the paper's) or a robust one for gross outlier "
                        "beams (student_t, nu = 4; outlier_mixture, 5 %% uniform over 100 m)")
    add_likelihood_arguments(parser)
    parser.add_argument("--seed", type=int, default=0, help="seed of the initial offset and the filter")
    parser.add_argument("--max-memory", type=parse_size, default=None, metavar="SIZE",
                        help="memory limit such as 8G (default: $AUVGP_MAX_MEMORY or half the RAM)")
    parser.add_argument("--out", required=True,
                        help="output file: .npz (or .csv) trajectory and errors, plus <stem>.json summary; "
                        "its folder must exist")
    add_force_argument(parser)


def settings_from_args(args: argparse.Namespace) -> PFSettings:
    """The :class:`agents.pf_agent.PFSettings` of ``auvgp localize``'s options (validated)."""
    st = PFSettings(
        particles=args.particles, measurement_noise_std=args.measurement_noise, beams_per_ping=args.beams,
        xy_noise=args.xy_noise, yaw_noise=args.yaw_noise, init_std=args.init_std,
        init_yaw_std_deg=args.init_yaw_std_deg, resampler=args.resampler, predictor=args.predictor,
        raster_resolution=args.raster_resolution, beam_likelihood=getattr(args, "beam_likelihood", "gaussian"),
        **likelihood_settings(args),
    )
    st.validate()
    return st


def cli_main(args: argparse.Namespace) -> int:
    """Load map and mission, run the PF agent, write results, print RMSEs."""
    for name in ("map", "mission"):
        if not Path(getattr(args, name)).exists():
            raise FileNotFoundError(f"--{name} file not found: {getattr(args, name)}")
    inputs = [args.map, args.mission]
    check_result_paths(args.out, inputs=inputs, force=args.force)  # before the run, not after
    st = settings_from_args(args)
    svgp = SVGPMap.load(args.map)
    # particles x beams (x S for the exact predictor), before any particle exists
    check_filter_memory(st.particles, st.beams_per_ping, svgp.num_inducing if st.predictor == "compiled" else 0,
                        limit=getattr(args, "max_memory", None), flag="--max-memory")
    mission = Mission.load(args.mission)
    pred = make_predictor(st.predictor, svgp, resolution_m=st.raster_resolution)
    agent = make_pf_agent(pred, st, mission.sonar)
    res = run_localization(mission, agent, init_offset=args.init_offset, seed=args.seed)
    out, js = res.save(args.out, force=args.force, inputs=inputs)
    print(f"PF  RMSE position {res.rmse_xyz:.3f} m, heading {np.degrees(res.rmse_heading):.3f} deg "
          f"({res.t.size} pings, {res.seconds:.2f} s)")
    print(f"DR  RMSE position {res.dr_rmse_xyz:.3f} m, heading {np.degrees(res.dr_rmse_heading):.3f} deg")
    for line in res.warnings():
        print(line, file=sys.stderr)
    print(f"wrote {out} and {js}")
    return 0
