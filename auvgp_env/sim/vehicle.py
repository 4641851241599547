"""Kinematic AUV that follows a waypoint plan at constant depth or constant altitude.

The path is built geometrically, not by stepping a controller: the waypoint polyline gets a
circular fillet of radius ``speed / max_turn_rate`` at every corner (smaller where the
neighbouring segments are too short, in which case the vehicle slows down in that turn so the
turn rate bound still holds). The path is then sampled at the fixed time step (the ping period)
by arc length, all in numpy. In altitude mode the seabed under the track is smoothed along the
track and the vehicle keeps ``altitude`` above the smoothed profile, pitching to follow it.
Ground-truth odometry is derived from the sampled poses with
:func:`auvgp_env.sim.dead_reckoning.odometry_from_poses`, so integrating it reproduces the poses.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import gaussian_filter1d

from auvgp_env.sim.dead_reckoning import odometry_from_poses, propagate_poses
from auvgp_env.sim.geometry import wrap_angle
from auvgp_env.sim.planner import Plan
from auvgp_env.sim.terrain import Terrain

__all__ = [
    "MIN_DEPTH",
    "VehicleConfig",
    "Trajectory",
    "follow_plan",
    "path_geometry",
    "cap_depth",
    "altitude_hold_depth",
    "kinematic_step",
]

# A corner tighter than this radius (m) means the plan doubles back on itself.
_MIN_RADIUS = 1e-3

# Shallowest depth (m below the surface) an altitude-holding vehicle flies at: over shoals it
# stays here instead of surfacing. One value for the survey simulator and the step API.
MIN_DEPTH = 2.0


@dataclass(frozen=True)
class VehicleConfig:
    """Kinematics of the AUV.

    Attributes:
        speed: cruise speed over ground (m/s), horizontal.
        max_turn_rate_deg: largest yaw rate (deg/s); sets the turn radius ``speed / rate``.
        depth: constant depth below the surface (m, positive down) — depth mode.
        altitude: constant height above the (smoothed) seabed (m) — altitude mode (needs a terrain).
            Exactly one of ``depth`` and ``altitude`` must be set.
        smoothing_m: length scale (m, along track) of the Gaussian smoothing of the seabed profile.
        max_pitch_deg: pitch limit (deg).
        min_depth: in altitude mode the vehicle never rises above this depth (m below the surface):
            over shoals it flies at ``-min_depth`` instead of at ``altitude``.
    """

    speed: float = 1.5
    max_turn_rate_deg: float = 6.0
    depth: float | None = None
    altitude: float | None = 20.0
    smoothing_m: float = 15.0
    max_pitch_deg: float = 20.0
    min_depth: float = MIN_DEPTH

    def __post_init__(self) -> None:
        if not (np.isfinite(self.speed) and self.speed > 0):
            raise ValueError(f"vehicle speed must be positive (m/s), got {self.speed}")
        if not (np.isfinite(self.max_turn_rate_deg) and self.max_turn_rate_deg > 0):
            raise ValueError(f"max_turn_rate_deg must be positive (deg/s), got {self.max_turn_rate_deg}")
        if (self.depth is None) == (self.altitude is None):
            raise ValueError("set exactly one of depth (constant-depth mode) and altitude (terrain-following mode)")
        if self.depth is not None and not (np.isfinite(self.depth) and self.depth >= 0):
            raise ValueError(f"depth must be >= 0 m below the surface, got {self.depth}")
        if self.altitude is not None and not (np.isfinite(self.altitude) and self.altitude > 0):
            raise ValueError(f"altitude must be positive (m above the seabed), got {self.altitude}")
        if not (np.isfinite(self.smoothing_m) and self.smoothing_m >= 0):
            raise ValueError(f"smoothing_m must be >= 0 (m), got {self.smoothing_m}")
        if not (np.isfinite(self.min_depth) and self.min_depth >= 0):
            raise ValueError(f"min_depth must be >= 0 m below the surface, got {self.min_depth}")
        if not (0 < self.max_pitch_deg < 90):
            raise ValueError(f"max_pitch_deg must be in (0, 90) degrees, got {self.max_pitch_deg}")

    @property
    def turn_radius(self) -> float:
        """Turn radius at cruise speed (m)."""
        return float(self.speed / np.deg2rad(self.max_turn_rate_deg))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict."""
        return asdict(self)


@dataclass(frozen=True)
class Trajectory:
    """Vehicle ground truth sampled every ping: ``t`` (T,) s, ``poses`` (T, 6) map frame,
    ``odometry`` (T, 6) true body-frame odometry, ``section`` (T,) int8 plan section code,
    ``n_slowed_turns``: corners flown below cruise speed to respect the turn-rate bound,
    ``n_depth_limited``: pings where altitude mode was capped at ``min_depth`` below the surface."""

    t: NDArray[np.float64]
    poses: NDArray[np.float64]
    odometry: NDArray[np.float64]
    section: NDArray[np.int8]
    n_slowed_turns: int = 0
    n_depth_limited: int = 0


