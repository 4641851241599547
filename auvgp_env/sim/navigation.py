"""Survey platforms: how a survey's soundings are positioned, and how well.

A map is only as well registered as the navigation its soundings are georeferenced with. The
paper's survey is the AUV's own dead reckoning, which drifts; terrain-relative navigation in
practice localizes on a *prior* map from a separately navigated survey. Three platforms:

| platform | navigation (``Mission.poses_dr``) | error |
| --- | --- | --- |
| ``"auv"`` | dead reckoning: the integrated noisy DVL/IMU odometry (the paper, Tables I and II) | grows without bound |
| ``"vessel"`` | a surface vessel: GNSS position with a first-order Gauss-Markov error (``gnss_std``, ``gnss_tau_s``) and GNSS heading (``heading_std_deg``); the echosounder at the surface (``draft``), so the footprint and the line spacing grow with the water depth | ~``gnss_std``, no drift |
| ``"auv_usbl"`` | an INS-grade AUV: its dead reckoning tied to USBL fixes every ``fix_interval_s`` (and at the start and end), post-processed (each fix's residual spread linearly over the dead reckoning between fixes), a gyrocompass heading (``heading_std_deg``), and depth, roll and pitch from its pressure sensor and IMU (the mission's ``depth_attitude``) | ~``fix_std``, no drift |

:func:`navigate` makes the navigation poses of a platform from the true trajectory and the
noisy odometry; :func:`navigation_state_covariance` gives their covariance on the Euler state
``[x, y, z, roll, pitch, yaw]`` (map frame, m and rad), which the uncertainty propagation maps to
the SE(3) perturbation (``auvgp_env.uncertainty.propagate``). The mission records the platform in
``metadata["navigation"]`` (:meth:`SurveyPlatform.to_dict`, plus the fix times).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from auvgp_env.sim.dead_reckoning import DRNoise, integrate_odometry
from auvgp_env.sim.geometry import wrap_angle

__all__ = ["PLATFORMS", "SurveyPlatform", "navigate", "navigation_state_covariance", "fix_times"]

PLATFORMS = ("auv", "vessel", "auv_usbl")


@dataclass(frozen=True)
class SurveyPlatform:
    """The survey platform and its navigation sensors (see the module table).

    Attributes:
        name: ``"auv"``, ``"vessel"`` or ``"auv_usbl"``.
        gnss_std: vessel: std of each horizontal GNSS position component (m).
        gnss_tau_s: vessel: correlation time of the GNSS error (s; first-order Gauss-Markov).
        heading_std_deg: std of the vessel's GNSS heading and of the USBL-aided AUV's gyrocompass
            heading (deg). Without it the AUV's heading would drift with the integrated gyro
            (1e-3 rad/s noise: ~5° after two hours), which the position fixes do not correct, and the
            rotated swaths would warp the map by metres on steep relief.
        draft: vessel: depth of the echosounder below the surface (m).
        fix_interval_s: auv_usbl: time between USBL fixes (s). A USBL ranges every few seconds;
            with fixes every 120 s instead (a surfacing AUV's GNSS), the drift between fixes
            (up to ~9 m at 1e-3 rad/s yaw-rate noise) warps a map by metres on steep relief.
        fix_std: auv_usbl: std of each horizontal component of a fix (m).
    """

    name: str = "auv"
    gnss_std: float = 1.0
    gnss_tau_s: float = 60.0
    heading_std_deg: float = 0.1
    draft: float = 0.5
    fix_interval_s: float = 10.0
    fix_std: float = 1.0

    def __post_init__(self) -> None:
        if self.name not in PLATFORMS:
            raise ValueError(f"unknown survey platform {self.name!r}; valid: {', '.join(PLATFORMS)}")
        for field in ("gnss_std", "heading_std_deg", "draft", "fix_std"):
            v = float(getattr(self, field))
            if not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f"SurveyPlatform.{field} must be finite and >= 0, got {v}")
            object.__setattr__(self, field, v)
        for field in ("gnss_tau_s", "fix_interval_s"):
            v = float(getattr(self, field))
            if not (np.isfinite(v) and v > 0.0):
                raise ValueError(f"SurveyPlatform.{field} must be finite and > 0 (s), got {v}")
            object.__setattr__(self, field, v)

    @property
    def at_surface(self) -> bool:
        """Whether the echosounder rides at the surface (the vessel), not on a terrain-following AUV."""
        return self.name == "vessel"

    def to_dict(self) -> dict[str, Any]:
        """JSON-able fields (for the mission's ``metadata["navigation"]``)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SurveyPlatform:
        """Inverse of :meth:`to_dict`; keys other than the fields (such as ``fix_times``) are ignored."""
        names = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in names})


