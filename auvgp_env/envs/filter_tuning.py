"""``auvgp_env/FilterTuning-v0`` / ``-v1``: the SVGP-PF runs inside; the agent tunes its knobs every ping."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from agents.base import swath_subsample
from agents.particle_filter import FilterConfig
from agents.pf_agent import SVGPPFAgent
from auvgp_env.envs.base import AUVEnvBase
from auvgp_env.envs.episodes import (
    apply_faults,
    child_seeds,
    default_transect,
    initial_estimate,
    load_mission_option,
    redo_dead_reckoning,
)
from auvgp_env.envs.features import (
    DIAG_HIGH,
    DIAG_LOW,
    DIAG_NAMES,
    filter_features,
    filter_info,
    make_pf_agent,
    position_error_cap,
)
from auvgp_env.envs.scoring import check_action, pose_error
from auvgp_env.sim.faults import FaultConfig, FaultCounts, with_faults
from auvgp_env.sim.mission import Mission

__all__ = ["FilterTuningEnv", "FilterTuningV1Env", "knobs_from_action", "action_from_knobs",
           "knobs_from_action_v1", "action_from_knobs_v1", "baseline_knobs", "KNOB_NAMES"]

KNOB_NAMES = ("process_noise_scale", "measurement_noise_inflation", "ess_threshold", "roughening_scale")
_LOGIT_SPAN = math.log(19.0)  # -v1 ESS threshold: a2 = ±1 moves logit(threshold) by ln 19 (0.5 -> 0.05 / 0.95)
_ROUGHENING_SPAN = 0.5  # -v1 roughening: baseline + 0.5 |a3|


def baseline_knobs() -> dict[str, float]:
    """The paper's filter knobs, ``agents.filter_config.FilterConfig``'s defaults (1, 1, 0.5, 0)."""
    c = FilterConfig()
    return {name: float(getattr(c, name)) for name in KNOB_NAMES}


def knobs_from_action(action: ArrayLike) -> dict[str, float]:
    """The filter knobs of an action in [-1, 1]⁴ (see :class:`FilterTuningEnv`)."""
    a = np.asarray(action, dtype=np.float64).reshape(4)
    return {
        "process_noise_scale": float(10.0 ** a[0]),
        "measurement_noise_inflation": float(10.0 ** a[1]),
        "ess_threshold": float(0.5 + 0.45 * a[2]),
        "roughening_scale": float(0.25 * (a[3] + 1.0)),
    }


def action_from_knobs(process_noise_scale: float, measurement_noise_inflation: float,
                      ess_threshold: float, roughening_scale: float) -> NDArray[np.float32]:
    """Inverse of :func:`knobs_from_action` (clipped into [-1, 1])."""
    a = np.array([
        np.log10(process_noise_scale), np.log10(measurement_noise_inflation),
        (ess_threshold - 0.5) / 0.45, roughening_scale / 0.25 - 1.0,
    ])
    return np.clip(a, -1.0, 1.0).astype(np.float32)


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def knobs_from_action_v1(action: ArrayLike, baseline: Mapping[str, float] | None = None) -> dict[str, float]:
    """``-v1``'s filter knobs of an action in [-1, 1]⁴, centred on ``baseline`` (default :func:`baseline_knobs`).

    The zero action is the baseline exactly: ``process_noise_scale = b0 · 10**a0`` and
    ``measurement_noise_inflation = b1 · 10**a1`` (0.1× to 10× the baseline),
    ``ess_threshold = sigmoid(logit(b2) + ln(19) a2)`` (0.05 to 0.95 around 0.5),
    ``roughening_scale = b3 + 0.5 |a3|`` (roughening has no "less than none": both signs add it).
    """
    b = baseline_knobs() if baseline is None else {k: float(baseline[k]) for k in KNOB_NAMES}
    a = np.asarray(action, dtype=np.float64).reshape(4)
    # ESS threshold: in (0, 1] for the filter; a baseline of exactly 1 is kept off the logit's pole.
    b2 = min(max(b["ess_threshold"], 1e-6), 1.0 - 1e-6)
    ess = b["ess_threshold"] if a[2] == 0.0 else 1.0 / (1.0 + math.exp(-(_logit(b2) + _LOGIT_SPAN * a[2])))
    return {
        "process_noise_scale": b["process_noise_scale"] * float(10.0 ** a[0]),
        "measurement_noise_inflation": b["measurement_noise_inflation"] * float(10.0 ** a[1]),
        "ess_threshold": float(ess),
        "roughening_scale": b["roughening_scale"] + _ROUGHENING_SPAN * abs(float(a[3])),
    }


def action_from_knobs_v1(process_noise_scale: float, measurement_noise_inflation: float, ess_threshold: float,
                         roughening_scale: float, baseline: Mapping[str, float] | None = None) -> NDArray[np.float32]:
    """Inverse of :func:`knobs_from_action_v1` (clipped into [-1, 1]; roughening gives ``a3 >= 0``)."""
    b = baseline_knobs() if baseline is None else {k: float(baseline[k]) for k in KNOB_NAMES}
    b2 = min(max(b["ess_threshold"], 1e-6), 1.0 - 1e-6)
    e = min(max(float(ess_threshold), 1e-12), 1.0 - 1e-12)
    a = np.array([
        np.log10(process_noise_scale / b["process_noise_scale"]),
        np.log10(measurement_noise_inflation / b["measurement_noise_inflation"]),
        (_logit(e) - _logit(b2)) / _LOGIT_SPAN,
        (roughening_scale - b["roughening_scale"]) / _ROUGHENING_SPAN,
    ])
    return np.clip(a, -1.0, 1.0).astype(np.float32)


class FilterTuningEnv(AUVEnvBase):
    """The SVGP particle filter localizes on the map during a mission replay; the agent sets its knobs.

    | | |
    |---|---|
    | Observation | ``Box((19,), float32)``: filter diagnostics and odometry |
    | Action | ``Box(-1, 1, (4,), float32)``: process-noise scale, measurement-noise inflation, ESS threshold, roughening |
    | Reward | ``-(min(position error, D) + 10 m/rad * |heading error|)`` of the filter's estimate, in ``[-(D + 10 π), 0]`` (D: map diagonal, m), times ``reward_scale`` (1) |
    | Start state | seeded centre transect (or ``options["mission"]``), particles around an estimate 20 m off |
    | Termination | never |
    | Truncation | mission or ``episode_steps`` exhausted (200) |
    | Arguments | shared (``SharedConfig``), ``faults``, ``render_mode`` |
    | Import | ``gym.make("auvgp_env/FilterTuning-v0")``; ``-v1`` (zero action = the baseline filter): :class:`FilterTuningV1Env` |

    ## Observation Space
    ``Box(low, high, (19,), float32)``, the filter's diagnostics after the ping (clipped into the
    bounds, clipping counted in ``info["n_obs_clipped"]``):

    | index | name | meaning | bounds |
    |---|---|---|---|
    | 0 | ``ess_fraction`` | ESS / J after the last update | [0, 1] |
    | 1-3 | ``log10_std_x/y/yaw`` | particle spread: log10 std in x, y (m) and yaw (rad) | [-3, 4], [-3, 4], [-6, 1] |
    | 4 | ``innovation_mean`` | posterior-weighted mean beam residual z_meas - mu (m) | ±50 |
    | 5 | ``innovation_std`` | their std (m) | [0, 50] |
    | 6 | ``normalized_innovation_rms`` | RMS of residual / sqrt(total variance) (≈1 when consistent) | [0, 100] |
    | 7 | ``log10_map_variance`` | log10 mean map variance at the beams (m²) | [-6, 4] |
    | 8 | ``log_likelihood_per_beam`` | log marginal likelihood of the ping / beams (nats; 0 if not updated) | [-100, 10] |
    | 9 | ``update_ok`` | 1 if the ping was used | [0, 1] |
    | 10 | ``failure_streak`` | consecutive failed updates / respread_after | [0, 1] |
    | 11 | ``beams_fraction`` | beams used / beams_per_ping | [0, 1] |
    | 12-17 | ``u v w p q r`` | the ping's measured odometry (m/s, rad/s) | ±10, ±1 |
    | 18 | ``dt`` | time step (s) | [0, 10] |

    ## Action Space
    ``Box(-1, 1, (4,), float32)``, applied before the filter processes the next ping:
    ``process_noise_scale = 10**a0`` (0.1-10), ``measurement_noise_inflation = 10**a1`` (0.1-10),
    ``ess_threshold = 0.5 + 0.45 a2`` (0.05-0.95 of J), ``roughening_scale = 0.25 (a3 + 1)`` (0-0.5).
    :meth:`baseline_action` ``[0, 0, 0, -1]`` is the paper's filter (scale 1, no inflation,
    resample below ESS J/2, no roughening). Out-of-bounds actions are clipped and counted;
    NaN/inf raise ``ValueError``.

    ## Rewards
    ``r = -(min(|(x, y) - (x_gt, y_gt)|, D) + heading_weight_m_per_rad * |wrap(yaw - yaw_gt)|)`` of
    the filter's weighted-mean estimate after the ping (m; 10 m per rad by default), where ``D`` is
    the diagonal of the map extent: every reward lies in ``[-reward_bound, 0]`` with
    ``reward_bound = D + heading_weight_m_per_rad * π`` (an attribute of the env, m), times
    ``reward_scale`` (default 1; ``info["reward_m"]`` is the reward in metres). The filter is
    bounded (``agents.particle_filter``: capped re-spreads inside the map, a lost state with a
    dead-reckoning fallback), so no step raises or diverges however bad the pings are.

    ## Starting State
    A mission as in TerrainLocalization (seeded centre transect, or ``options={"mission": ...}``);
    the filter's J particles are spread (std 15 m, 15 m, 0.05 rad) around an initial estimate
    ``init_offset_m`` (20 m) from the true start in a random direction; the first observation is
    the (empty) diagnostics before any ping with the first ping's odometry.

    ## Episode End
    Termination: never. Truncation: after ``min(episode_steps, pings)`` steps; ``gym.make``
    adds a ``TimeLimit`` of 200.

    ## Arguments
    The shared arguments (:class:`auvgp_env.envs.config.SharedConfig`; ``beam_likelihood``
    picks the filter's per-beam likelihood), ``faults`` (an ``auvgp_env.sim.faults.FaultConfig`` or
    its dict, default none: injected into each episode's mission with ``inject_faults`` then
    ``repair_stamps``, seeded from the episode) and ``render_mode``.

    ## Info
    ``pose_gt``, ``estimate``, ``position_error`` (m), ``heading_error`` (rad), ``reward_m`` (m), ``knobs`` (dict),
    ``filter_failures`` (failed updates so far, every kind), ``offmap_updates`` (those off the
    map), ``lost`` (the filter is lost now: dead-reckoning fallback), ``n_lost``, ``faults`` (the
    episode's injected fault counts, ``FaultCounts.as_dict``), ``action_clipped``,
    ``n_action_clipped``, ``n_obs_clipped``, ``step``; on reset ``initial_estimate``, ``agent_seed``
    (the filter's seed: an ``SVGPPFAgent`` reset at ``initial_estimate`` with it and fed the
    mission's pings is the baseline run), ``n_pings``.
    """

    replays_missions = True

    def __init__(self, render_mode: str | None = None, faults: FaultConfig | dict[str, Any] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(render_mode=render_mode, **kwargs)
        self.faults = with_faults(faults)
        self._pos_cap = position_error_cap(self.map_extent)
        self.reward_bound = self._pos_cap + self.cfg.heading_weight_m_per_rad * float(np.pi)
        self._fault_counts: dict[str, int] = FaultCounts().as_dict()
        self.observation_space = spaces.Box(DIAG_LOW.astype(np.float32), DIAG_HIGH.astype(np.float32), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.feature_names = DIAG_NAMES
        self.mission: Mission | None = None
        self.agent: SVGPPFAgent | None = None
        self._baseline_knobs: dict[str, float] = baseline_knobs()
        self._k = 0

    @staticmethod
    def baseline_action() -> NDArray[np.float32]:
        """The constant action that reproduces the paper's filter settings: ``[0, 0, 0, -1]``."""
        return np.array([0.0, 0.0, 0.0, -1.0], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Start a mission and a fresh filter (see the class docstring)."""
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"mission"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; FilterTuning accepts 'mission'")
        rng = self.np_random
        m = load_mission_option(options["mission"]) if options.get("mission") is not None else \
            default_transect(self.cfg, self.terrain, rng)
        m, counts = apply_faults(m, self.faults, rng)
        self._fault_counts = counts.as_dict()
        init = initial_estimate(m.poses_gt[0], self.cfg, rng)
        (pf_seed,) = child_seeds(rng, 1)
        self.mission = m
        self._sel = swath_subsample(m.n_beams, self.cfg.beams_per_ping)
        self._dr = redo_dead_reckoning(m, init)
        self._dt = np.diff(m.t, prepend=m.t[:1])
        agent = self.agent
        if agent is None or agent.config.mount_xyz != tuple(m.sonar.mount_xyz) \
                or agent.config.mount_rpy != tuple(m.sonar.mount_rpy):
            agent = self.agent = make_pf_agent(self.cfg, self.predictor, m.sonar)
            f0 = agent.filter  # the env's filter as built: what -v1's zero action keeps
            self._baseline_knobs = {name: float(getattr(f0, name)) for name in KNOB_NAMES}
        pose0 = init.copy()
        pose0[2:5] = m.depth_attitude[0]
        agent.reset(pose0, seed=pf_seed)
        self._apply(agent, self.baseline_action())
        self._k = 0
        self._n_steps = min(self.cfg.episode_steps, m.n_pings)
        self._begin_episode()
        self._record(m.poses_gt[0], self._dr[0], init, agent.filter.particles)
        x = filter_features(agent, m.odometry[0], self._dt[0], self.cfg.beams_per_ping)
        obs = self._clip_obs(x, self.observation_space)
        info = {"pose_gt": m.poses_gt[0].copy(), "initial_estimate": init, "agent_seed": pf_seed,
                "n_pings": int(m.n_pings),
                **filter_info(agent), "faults": dict(self._fault_counts), **self._counters()}
        if self.render_mode == "human":
            self.render()
        return obs, info

    def knobs(self, action: ArrayLike) -> dict[str, float]:
        """The filter knobs of an action (``-v0``: :func:`knobs_from_action`)."""
        return knobs_from_action(action)

    def _apply(self, agent: SVGPPFAgent, action: ArrayLike) -> dict[str, float]:
        knobs = self.knobs(action)
        f = agent.filter
        for name, v in knobs.items():
            setattr(f, name, v)
        return knobs

    def step(self, action: ArrayLike) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Set the knobs, run the filter on the next ping, score its estimate."""
        if self.mission is None or self.agent is None:
            raise ValueError("call reset() before step()")
        if self._k >= self._n_steps:
            raise ValueError("the episode is over (truncated); call reset() before stepping again")
        a, nclip = check_action(action, 4)
        self.n_action_clipped += nclip
        knobs = self._apply(self.agent, a)
        m, k = self.mission, self._k
        b = m.beams[k, self._sel]
        v = m.valid[k, self._sel] & np.all(np.isfinite(b), axis=-1)
        f = self.agent.filter
        f.predict(m.odometry[k], float(self._dt[k]), m.depth_attitude[k])
        f.update(b, v)
        est = f.estimate
        e3 = est[[0, 1, 5]]
        gt = m.poses_gt[k]
        ep, eh, _ = pose_error(e3, gt, self.cfg.heading_weight_m_per_rad)
        reward_m = -(min(ep, self._pos_cap) + self.cfg.heading_weight_m_per_rad * eh)
        if not np.isfinite(reward_m):  # cannot happen with the bounded filter; the documented fail-safe
            reward_m = -self.reward_bound
        self._k = k + 1
        self._steps = self._k
        self._record(gt, self._dr[k], est, f.particles)
        x = filter_features(self.agent, m.odometry[k], self._dt[k], self.cfg.beams_per_ping)
        obs = self._clip_obs(x, self.observation_space)
        info = {"pose_gt": gt.copy(), "estimate": e3, "position_error": ep, "heading_error": eh,
                "reward_m": float(reward_m), "knobs": knobs,
                **filter_info(self.agent), "faults": dict(self._fault_counts), "action_clipped": nclip,
                **self._counters()}
        if self.render_mode == "human":
            self.render()
        return obs, self._scaled(reward_m), False, bool(self._k >= self._n_steps), info


class FilterTuningV1Env(FilterTuningEnv):
    """``auvgp_env/FilterTuning-v1``: the zero action is the baseline filter.

    Differences from ``-v0`` (everything else is the same, see :class:`FilterTuningEnv`):

    | | |
    |---|---|
    | Action | ``Box(-1, 1, (4,), float32)`` centred on the env's filter as built (the paper's: 1, 1, 0.5, 0): ``process_noise_scale = 10**a0`` and ``measurement_noise_inflation = 10**a1`` times the baseline (0.1-10×), ``ess_threshold = sigmoid(logit(0.5) + ln(19) a2)`` (0.05-0.95), ``roughening_scale = 0.5 |a3|`` (0-0.5) — :func:`knobs_from_action_v1` |
    | Baseline | :meth:`baseline_action` = zeros: the same filter, seed and errors as the baseline agent (``agents.pf_agent.SVGPPFAgent`` from ``auvgp_env.envs.features.make_pf_agent``) |
    | Truncation | after ``min(episode_steps, pings)`` steps, ``episode_steps`` being the one episode-length knob: ``gym.make(id, max_episode_steps=n)`` and ``episode_steps=n`` both give ``n`` steps; the default transect has ``n + 1`` pings (the TerrainLocalization-v1 mission of the same seed) unless ``mission_length_m`` is given |

    A fresh policy (mean action 0) thus starts from the baseline filter, not from a box corner
    (``-v0``'s baseline ``[0, 0, 0, -1]``).
    """

    one_step_knob = True

    @staticmethod
    def baseline_action() -> NDArray[np.float32]:
        """The constant action that keeps the env's filter as built (the paper's settings): zeros."""
        return np.zeros(4, dtype=np.float32)

    def knobs(self, action: ArrayLike) -> dict[str, float]:
        """The filter knobs of an action: :func:`knobs_from_action_v1` around the env's filter as built."""
        return knobs_from_action_v1(action, self._baseline_knobs)