def path_geometry(plan: Plan, radius: float) -> dict[str, NDArray]:
    """Pieces of the filleted path: alternating lines and arcs.

    Returns arrays per piece: ``p0`` (n, 2) start point, ``psi0`` start heading (rad), ``kappa``
    signed curvature (1/m, 0 for lines), ``length`` (m), ``radius`` (inf for lines), ``segment``
    index of the plan segment the piece belongs to (an arc belongs to its incoming segment).
    """
    w = plan.waypoints
    D = np.diff(w, axis=0)
    L = np.linalg.norm(D, axis=1)
    if np.any(L <= 1e-9):
        raise ValueError("plan has repeated consecutive waypoints (zero-length segment); remove them")
    psi = np.arctan2(D[:, 1], D[:, 0])
    n_seg = L.size
    phi = wrap_angle(psi[1:] - psi[:-1])  # signed turn at each interior waypoint
    # Half of each interior segment (all of an end segment) is available to each corner's fillet.
    avail_in = np.where(np.arange(n_seg - 1) == 0, L[:-1], 0.5 * L[:-1])
    avail_out = np.where(np.arange(1, n_seg) == n_seg - 1, L[1:], 0.5 * L[1:])
    avail = np.minimum(avail_in, avail_out)
    half = np.abs(phi) / 2.0
    straight = np.abs(phi) < 1e-9
    tan_half = np.tan(np.where(straight, 0.1, np.minimum(half, np.pi / 2 - 1e-12)))
    r_fit = avail / tan_half
    r = np.where(straight, np.inf, np.minimum(radius, r_fit))
    if np.any(r < _MIN_RADIUS):
        k = int(np.argmax(r < _MIN_RADIUS)) + 1
        raise ValueError(
            f"the plan turns back on itself at waypoint {k} (turn of {np.degrees(phi[k - 1]):.1f} deg with "
            "too little room for a turn); add a connector segment"
        )
    tau = np.where(straight, 0.0, np.where(straight, 0.0, r) * tan_half)  # tangent length per corner
    tau_start = np.concatenate([[0.0], tau])  # tangent at the start of each segment
    tau_end = np.concatenate([tau, [0.0]])
    u = D / L[:, None]
    line_p0 = w[:-1] + tau_start[:, None] * u
    line_len = np.maximum(L - tau_start - tau_end, 0.0)
    arc_p0 = w[1:-1] - tau[:, None] * u[:-1]
    arc_len = np.where(straight, 0.0, np.where(straight, 1.0, r) * np.abs(phi))
    kappa = np.where(straight, 0.0, np.sign(phi) / np.where(straight, 1.0, r))
    n = 2 * n_seg - 1
    out = {
        "p0": np.empty((n, 2)),
        "psi0": np.empty(n),
        "kappa": np.zeros(n),
        "length": np.empty(n),
        "radius": np.full(n, np.inf),
        "segment": np.empty(n, dtype=np.int64),
    }
    out["p0"][0::2] = line_p0
    out["p0"][1::2] = arc_p0
    out["psi0"][0::2] = psi
    out["psi0"][1::2] = psi[:-1]
    out["kappa"][1::2] = kappa
    out["length"][0::2] = line_len
    out["length"][1::2] = arc_len
    out["radius"][1::2] = r
    out["segment"][0::2] = np.arange(n_seg)
    out["segment"][1::2] = np.arange(n_seg - 1)
    return out


def _eval_pieces(geo: dict[str, NDArray], idx: NDArray[np.int64], s: NDArray[np.float64]):
    """Points (n, 2) and headings (n,) at local arc length ``s`` along pieces ``idx``."""
    p0 = geo["p0"][idx]
    psi0 = geo["psi0"][idx]
    k = geo["kappa"][idx]
    psi = psi0 + k * s
    arc = k != 0.0
    ks = np.where(arc, k, 1.0)
    dx = np.where(arc, (np.sin(psi) - np.sin(psi0)) / ks, s * np.cos(psi0))
    dy = np.where(arc, (np.cos(psi0) - np.cos(psi)) / ks, s * np.sin(psi0))
    return p0 + np.stack([dx, dy], axis=-1), psi


