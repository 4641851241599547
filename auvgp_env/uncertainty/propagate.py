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
from auvgp_env.uncertainty.ekf import (
    DEFAULT_RATE_FLOOR,
    DEFAULT_VELOCITY_FLOOR,
    ekf_dr_covariance,
    odometry_noise_covariance,
)
from auvgp_env.uncertainty.inputs import UncertainInputs, default_ui_path
from auvgp_env.uncertainty.sigma_points import DEFAULT_ANGULAR_STD_DEG, DEFAULT_CHUNK_BEAMS, propagate_beams

__all__ = [
    "PropagationConfig",
    "propagate_mission",
    "mission_process_noise",
    "propagation_nbytes",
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


def propagate_mission(mission: Mission, config: PropagationConfig = PropagationConfig(),
                      max_memory: int | str | None = None) -> UncertainInputs:
    """The UI dataset of a mission: EKF DR covariance at every ping, then sigma points per beam.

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
    W = ekf_dr_covariance(mission.poses_dr, mission.odometry, mission.t, Q_c, P0, da)
    sonar = mission.sonar
    range_std = sonar.range_noise_std if config.range_std is None else config.range_std
    md = {
        "config": config.to_dict(),
        "Q_c_std": np.sqrt(np.diag(Q_c)).tolist(),
        "mission_metadata": mission.metadata,
        "sonar": sonar.to_dict() if hasattr(sonar, "to_dict") else {},
    }
    return propagate_beams(
        mission.poses_dr,
        W,
        mission.beams,
        mission.valid,
        range_std=range_std,
        angular_std=float(np.deg2rad(config.angular_std_deg)),
        mount_xyz=sonar.mount_xyz,
        mount_rpy=sonar.mount_rpy,
        kappa=config.kappa,
        chunk_beams=config.chunk_beams,
        gt_poses=mission.poses_gt,
        metadata=md,
    )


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
