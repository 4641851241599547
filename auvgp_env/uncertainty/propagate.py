"""Uncertainty propagation for a whole mission (paper Sec. III-C), and the ``auvgp propagate`` command.

:func:`propagate_mission` runs the EKF over the mission's dead reckoning
(:func:`auvgp_env.uncertainty.ekf.ekf_dr_covariance`) for the pose covariance ``W_t`` of every
ping, then the sigma-point transform (:func:`auvgp_env.uncertainty.sigma_points.propagate_beams`)
for every beam, and returns the :class:`~auvgp_env.uncertainty.inputs.UncertainInputs` dataset.
:class:`PropagationConfig` holds the settings (defaults follow the paper).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from auvgp_env.fileio import add_force_argument, check_output
from auvgp_env.limits import FLOAT64_BYTES, check_memory, parse_size
from auvgp_env.sim.mission import Mission
from auvgp_env.sim.navigation import navigation_state_covariance
from auvgp_env.uncertainty.ekf import (
    DEFAULT_RATE_FLOOR,
    DEFAULT_VELOCITY_FLOOR,
    ekf_dr_covariance,
    ekf_dr_state_covariance,
    euler_to_twist_jacobian,
    odometry_noise_covariance,
)
from auvgp_env.uncertainty.inputs import UncertainInputs, default_ui_path
from auvgp_env.uncertainty.sigma_points import DEFAULT_ANGULAR_STD_DEG, DEFAULT_CHUNK_BEAMS, propagate_beams

__all__ = [
    "PropagationConfig",
    "propagate_mission",
    "mission_process_noise",
    "propagation_nbytes",
    "local_frame_offset",
    "LOCAL_FRAME_M",
    "add_cli_arguments",
    "cli_main",
]


@dataclass(frozen=True)
class PropagationConfig:
    """Settings of :func:`propagate_mission` (units in the names/docs; defaults follow the paper).

    Attributes:
        kappa: sigma-point parameter (paper: 0).
        yaw_rate_std: yaw-rate noise std (rad/s) for the EKF; ``None`` reads the mission metadata.
        process_noise_factor: multiplier on the yaw-rate std in ``Q_c`` (the paper scales ``W``
            with the yaw noise level).
        velocity_std: floor on the ``u, v, w`` noise std (m/s).
        rate_std: floor on the ``p, q, r`` noise std (rad/s).
        p0_position_std: initial pose position std (m).
        p0_angle_std: initial roll/pitch/yaw std (rad).
        range_std: sonar range noise std (m); ``None`` uses ``mission.sonar.range_noise_std``.
        angular_std_deg: across-beam pointing std (deg) in ``Omega``.
        depth_attitude_update: fuse the mission's depth/roll/pitch sensors in the EKF (the mission's
            DR does not, so off by default).
        chunk_beams: beams per batch.
    """

    kappa: float = 0.0
    yaw_rate_std: float | None = None
    process_noise_factor: float = 1.0
    velocity_std: float = DEFAULT_VELOCITY_FLOOR
    rate_std: float = DEFAULT_RATE_FLOOR
    p0_position_std: float = 0.01
    p0_angle_std: float = 1e-4
    range_std: float | None = None
    angular_std_deg: float = DEFAULT_ANGULAR_STD_DEG
    depth_attitude_update: bool = False
    chunk_beams: int = DEFAULT_CHUNK_BEAMS

    def __post_init__(self) -> None:
        # name -> (CLI flag, None allowed): every setting is a finite number >= 0
        checks = {
            "kappa": ("--kappa", False), "yaw_rate_std": ("--yaw-rate-std", True),
            "process_noise_factor": ("--process-noise-factor", False), "velocity_std": ("", False),
            "rate_std": ("", False), "p0_position_std": ("", False), "p0_angle_std": ("", False),
            "range_std": ("--range-std", True), "angular_std_deg": ("--angular-std-deg", False),
        }
        for name, (flag, optional) in checks.items():
            v = getattr(self, name)
            if v is None and optional:
                continue
            label = f"{name} ({flag})" if flag else name
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not (
                    np.isfinite(v) and v >= 0):
                raise ValueError(f"PropagationConfig {label} must be a finite number >= 0, got {v!r}")
        if isinstance(self.chunk_beams, bool) or int(self.chunk_beams) != self.chunk_beams or self.chunk_beams < 1:
            raise ValueError(f"PropagationConfig chunk_beams (--chunk-beams) must be an integer >= 1, got "
                             f"{self.chunk_beams!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (stored in the UI metadata)."""
        return asdict(self)


# Bytes per propagated beam: the UI dataset's 24 float64 (mean, cov, cov_xy, DR and GT points,
# two int64 indices), held twice (accumulator and result); per ping the 6x6 covariance W and
# the EKF's temporaries; per beam of a chunk about 4 kB of sigma-point temporaries (generic path).
_UI_BEAM_BYTES = 2 * 24 * FLOAT64_BYTES
_PING_BYTES = 4 * 36 * FLOAT64_BYTES
_CHUNK_BEAM_BYTES = 4096