def fix_times(t: NDArray[np.float64], interval_s: float) -> NDArray[np.int64]:
    """Ping indices of the fixes: the first ping, one every ``interval_s`` (s) and the last ping."""
    t = np.asarray(t, dtype=np.float64)
    if t.size == 0:
        return np.zeros(0, dtype=np.int64)
    marks = np.arange(t[0], t[-1], float(interval_s))
    idx = np.unique(np.concatenate([np.searchsorted(t, marks), [t.size - 1]]))
    return idx.astype(np.int64)


def _gauss_markov(t: NDArray[np.float64], std: float, tau: float, rng: np.random.Generator,
                  dims: int) -> NDArray[np.float64]:
    """Stationary first-order Gauss-Markov errors ``(T, dims)`` of std ``std`` and correlation time ``tau`` (s)."""
    out = np.empty((t.size, dims))
    e = rng.standard_normal((t.size, dims))
    if t.size == 0:
        return out
    # The exact discretisation x_k = a_k x_{k-1} + sqrt(1 - a_k^2) std e_k, stepped ping by ping: a_k
    # varies with dt, so scipy's lfilter (one constant a) does not apply; a survey's few 10^4 pings
    # take milliseconds.
    a = np.exp(-np.diff(t) / tau)
    out[0] = std * e[0]
    for k in range(1, t.size):  # the time series (one step per ping), not particles or beams
        out[k] = a[k - 1] * out[k - 1] + np.sqrt(1.0 - a[k - 1] ** 2) * std * e[k]
    return out


def navigate(platform: SurveyPlatform, poses_gt: NDArray[np.float64], odometry: NDArray[np.float64],
             t: NDArray[np.float64], rng: np.random.Generator,
             depth_attitude: NDArray[np.float64] | None = None) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """Navigation poses ``(T, 6)`` (map frame) of ``platform`` and its ``metadata["navigation"]`` record.

    ``poses_gt`` the true poses, ``odometry`` the noisy body-frame odometry ``(T, 6)``, ``t`` the
    ping times (s). The AUV platforms start from the true first pose (the survey starts at a
    known point); ``rng`` draws the GNSS or fix errors (unused for ``"auv"``). ``depth_attitude``
    ``(T, 3)``: the measured depth, roll and pitch (m, rad), which the USBL-aided AUV navigates
    with (the integrated odometry's depth drifts by metres with its pitch error); needed there.
    """
    dr = integrate_odometry(poses_gt[0], odometry, t)
    record: dict[str, Any] = platform.to_dict()
    if platform.name == "auv":
        return dr, record
    if platform.name == "vessel":
        nav = np.array(poses_gt, dtype=np.float64, copy=True)
        nav[:, :2] += _gauss_markov(t, platform.gnss_std, platform.gnss_tau_s, rng, 2)
        nav[:, 5] = wrap_angle(nav[:, 5] + np.deg2rad(platform.heading_std_deg) * rng.standard_normal(t.size))
        # Depth, roll and pitch come from the integrated odometry as on the AUV (the vessel's motion
        # sensor); the surface keeps them near zero.
        nav[:, 2:5] = dr[:, 2:5]
        return nav, record
    idx = fix_times(t, platform.fix_interval_s)
    fixes = poses_gt[idx, :2] + platform.fix_std * rng.standard_normal((idx.size, 2))
    resid = fixes - dr[idx, :2]
    nav = dr.copy()
    for k in range(2):  # x and y: the residuals interpolated linearly in time between fixes
        nav[:, k] += np.interp(t, t[idx], resid[:, k])
    nav[:, 5] = wrap_angle(poses_gt[:, 5] + np.deg2rad(platform.heading_std_deg) * rng.standard_normal(t.size))
    if depth_attitude is None:
        raise ValueError("the auv_usbl platform navigates with the measured depth and attitude: pass depth_attitude")
    nav[:, 2:5] = depth_attitude
    record["fix_indices"] = idx.tolist()
    return nav, record


