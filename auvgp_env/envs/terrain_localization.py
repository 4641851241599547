"""``auvgp_env/TerrainLocalization-v0`` / ``-v1``: mission replay; the agent reports its pose estimate each ping."""

from __future__ import annotations

from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from agents.base import Agent, Observation, swath_subsample
from agents.pf_agent import SVGPPFAgent
from auvgp_env.envs.base import AUVEnvBase
from auvgp_env.envs.config import real_number
from auvgp_env.envs.episodes import (
    apply_faults,
    child_seeds,
    default_transect,
    initial_estimate,
    load_mission_option,
    redo_dead_reckoning,
)
from auvgp_env.envs.features import make_pf_agent, position_error_cap
from auvgp_env.envs.scoring import check_action, pose_error
from auvgp_env.sim.faults import FaultConfig, FaultCounts, with_faults
from auvgp_env.sim.geometry import wrap_angle
from auvgp_env.sim.mission import Mission
from auvgp_env.sim.sonar import SonarConfig

__all__ = ["TerrainLocalizationEnv", "TerrainLocalizationV1Env", "EstimateToAction", "observation_for_agent"]

_OBS_MARGIN_M = 1000.0  # DR positions may drift off the map: the Box is the map extent ± this (m)
# -v1's offset = range * a / (1 - |a|): 1 - |a| is floored at float32's half-epsilon, so an action
# of exactly ±1 is a finite (~1.7e7 ranges) offset rather than an infinity.
_V1_FLOOR = 2.0 ** -24