def propagation_nbytes(n_pings: int, n_beams: int, chunk_beams: int) -> float:
    """Estimated peak memory (bytes) of propagating ``n_beams`` valid beams over ``n_pings`` pings."""
    return float(n_beams) * _UI_BEAM_BYTES + float(n_pings) * _PING_BYTES + float(chunk_beams) * _CHUNK_BEAM_BYTES


def mission_process_noise(mission: Mission, config: PropagationConfig = PropagationConfig()) -> NDArray[np.float64]:
    """``Q_c`` ``(6, 6)`` for a mission: yaw-rate std from the metadata (x factor), floors elsewhere.

    Components the mission's ``dr_noise.other_std`` corrupts use that std when above the floor.
    """
    md = mission.metadata or {}
    yaw = config.yaw_rate_std
    if yaw is None:
        yaw = md.get("yaw_rate_std", (md.get("dr_noise") or {}).get("yaw_rate_std"))
    if yaw is None:
        raise ValueError(
            "the mission metadata has no 'yaw_rate_std'; pass PropagationConfig(yaw_rate_std=...) (rad/s)"
        )
    other = np.asarray((md.get("dr_noise") or {}).get("other_std", [0.0] * 5), dtype=np.float64)
    vel = np.maximum(config.velocity_std, other[:3])
    rates = np.maximum(config.rate_std, other[3:5])
    return odometry_noise_covariance(float(yaw), config.process_noise_factor, vel, rates)


# A mission farther than this (m) from its map frame's origin is propagated in a local frame.
LOCAL_FRAME_M = 10_000.0


