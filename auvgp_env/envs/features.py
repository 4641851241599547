"""The SVGP-PF's diagnostics as an observation vector (``DIAG_NAMES``, bounds), and the env's PF agent."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.batched_particle_filter import BatchedParticleFilter
from agents.pf_agent import PFAgentConfig, PFSettings, SVGPPFAgent
from agents.pf_agent import make_pf_agent as make_agent_from_settings
from auvgp_env.envs.config import SharedConfig
from auvgp_env.sim.sonar import SonarConfig
from maps.predictor import MapPredictor

__all__ = ["make_pf_agent", "pf_settings", "DIAG_NAMES", "DIAG_LOW", "DIAG_HIGH", "filter_features", "filter_info",
           "filter_features_batch", "filter_info_batch", "position_error_cap"]


def pf_settings(cfg: SharedConfig) -> PFSettings:
    """The env's filter as ``agents.pf_agent.PFSettings``: ``n_particles``, ``beams_per_ping`` and
    ``measurement_noise_std``, ``beam_likelihood``, ``likelihood``, ``map_error_scale`` and the process noise
    (``xy_process_noise``, ``yaw_process_noise``) from ``cfg``; the agent's initial cloud (15 m in x, y;
    0.05 rad in yaw), residual resampling."""
    return PFSettings(
        particles=cfg.n_particles, measurement_noise_std=cfg.measurement_noise_std,
        beams_per_ping=cfg.beams_per_ping, predictor=cfg.predictor, raster_resolution=cfg.raster_resolution_m,
        initial_std=PFAgentConfig.initial_std, beam_likelihood=cfg.beam_likelihood, likelihood=cfg.likelihood,
        map_error_scale=cfg.map_error_scale, xy_noise=cfg.xy_process_noise, yaw_noise=cfg.yaw_process_noise,
    )


def make_pf_agent(cfg: SharedConfig, predictor: MapPredictor, sonar: SonarConfig) -> SVGPPFAgent:
    """The SVGP-PF (``agents.pf_agent.make_pf_agent``; correlated likelihood unless ``cfg.likelihood``
    says ``"paper"``) with the env's :func:`pf_settings`."""
    return make_agent_from_settings(predictor, pf_settings(cfg), sonar)


DIAG_NAMES = (
    "ess_fraction",  # ESS / J after the last update
    "log10_std_x",  # particle std in x (log10 m)
    "log10_std_y",  # particle std in y (log10 m)
    "log10_std_yaw",  # particle std in yaw (log10 rad)
    "innovation_mean",  # m
    "innovation_std",  # m
    "normalized_innovation_rms",  # ~1 when consistent
    "log10_map_variance",  # log10 m² at the beams
    "log_likelihood_per_beam",  # nats
    "update_ok",  # 0/1
    "failure_streak",  # consecutive failed updates / respread_after
    "beams_fraction",  # beams used / beams_per_ping
    "u", "v", "w",  # measured body velocity (m/s)
    "p", "q", "r",  # measured body rates (rad/s)
    "dt",  # s
)
DIAG_LOW = np.array([0, -3, -3, -6, -50, 0, 0, -6, -100, 0, 0, 0, -10, -10, -10, -1, -1, -1, 0], dtype=np.float64)
DIAG_HIGH = np.array([1, 4, 4, 1, 50, 50, 100, 4, 10, 1, 1, 1, 10, 10, 10, 1, 1, 1, 10], dtype=np.float64)


def filter_features(agent: SVGPPFAgent, odometry: ArrayLike, dt: float, beams_per_ping: int) -> NDArray[np.float64]:
    """The ``DIAG_NAMES`` vector (float64, unclipped) of an SVGP-PF agent after a step."""
    f = agent.filter
    d = f.diagnostics
    cov = f.covariance
    sd = np.sqrt(np.clip(np.diag(cov)[[0, 1, 5]], 0.0, None))
    # Floors at the Box's lower bounds: a collapsed cloud or a zero variance is a normal state,
    # not a clipping event.
    lsd = np.log10(np.maximum(sd, [1e-3, 1e-3, 1e-6]))
    lmv = math.log10(max(d.mean_map_variance, 1e-6))
    nb = max(d.last_n_beams, 1)
    ra = max(f.config.respread_after, 1)  # the streak saturates at 1: a lost filter no longer re-spreads
    return np.concatenate([
        [d.last_ess / f.n_particles], lsd,
        [d.innovation_mean, d.innovation_std, d.normalized_innovation_rms, lmv,
         d.last_log_likelihood / nb if d.last_update_ok else 0.0,
         float(d.last_update_ok), min(d.consecutive_failures / ra, 1.0), d.last_n_beams / beams_per_ping],
        np.asarray(odometry, dtype=np.float64).reshape(6), [float(dt)],
    ])