class TerrainLocalizationEnv(AUVEnvBase):
    """Mission replay for terrain-aided localization on an SVGP map.

    Each step replays the next ping and odometry of a mission; the agent answers with its pose
    estimate for the ping it has just been shown and is scored against the ground truth.

    | | |
    |---|---|
    | Observation | ``Dict``: odometry (6,), dt (1,), beams (3B,), valid (B,), depth_attitude (3,), dr_pose (6,) (float32) |
    | Action | ``Box(-1, 1, (3,), float32)``: estimate offset from DR, ±50 m, ±50 m, ±π/4 rad |
    | Reward | ``-(min(position error, D) + 10 m/rad * |heading error|)`` of the estimate, in ``[-(D + 10 π), 0]`` (D: map diagonal, m), times ``reward_scale`` (1) |
    | Start state | seeded centre transect (or ``options["mission"]``), DR 20 m off the true start |
    | Termination | never |
    | Truncation | mission or ``episode_steps`` exhausted (200) |
    | Arguments | shared (``SharedConfig``), ``action_range_m``, ``action_range_rad``, ``faults``, ``render_mode`` |
    | Import | ``gym.make("auvgp_env/TerrainLocalization-v0")``; ``-v1``: :class:`TerrainLocalizationV1Env` |

    ## Observation Space
    A one-level ``Dict`` of float32 ``Box`` es (``B = beams_per_ping``; sensor frame for beams,
    map frame for poses; the keys and meaning of ``agents.base.Observation``):

    | key | shape | meaning | bounds |
    |---|---|---|---|
    | ``odometry`` | (6,) | ``[u, v, w, p, q, r]`` measured body velocity (m/s) and rates (rad/s) since the last ping | ±10 m/s, ±1 rad/s |
    | ``dt`` | (1,) | time since the last ping (s), 0 at the first | [0, 10] |
    | ``beams`` | (3 B,) | beam end points in the sensor frame (m), flattened row-major ``[x0, y0, z0, x1, ...]`` (a 1-D vector, as SB3 policies expect); 0 where no return | ±250 |
    | ``valid`` | (B,) | 1 where the beam returned, else 0 | [0, 1] |
    | ``depth_attitude`` | (3,) | measured ``[z (m), roll, pitch (rad)]`` | [-1000, 10] m, ±π |
    | ``dr_pose`` | (6,) | dead-reckoned pose ``[x, y, z, roll, pitch, yaw]`` | map extent ± 1000 m, ±π |

    ## Action Space
    ``Box(-1, 1, (3,), float32)``: the estimate as an offset from the observed dead reckoning,
    ``x = x_dr + 50 a0`` (m), ``y = y_dr + 50 a1`` (m), ``yaw = wrap(yaw_dr + π/4 a2)`` (rad)
    (ranges ``action_range_m`` and ``action_range_rad``). Out-of-bounds actions are clipped and
    counted (``info["n_action_clipped"]``); NaN/inf raise ``ValueError``. An agent returning
    ``[x, y, yaw]`` acts through :class:`EstimateToAction` (or :meth:`estimate_to_action`); an
    estimate beyond the range reaches the env unclipped, so the env's clip of it is counted — but
    scored clipped: use ``-v1`` to score every estimate as it is.

    ## Rewards
    ``r = -(min(|(x, y) - (x_gt, y_gt)|, D) + heading_weight_m_per_rad * |wrap(yaw - yaw_gt)|)``:
    minus the horizontal position error (m, capped at the diagonal ``D`` of the map extent) plus
    10 m per rad of heading error (default), of the estimate for the ping shown in the previous
    observation. Every reward lies in ``[-reward_bound, 0]``, ``reward_bound = D +
    heading_weight_m_per_rad * π`` (an attribute of the env, m); ``info["position_error"]`` is uncapped.
    ``reward_scale`` (default 1) multiplies the returned reward; ``info["reward_m"]`` is the
    reward in metres.

    ## Starting State
    A mission: by default a straight transect of ``mission_length_m`` through the centre of the
    terrain at a uniformly random heading, simulated with ``beams_per_ping`` beams from a seed of
    ``np_random``; or ``options={"mission": Mission | path}``. The vehicle's dead reckoning starts
    ``init_offset_m`` (20 m) from the true start in a uniformly random direction (the initial
    estimate of the paper's experiment) and integrates the mission's measured odometry from
    there. The first observation is ping 0.

    ## Episode End
    Termination: never (no terminal state in a replay). Truncation: after
    ``min(episode_steps, pings - 1)`` steps, when the mission (or the step budget) runs out;
    ``gym.make`` also adds a ``TimeLimit`` of ``max_episode_steps`` (200).

    ## Arguments
    The shared arguments of :class:`auvgp_env.envs.config.SharedConfig` (``map_path``,
    ``map_kind``, ``terrain``, ``mission_length_m``, ``init_offset_m``, ``n_particles`` (used by
    :meth:`make_pf_agent`), ``beams_per_ping``, ``predictor``, ``episode_steps``, ...) plus
    ``action_range_m`` (50 m), ``action_range_rad`` (π/4), ``faults`` (an
    ``auvgp_env.sim.faults.FaultConfig`` or its dict, default none: injected into each episode's
    mission with ``inject_faults`` then ``repair_stamps``, seeded from the episode) and ``render_mode``.

    ## Info
    ``pose_gt``, ``estimate`` (x, y, yaw), ``position_error`` (m), ``heading_error`` (rad),
    ``dr_position_error`` (m), ``reward_m`` (the unscaled reward, m), ``action_clipped`` (this step), ``n_action_clipped``,
    ``n_obs_clipped`` (episode totals), ``faults`` (the episode's injected fault counts,
    ``FaultCounts.as_dict``), ``step``; on reset also ``agent_seed`` and ``n_pings``. The localizer
    is the agent here, not the env, so the filter's health (``lost``, ``filter_failures``) is the
    agent's own (``agents.pf_agent.SVGPPFAgent.diagnostics``).
    """

    replays_missions = True

    def __init__(
        self,
        render_mode: str | None = None,
        action_range_m: float = 50.0,
        action_range_rad: float = float(np.pi / 4),
        faults: FaultConfig | dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(render_mode=render_mode, **kwargs)
        self.faults = with_faults(faults)
        self._fault_counts: dict[str, int] = FaultCounts().as_dict()
        ar = real_number("action_range_m", action_range_m, positive=True)
        ay = real_number("action_range_rad", action_range_rad, positive=True, maximum=float(np.pi))
        if not (np.isfinite(ar) and ar > 0 and np.isfinite(ay) and 0 < ay <= np.pi):
            raise ValueError(f"action_range_m must be > 0 (m) and action_range_rad in (0, π], got {action_range_m}, {action_range_rad}")
        self.action_scale = np.array([ar, ar, ay])
        self._pos_cap = position_error_cap(self.map_extent)
        self.reward_bound = self._pos_cap + self.cfg.heading_weight_m_per_rad * float(np.pi)
        B = self.cfg.beams_per_ping
        x0, x1, y0, y1 = self.map_extent
        f32 = np.float32
        pi = float(np.pi)
        box = lambda lo, hi, shape=None: spaces.Box(np.asarray(lo, f32) if shape is None else f32(lo),  # noqa: E731
                                                    np.asarray(hi, f32) if shape is None else f32(hi),
                                                    shape=shape, dtype=f32)
        self.observation_space: spaces.Dict = spaces.Dict({
            "odometry": box([-10, -10, -10, -1, -1, -1], [10, 10, 10, 1, 1, 1]),
            "dt": box([0.0], [10.0]),
            "beams": box(-250.0, 250.0, (3 * B,)),
            "valid": box(0.0, 1.0, (B,)),
            "depth_attitude": box([-1000, -pi, -pi], [10, pi, pi]),
            "dr_pose": box([x0 - _OBS_MARGIN_M, y0 - _OBS_MARGIN_M, -1000, -pi, -pi, -pi],
                           [x1 + _OBS_MARGIN_M, y1 + _OBS_MARGIN_M, 10, pi, pi, pi]),
        })
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.mission: Mission | None = None
        self._k = 0
        self._n_steps = 0

    # ------------------------------------------------------------------ episode
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, NDArray[np.float32]], dict[str, Any]]:
        """Start a mission replay (see the class docstring); ``options={"mission": Mission | path}``."""
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"mission"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; TerrainLocalization accepts 'mission'")
        rng = self.np_random
        if options.get("mission") is not None:
            m = load_mission_option(options["mission"])
        else:
            m = default_transect(self.cfg, self.terrain, rng)
        m, counts = apply_faults(m, self.faults, rng)
        self._fault_counts = counts.as_dict()
        if m.n_pings < 2:
            raise ValueError(f"the mission needs at least 2 pings, got {m.n_pings}")
        self._sel = swath_subsample(m.n_beams, self.cfg.beams_per_ping)
        if self._sel.size != self.cfg.beams_per_ping:
            raise ValueError(
                f"the mission has {m.n_beams} beams per ping, fewer than beams_per_ping={self.cfg.beams_per_ping}; "
                "lower beams_per_ping or simulate with more beams"
            )
        init = initial_estimate(m.poses_gt[0], self.cfg, rng)
        self.mission = m
        self._dr = redo_dead_reckoning(m, init)
        self._dt = np.diff(m.t, prepend=m.t[:1])
        self._k = 0
        self._n_steps = min(self.cfg.episode_steps, m.n_pings - 1)
        self._begin_episode()
        (agent_seed,) = child_seeds(rng, 1)
        self._record(m.poses_gt[0], self._dr[0], None)
        info = {"pose_gt": m.poses_gt[0].copy(), "initial_estimate": init, "agent_seed": agent_seed,
                "n_pings": int(m.n_pings), "faults": dict(self._fault_counts), **self._counters()}
        obs = self._obs(0)
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _obs(self, k: int) -> dict[str, NDArray[np.float32]]:
        m = self.mission
        assert m is not None  # reset() sets it before the first observation
        b = m.beams[k, self._sel]
        v = m.valid[k, self._sel] & np.all(np.isfinite(b), axis=-1)
        raw = {
            "odometry": m.odometry[k], "dt": self._dt[k:k + 1], "beams": np.where(v[:, None], b, 0.0).reshape(-1),
            "valid": v.astype(np.float64), "depth_attitude": m.depth_attitude[k], "dr_pose": self._dr[k],
        }
        return {key: self._clip_obs(val, self.observation_space[key]) for key, val in raw.items()}

    def step(self, action: ArrayLike) -> tuple[dict[str, NDArray[np.float32]], float, bool, bool, dict[str, Any]]:
        """Score the estimate for the current ping, then show the next one."""
        if self.mission is None:
            raise ValueError("call reset() before step()")
        if self._k >= self._n_steps:
            raise ValueError("the episode is over (truncated); call reset() before stepping again")
        a, nclip = check_action(action, 3)
        self.n_action_clipped += nclip
        k = self._k
        est = self.action_to_estimate(a, self._dr[k])
        gt = self.mission.poses_gt[k]
        ep, eh, _ = pose_error(est, gt, self.cfg.heading_weight_m_per_rad)
        reward_m = -(min(ep, self._pos_cap) + self.cfg.heading_weight_m_per_rad * eh)
        self._record(gt, self._dr[k], est)
        self._k = k + 1
        self._steps = self._k
        obs = self._obs(self._k)
        truncated = self._k >= self._n_steps
        dr = self._dr[k]
        info = {
            "pose_gt": gt.copy(), "estimate": est, "position_error": ep, "heading_error": eh,
            "dr_position_error": float(np.hypot(dr[0] - gt[0], dr[1] - gt[1])), "reward_m": float(reward_m),
            "action_clipped": nclip, "faults": dict(self._fault_counts), **self._counters(),
        }
        if self.render_mode == "human":
            self.render()
        return obs, self._scaled(reward_m), False, bool(truncated), info

    # ------------------------------------------------------------------ action mapping
    def action_to_estimate(self, action: ArrayLike, dr_pose: ArrayLike) -> NDArray[np.float64]:
        """``[x, y, yaw]`` (m, rad) of an action in [-1, 1]³ given the DR pose ``(6,)`` it is relative to."""
        a = np.asarray(action, dtype=np.float64).reshape(3)
        d = np.asarray(dr_pose, dtype=np.float64)
        e = d[[0, 1, 5]] + a * self.action_scale
        e[2] = float(wrap_angle(e[2]))
        return e

    def estimate_to_action(self, estimate: ArrayLike, dr_pose: ArrayLike, clip: bool = True) -> NDArray[np.float32]:
        """Inverse of :meth:`action_to_estimate` (float32 action), clipped into [-1, 1] unless
        ``clip=False`` (then an estimate beyond the range gives an action outside the Box, which
        ``step`` clips and counts in ``info["n_action_clipped"]``)."""
        off = self._offset(estimate, dr_pose)
        a = self._offset_to_action(off)
        if clip:
            a = np.clip(a, -1.0, 1.0)
        return np.where(np.isfinite(a), a, 0.0).astype(np.float32)

    @staticmethod
    def _offset(estimate: ArrayLike, dr_pose: ArrayLike) -> NDArray[np.float64]:
        """``estimate - DR`` as ``[dx (m), dy (m), wrapped dyaw (rad)]``."""
        e = np.asarray(estimate, dtype=np.float64).reshape(3)
        d = np.asarray(dr_pose, dtype=np.float64)
        off = e - d[[0, 1, 5]]
        off[2] = float(wrap_angle(off[2]))
        return off

    def _offset_to_action(self, off: NDArray[np.float64]) -> NDArray[np.float64]:
        """-v0: linear, ``off / range`` (outside [-1, 1] beyond the range)."""
        return off / self.action_scale

    def make_pf_agent(self) -> SVGPPFAgent:
        """The paper's SVGP-PF agent on this env's map (``auvgp_env.envs.features.make_pf_agent``:
        ``n_particles``, ``beams_per_ping``, ``measurement_noise_std``), mounted like the mission's sonar."""
        sonar = self.mission.sonar if self.mission is not None else SonarConfig(n_beams=self.cfg.beams_per_ping)
        return make_pf_agent(self.cfg, self.predictor, sonar)