def local_frame_offset(poses: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(3,)`` offset (m) of the frame :func:`propagate_mission` works in: zero near the origin.

    ``W`` is the covariance of the *left* (map-frame) SE(3) perturbation, whose translation part
    holds ``x^ N da`` (a rotation about the frame's origin moves the vehicle by ``|x| da``). The EKF
    itself is translation-invariant, but that term, and the sigma points' second-order error
    (about ``|phi|^2 |x| / 2``), grow with the distance ``|x|`` from the origin. A projected terrain
    keeps its CRS's metres (a UTM survey at ``|x|`` ~ 6.5e6 m): there every beam's covariance
    needed repair and ``sigma_xy`` came out ~1000 km (measured on a 240 m survey). A mission whose
    DR track lies farther than :data:`LOCAL_FRAME_M` from the origin is therefore propagated about
    its first DR position rounded to 1 km, and the means shifted back; missions near the origin
    (procedural terrains, lon/lat grids projected about their centre) are propagated as they are.
    """
    xy = np.asarray(poses, dtype=np.float64)[:, :2]
    if not xy.size or float(np.max(np.abs(xy))) <= LOCAL_FRAME_M:
        return np.zeros(3)
    return np.array([float(np.round(xy[0, 0], -3)), float(np.round(xy[0, 1], -3)), 0.0])


def _shifted(poses: NDArray[np.float64], offset: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.array(poses, dtype=np.float64, copy=True)
    out[:, :3] -= offset
    return out


def _navigation_covariance(mission: Mission, poses_dr: NDArray[np.float64], Q_c: NDArray[np.float64],
                           P0: NDArray[np.float64], da: tuple[float, float, float] | None) -> NDArray[np.float64]:
    """``W_t`` ``(T, 6, 6)`` of the mission's navigation: the EKF over its dead reckoning (the AUV,
    the paper), or the survey platform's own (``metadata["navigation"]``, :mod:`auvgp_env.sim.navigation`)
    mapped to the SE(3) perturbation by the same Jacobian as the EKF's."""
    def dr_state_cov(a: int, b: int, P0_seg: NDArray[np.float64]) -> NDArray[np.float64]:
        return ekf_dr_state_covariance(poses_dr[a:b + 1], mission.odometry[a:b + 1], mission.t[a:b + 1], Q_c,
                                       P0_seg, da)

    P = navigation_state_covariance(mission.metadata.get("navigation"), mission.t, dr_state_cov, mission.dr_noise)
    if P is None:
        return ekf_dr_covariance(poses_dr, mission.odometry, mission.t, Q_c, P0, da)
    J = euler_to_twist_jacobian(poses_dr)
    W = J @ P @ np.swapaxes(J, -1, -2)
    return 0.5 * (W + np.swapaxes(W, -1, -2))


def propagate_mission(mission: Mission, config: PropagationConfig = PropagationConfig(),
                      max_memory: int | str | None = None) -> UncertainInputs:
    """The UI dataset of a mission: EKF DR covariance at every ping, then sigma points per beam.

    Far from its frame's origin (a projected terrain's CRS metres) the mission is propagated in a
    local frame and the points shifted back (:func:`local_frame_offset`); the result is in the
    mission's map frame either way, and carries the mission's CRS (``metadata["projection"]``).

    ``max_memory`` (bytes or ``"8G"``) overrides the memory limit (:mod:`auvgp_env.limits`),
    checked before the propagation allocates anything.
    """
    check_memory(propagation_nbytes(mission.n_pings, mission.n_valid, config.chunk_beams),
                 f"propagating {mission.n_valid} beams of {mission.n_pings} pings", max_memory)
    Q_c = mission_process_noise(mission, config)
    P0 = np.array([config.p0_position_std] * 3 + [config.p0_angle_std] * 3) ** 2
    da = None
    if config.depth_attitude_update:
        dn = mission.dr_noise
        if dn is None:
            raise ValueError("depth_attitude_update needs dr_noise (depth_std, attitude_std) in the mission metadata")
        da = (max(dn.depth_std, 1e-6), max(dn.attitude_std, 1e-9), max(dn.attitude_std, 1e-9))
    off = local_frame_offset(mission.poses_dr)
    poses_dr, poses_gt = _shifted(mission.poses_dr, off), _shifted(mission.poses_gt, off)
    W = _navigation_covariance(mission, poses_dr, Q_c, P0, da)
    sonar = mission.sonar
    range_std = sonar.range_noise_std if config.range_std is None else config.range_std
    md = {
        "config": config.to_dict(),
        "Q_c_std": np.sqrt(np.diag(Q_c)).tolist(),
        "mission_metadata": mission.metadata,
        "sonar": sonar.to_dict() if hasattr(sonar, "to_dict") else {},
    }
    if mission.crs is not None:  # the frame of the means and covariances: maps trained on them inherit it
        md["projection"] = mission.crs
    if off.any():
        md["local_frame_offset_m"] = off.tolist()
    ui = propagate_beams(
        poses_dr,
        W,
        mission.beams,
        mission.valid,
        range_std=range_std,
        angular_std=float(np.deg2rad(config.angular_std_deg)),
        mount_xyz=sonar.mount_xyz,
        mount_rpy=sonar.mount_rpy,
        kappa=config.kappa,
        chunk_beams=config.chunk_beams,
        gt_poses=poses_gt,
        metadata=md,
    )
    if off.any():  # back in the mission's map frame (covariances do not change with a translation)
        ui.mean += off
        ui.dr_points += off
        if ui.gt_points is not None:
            ui.gt_points += off
    return ui


# ---------------------------------------------------------------------------------------------- CLI
def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``auvgp propagate``."""
    d = PropagationConfig()
    parser.add_argument("mission", metavar="MISSION", help="mission .npz written by `auvgp simulate`")
    parser.add_argument("--out", default=None,
                        help="output UI dataset .npz (default: MISSION with suffix .ui.npz); its folder must exist")
    add_force_argument(parser)
    parser.add_argument("--kappa", type=float, default=d.kappa, help="sigma-point parameter kappa (dimensionless, >= 0)")
    parser.add_argument("--yaw-rate-std", type=float, default=None,
                        help="yaw-rate noise std for the EKF (rad/s); default: the mission's metadata")
    parser.add_argument("--process-noise-factor", type=float, default=d.process_noise_factor,
                        help="multiplier on the yaw-rate std in the EKF process noise (dimensionless)")
    parser.add_argument("--range-std", type=float, default=None,
                        help="sonar range noise std (m); default: the mission's sonar configuration")
    parser.add_argument("--angular-std-deg", type=float, default=d.angular_std_deg,
                        help="across-beam pointing noise std (deg)")
    parser.add_argument("--depth-attitude-update", action="store_true",
                        help="fuse the depth (m) and roll/pitch (rad) sensors in the EKF")
    parser.add_argument("--chunk-beams", type=int, default=d.chunk_beams,
                        help="beams per batch (count); bounds memory at about 1 kB per beam")
    parser.add_argument("--max-memory", type=parse_size, default=None, metavar="SIZE",
                        help="memory limit such as 8G (default: $AUVGP_MAX_MEMORY or half the RAM)")


def cli_main(args: argparse.Namespace) -> int:
    """Run ``auvgp propagate``: load the mission, propagate, save, print a summary."""
    t0 = time.perf_counter()
    mission = Mission.load(args.mission)
    out = args.out or default_ui_path(args.mission)
    check_output(out, inputs=[args.mission], force=args.force, what="UI dataset")  # before the propagation
    config = PropagationConfig(
        kappa=args.kappa,
        yaw_rate_std=args.yaw_rate_std,
        process_noise_factor=args.process_noise_factor,
        range_std=args.range_std,
        angular_std_deg=args.angular_std_deg,
        depth_attitude_update=args.depth_attitude_update,
        chunk_beams=args.chunk_beams,
    )
    ui = propagate_mission(mission, config, max_memory=args.max_memory)
    ui.save(out, force=args.force, inputs=[args.mission])
    st = ui.stats
    print(f"beams: {st['n_beams']} propagated, {st['n_skipped_nan']} skipped (no return / NaN), "
          f"{st['n_repaired']} repaired covariances, {st['n_zero_noise']} zero-noise")
    print(f"sigma_xy: mean {st['mean_sigma_xy']:.3f} m, max {st['max_sigma_xy']:.3f} m")
    print(f"time: {time.perf_counter() - t0:.2f} s -> {out}")
    return 0