def filter_info(agent: SVGPPFAgent) -> dict[str, Any]:
    """The filter's health for an env's ``info``: ``lost`` (bool, now), ``filter_failures`` (failed
    updates so far, every kind), ``offmap_updates`` (those off the map) and ``n_lost`` (times lost)."""
    d = agent.filter.diagnostics
    return {"lost": bool(d.lost), "filter_failures": int(d.n_failed_updates),
            "offmap_updates": int(d.n_offmap_updates), "n_lost": int(d.n_lost)}


def filter_features_batch(bpf: BatchedParticleFilter, odometry: ArrayLike, dt: ArrayLike,
                          beams_per_ping: int) -> NDArray[np.float64]:
    """:func:`filter_features` of every row of a batched filter: ``(E, 19)`` float64, unclipped.

    ``odometry`` ``(E, 6)`` (m/s, rad/s) and ``dt`` ``(E,)`` (s) are each row's ping. Row ``k``
    equals ``filter_features`` of an agent whose filter is ``bpf.sync(k)`` (to rounding:
    ``np.log10`` here, ``math.log10`` there, and the batched covariance's summation order).
    """
    E = bpf.n_envs
    d = bpf.diagnostics
    cov = bpf.covariance
    var = np.stack([cov[:, 0, 0], cov[:, 1, 1], cov[:, 5, 5]], axis=1)
    sd = np.sqrt(np.clip(var, 0.0, None))
    # The same floors as filter_features: the Box's lower bounds, a normal state, not a clip.
    lsd = np.log10(np.maximum(sd, [1e-3, 1e-3, 1e-6]))
    lmv = np.log10(np.maximum(d.mean_map_variance, 1e-6))
    nb = np.maximum(d.last_n_beams, 1)
    ra = max(bpf.config.respread_after, 1)  # the streak saturates at 1: a lost filter no longer re-spreads
    ok = d.last_update_ok != 0
    out = np.empty((E, len(DIAG_NAMES)), dtype=np.float64)
    out[:, 0] = d.last_ess / bpf.n_particles
    out[:, 1:4] = lsd
    out[:, 4] = d.innovation_mean
    out[:, 5] = d.innovation_std
    out[:, 6] = d.normalized_innovation_rms
    out[:, 7] = lmv
    out[:, 8] = np.where(ok, d.last_log_likelihood / nb, 0.0)
    out[:, 9] = ok.astype(np.float64)
    out[:, 10] = np.minimum(d.consecutive_failures / ra, 1.0)
    out[:, 11] = d.last_n_beams / beams_per_ping
    out[:, 12:18] = np.asarray(odometry, dtype=np.float64).reshape(E, 6)
    out[:, 18] = np.asarray(dt, dtype=np.float64).reshape(E)
    return out


def filter_info_batch(bpf: BatchedParticleFilter) -> dict[str, NDArray[Any]]:
    """:func:`filter_info` of every row: ``lost`` ``(E,)`` bool, ``filter_failures``,
    ``offmap_updates``, ``n_lost`` ``(E,)`` int64 (the dtypes Gymnasium's vector infos give
    the single env's bool and int values)."""
    d = bpf.diagnostics
    return {"lost": d.lost != 0, "filter_failures": d.n_failed_updates.astype(np.int64),
            "offmap_updates": d.n_offmap_updates.astype(np.int64), "n_lost": d.n_lost.astype(np.int64)}


def position_error_cap(extent: tuple[float, float, float, float]) -> float:
    """The reward's cap on the position error: the diagonal of the map ``extent`` (m).

    A filter that is wrong by more than the map diagonal is simply lost; capping keeps every
    reward inside its documented bound however far an estimate strays.
    """
    x0, x1, y0, y1 = extent
    return float(math.hypot(x1 - x0, y1 - y0))