def follow_plan(plan: Plan, config: VehicleConfig, dt: float, terrain: Terrain | None = None) -> Trajectory:
    """Fly ``plan`` with ``config`` and sample the ground truth every ``dt`` seconds (the ping period).

    Returns a :class:`Trajectory` starting at the first waypoint at ``t = 0`` and ending at the last
    full time step before the end of the path. Altitude mode needs ``terrain``; the whole track
    must lie over it.
    """
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"time step dt must be positive (s), got {dt}")
    if config.altitude is not None and terrain is None:
        raise ValueError("altitude mode needs the terrain; pass terrain= or use depth mode")
    geo = path_geometry(plan, config.turn_radius)
    omega_max = np.deg2rad(config.max_turn_rate_deg)
    speed = np.minimum(config.speed, omega_max * geo["radius"])
    n_slowed = int(np.count_nonzero((speed < config.speed * (1 - 1e-12)) & (geo["length"] > 0)))
    dur = geo["length"] / speed
    t_start = np.concatenate([[0.0], np.cumsum(dur)])
    total = t_start[-1]
    n_t = int(np.floor(total / dt + 1e-9)) + 1
    if n_t < 2:
        raise ValueError(f"the plan is too short ({plan.length:.2f} m) for even one {dt} s step at {config.speed} m/s")
    t = np.arange(n_t, dtype=np.float64) * np.float64(dt)
    idx = np.clip(np.searchsorted(t_start, t, side="right") - 1, 0, len(dur) - 1)
    s_loc = np.minimum((t - t_start[idx]) * speed[idx], geo["length"][idx])
    xy, psi = _eval_pieces(geo, idx, s_loc)
    s_cum = np.concatenate([[0.0], np.cumsum(geo["length"])])[idx] + s_loc

    poses = np.zeros((n_t, 6))
    poses[:, :2] = xy
    poses[:, 5] = wrap_angle(psi)
    n_capped = 0
    if config.depth is not None:
        poses[:, 2] = -config.depth
    else:
        assert terrain is not None and config.altitude is not None
        h = terrain.height(xy[:, 0], xy[:, 1])
        bad = ~np.isfinite(h)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise ValueError(
                f"the track leaves the terrain at t = {t[k]:.1f} s, (x, y) = ({xy[k, 0]:.1f}, {xy[k, 1]:.1f}) m; "
                f"terrain extent is {terrain.extent}; plan inside it"
            )
        step = max(config.speed * dt, 1e-9)
        sigma = config.smoothing_m / step
        hs = gaussian_filter1d(h, sigma, mode="nearest") if sigma > 0 else h
        z, capped = cap_depth(hs + config.altitude, config.min_depth)
        n_capped = int(np.count_nonzero(capped))
        dz = np.gradient(z, s_cum) if n_t > 2 else np.zeros(n_t)
        # Only differences of arc length matter; repeated s (none with speed > 0) would give inf.
        pitch = -np.arctan(dz)
        lim = np.deg2rad(config.max_pitch_deg)
        poses[:, 2] = z
        poses[:, 4] = np.clip(pitch, -lim, lim)
    odom = odometry_from_poses(poses, t)
    section = plan.codes[geo["segment"][idx]]
    return Trajectory(t=t, poses=poses, odometry=odom, section=section, n_slowed_turns=n_slowed,
                      n_depth_limited=n_capped)


def cap_depth(z: ArrayLike, min_depth: float = MIN_DEPTH) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Vertical positions ``z`` (m, map frame, up positive) capped at ``-min_depth``, and where the cap applied."""
    z = np.asarray(z, dtype=np.float64)
    capped = z > -min_depth
    return np.where(capped, -min_depth, z), capped


def altitude_hold_depth(
    terrain: Terrain, x: float, y: float, altitude: float, z_now: float, min_depth: float = MIN_DEPTH
) -> float:
    """Vertical position (m, map frame) that holds ``altitude`` (m) above the seabed at ``(x, y)`` (m).

    Never above ``-min_depth`` (as :func:`follow_plan`, without its along-track smoothing);
    off the terrain the vehicle holds its current ``z_now``.
    """
    h = float(terrain.height(np.array([x]), np.array([y]))[0])
    if not math.isfinite(h):
        return z_now
    return min(h + altitude, -min_depth)


def kinematic_step(
    pose: NDArray[np.float64],
    speed: float,
    yaw_rate: float,
    dt: float,
    terrain: Terrain,
    altitude: float,
    min_depth: float = MIN_DEPTH,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One step of level flight at ``altitude`` (m) over ``terrain``: the next pose ``(6,)`` and its true odometry.

    The body velocity ``[speed, 0, w]`` (m/s) and yaw rate ``yaw_rate`` (rad/s) are held over
    ``dt`` (s) in the start-of-step body frame (the motion model of
    :func:`auvgp_env.sim.dead_reckoning.propagate_poses`); the heave ``w`` reaches the altitude-hold
    depth (:func:`altitude_hold_depth`) below the horizontal end point. Roll and pitch stay zero:
    the vertical motion is a heave, not a pitch. Returns ``(pose, odometry)``, odometry
    ``[u, v, w, p, q, r]`` body frame.
    """
    # numpy's cos/sin, as kinematic_step_batch: libm's may round differently (CPU-dependent SIMD paths),
    # and the vector envs' rows must equal the single env bit for bit.
    c, s = float(np.cos(pose[5])), float(np.sin(pose[5]))
    xn, yn = pose[0] + c * speed * dt, pose[1] + s * speed * dt
    w = (altitude_hold_depth(terrain, xn, yn, altitude, pose[2], min_depth) - pose[2]) / dt
    odo_true = np.array([speed, 0.0, w, 0.0, 0.0, yaw_rate])
    new = propagate_poses(pose, odo_true, dt)
    new[3:5] = 0.0
    return new, odo_true