class TerrainLocalizationV1Env(TerrainLocalizationEnv):
    """``auvgp_env/TerrainLocalization-v1``: every estimate is representable and scored as it is.

    Differences from ``-v0`` (everything else is the same, see :class:`TerrainLocalizationEnv`):

    | | |
    |---|---|
    | Action | ``Box(-1, 1, (3,), float32)``, offset from DR ``x = x_dr + 50 a0 / (1 - |a0|)``, ``y`` likewise, ``yaw = wrap(yaw_dr + π/4 a2 / (1 - |a2|))``: 0 is DR, ±0.5 is ±50 m (±π/4), ±0.8 is ±200 m, → ±1 unbounded; inverse ``a = offset / (range + |offset|)`` |
    | Reward | the v0 formula of the *unclipped* estimate (an agent's estimate 151 m off scores 151 m, not the 50 m box edge) |
    | Truncation | after ``min(episode_steps, pings - 1)`` steps, ``episode_steps`` being the one episode-length knob: ``gym.make(id, max_episode_steps=n)`` and ``episode_steps=n`` both give ``n`` steps; the default transect has ``n + 1`` pings (``n · speed · ping period``, 300 m for 200) unless ``mission_length_m`` is given |

    Slope at 0 is the v0 range (50 m, π/4 per unit), so small actions mean what they meant in
    v0. :meth:`estimate_to_action` never needs to clip a finite estimate, and
    ``info["n_action_clipped"]`` counts only actions outside [-1, 1] (which a policy's clipped
    output never is; an action of exactly ±1 is an offset of ~1.7e7 ranges, capped in the reward).
    """

    one_step_knob = True

    def action_to_estimate(self, action: ArrayLike, dr_pose: ArrayLike) -> NDArray[np.float64]:
        """``[x, y, yaw]`` (m, rad) of an action in [-1, 1]³: DR + ``range · a / (1 - |a|)`` per axis."""
        a = np.asarray(action, dtype=np.float64).reshape(3)
        d = np.asarray(dr_pose, dtype=np.float64)
        e = d[[0, 1, 5]] + self.action_scale * a / np.maximum(1.0 - np.abs(a), _V1_FLOOR)
        e[2] = float(wrap_angle(e[2]))
        return e

    def _offset_to_action(self, off: NDArray[np.float64]) -> NDArray[np.float64]:
        """``off / (range + |off|)``: always inside (-1, 1) for a finite offset."""
        return off / (self.action_scale + np.abs(off))