def _bridge_weights(t: NDArray[np.float64], idx: NDArray[np.int64]) -> NDArray[np.float64]:
    """Per ping, ``(t_b - t) / (t_b - t_a)`` within its fix interval ``[t_a, t_b]`` (1 at a fix's start)."""
    seg = np.clip(np.searchsorted(idx, np.arange(t.size), side="right") - 1, 0, max(idx.size - 2, 0))
    ta, tb = t[idx[seg]], t[idx[np.minimum(seg + 1, idx.size - 1)]]
    span = np.where(tb > ta, tb - ta, 1.0)
    return np.clip((tb - t) / span, 0.0, 1.0)


def navigation_state_covariance(record: dict[str, Any] | None, t: NDArray[np.float64],
                                dr_state_cov: Callable[[int, int, NDArray[np.float64]], NDArray[np.float64]],
                                dr_noise: DRNoise | None) -> NDArray[np.float64] | None:
    """Covariance ``(T, 6, 6)`` of the navigation's Euler state, or None for dead reckoning (``"auv"``).

    ``record`` is the mission's ``metadata["navigation"]`` (None or ``"auv"``: the caller's EKF
    covariance stands). ``dr_state_cov(a, b, P0)`` is the dead-reckoning EKF state covariance of
    pings ``a .. b`` started from ``P0`` (the caller's EKF, so both use one motion model).

    * ``"vessel"``: constant, ``diag(gnss_std², gnss_std², σ_depth², σ_att², σ_att², σ_heading²)``.
    * ``"auv_usbl"``: per fix interval, the EKF from the fix's covariance (the fix's position
      variance, the angles' as the EKF carried them), blended with that start covariance by the
      weight ``w = (t_b - t) / (t_b - t_a)`` as ``w P_EKF(t) + (1 - w) P_0``: the Brownian-bridge
      variance of a drift corrected at both ends (exact for a random walk), and a convex blend of
      covariances, so positive semi-definite. The yaw is the gyrocompass's: variance
      ``σ_heading²``, uncorrelated (still positive semi-definite).
    """
    if record is None or record.get("name", "auv") == "auv":
        return None
    p = SurveyPlatform.from_dict(record)
    dn = dr_noise if dr_noise is not None else DRNoise()
    T = np.asarray(t).size
    if p.name == "vessel":
        d = np.array([p.gnss_std ** 2, p.gnss_std ** 2, dn.depth_std ** 2, dn.attitude_std ** 2,
                      dn.attitude_std ** 2, np.deg2rad(p.heading_std_deg) ** 2])
        return np.broadcast_to(np.diag(d), (T, 6, 6)).copy()
    idx = np.asarray(record.get("fix_indices", fix_times(t, p.fix_interval_s)), dtype=np.int64)
    out = np.empty((T, 6, 6))
    angles = np.zeros((3, 3))
    w = _bridge_weights(np.asarray(t, dtype=np.float64), idx)
    for a, b in zip(idx[:-1], idx[1:]):  # fix intervals (tens per survey), not pings
        P0 = np.zeros((6, 6))
        P0[0, 0] = P0[1, 1] = p.fix_std ** 2
        P0[2, 2] = dn.depth_std ** 2
        P0[3:, 3:] = angles
        seg = dr_state_cov(int(a), int(b), P0)
        angles = seg[-1, 3:, 3:]
        out[a:b + 1] = _blend(seg, P0, w[a:b + 1])
    if idx.size == 1:
        out[:] = 0.0
        out[:, 0, 0] = out[:, 1, 1] = p.fix_std ** 2
    # Depth, roll, pitch and yaw are measured (pressure sensor, IMU, gyrocompass): their own variances,
    # uncorrelated (zeroing a variable's correlations keeps a covariance positive semi-definite).
    out[:, 2:, :] = 0.0
    out[:, :, 2:] = 0.0
    for k, var in zip(range(2, 6), (dn.depth_std ** 2, dn.attitude_std ** 2, dn.attitude_std ** 2,
                                    np.deg2rad(p.heading_std_deg) ** 2)):
        out[:, k, k] = var
    return out


def _blend(seg: NDArray[np.float64], P0: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
    return w[:, None, None] * seg + (1.0 - w)[:, None, None] * P0