def observation_for_agent(observation: dict[str, Any]) -> Observation:
    """An env observation as the float64 ``agents.base.Observation`` an agent's ``act`` takes
    (``beams`` reshaped to ``(B, 3)``)."""
    o = {k: np.asarray(v, dtype=np.float64) for k, v in observation.items()}
    o["beams"] = o["beams"].reshape(-1, 3)
    return cast(Observation, o)  # the env's Dict keys are exactly Observation's


class EstimateToAction:
    """Lets an ``agents.base.Agent`` (``act(obs) -> [x, y, yaw]``) act in TerrainLocalization.

    ``reset(obs, info)`` resets the agent from the first observation (its DR pose, i.e. the
    initial estimate, and depth/attitude) with the episode's ``info["agent_seed"]``;
    ``act(obs)`` steps the agent and returns the normalised action, so that::

        obs, info = env.reset(seed=0)
        policy = EstimateToAction.svgp_pf(env)   # or EstimateToAction(DeadReckoningAgent(), env)
        policy.reset(obs, info)
        while True:
            obs, reward, terminated, truncated, info = env.step(policy.act(obs))
            if terminated or truncated:
                break

    ``act`` does not clip: in ``-v0`` an estimate more than ``action_range_m`` /
    ``action_range_rad`` from DR gives an action outside the Box, which the env clips (scored at
    the range) and counts in ``info["n_action_clipped"]``; ``-v1`` maps every estimate into the
    Box and scores it unclipped.
    """

    def __init__(self, agent: Agent, env: gym.Env[Any, Any]) -> None:
        base = getattr(env, "unwrapped", env)
        if not isinstance(base, TerrainLocalizationEnv):
            raise ValueError(f"EstimateToAction needs a TerrainLocalizationEnv, got {type(base).__name__}")
        self.agent = agent
        self.env = base

    @classmethod
    def svgp_pf(cls, env: gym.Env[Any, Any]) -> EstimateToAction:
        """The adapter around the env's own SVGP-PF agent (:meth:`TerrainLocalizationEnv.make_pf_agent`)."""
        base = env.unwrapped
        if not isinstance(base, TerrainLocalizationEnv):
            raise ValueError(f"EstimateToAction needs a TerrainLocalizationEnv, got {type(base).__name__}")
        return cls(base.make_pf_agent(), base)

    def reset(self, observation: dict[str, Any], info: dict[str, Any] | None = None) -> None:
        """Reset the agent at the episode's first observation (seeded from ``info["agent_seed"]``)."""
        seed = None if info is None else info.get("agent_seed")
        self.agent.reset(observation_for_agent(observation), seed=seed)

    def act(self, observation: dict[str, Any]) -> NDArray[np.float32]:
        """The agent's estimate for this observation as a normalised action."""
        o = observation_for_agent(observation)
        est = self.agent.act(o)
        return self.env.estimate_to_action(est, o["dr_pose"], clip=False)
