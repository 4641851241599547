"""``auvgp_env/ActiveLocalization-v0`` / ``-v1``: steer the vehicle so that the SVGP-PF inside localizes well."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from auvgp_env.envs.base import AUVEnvBase
from auvgp_env.envs.config import ORACLE_MAP, ORACLE_VARIANCE, real_number
from auvgp_env.envs.episodes import child_seeds, initial_estimate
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
from auvgp_env.limits import check_count
from auvgp_env.sim.dead_reckoning import DRNoise, corrupt_step, propagate_poses
from auvgp_env.sim.faults import FaultConfig, FaultCounts, inject_odometry_faults, inject_ping_faults, with_faults
from auvgp_env.sim.sonar import SonarConfig, simulate_pings
from auvgp_env.sim.vehicle import MIN_DEPTH, altitude_hold_depth, kinematic_step
from maps.ground_truth import GroundTruthPredictor

__all__ = ["ActiveLocalizationEnv", "ActiveLocalizationV1Env", "OFF_MAP_CHARGES", "SurveyedPatches", "off_map_reward"]

# How the step that leaves the map is charged for the budget it leaves unused (``off_map_reward``).
OFF_MAP_CHARGES = ("error", "penalty")


def off_map_reward(reward: Any, steps_left: Any, penalty_per_step: float, charge: str) -> Any:
    """The reward (m, <= 0) of the step that leaves the map, from its own ``reward`` (m, <= 0).

    ``"penalty"``: ``reward - penalty_per_step · steps_left``. ``"error"``: every step left costs
    this step's cost plus the penalty, ``reward - (penalty_per_step - reward) · steps_left``, as if
    the vehicle had stayed with the error it had, plus ``penalty_per_step``: a lost filter cannot
    escape its error by leaving. Scalars or arrays (the vector env scores rows with it).
    """
    if charge == "error":
        return reward - (penalty_per_step - reward) * steps_left
    return reward - penalty_per_step * steps_left


_PATCH_KEYS = ("count", "radius_m", "start_gap_m", "seed", "prior_correlation_m")
_PATCH_MAPS: dict[tuple[Any, ...], GroundTruthPredictor] = {}  # one predictor per seabed and patch set


class SurveyedPatches:
    """The ``surveyed_patches`` option of ActiveLocalization: the map knows the true seabed only over
    ``count`` discs of ``radius_m`` (a survey of those patches), the prior elsewhere; episodes start
    ``start_gap_m = (lo, hi)`` metres outside the nearest disc, so that the known seabed is within
    reach of the budget but must be sought.

    The discs are fixed per seabed (drawn from ``seed``, default the terrain seed, uniformly inside
    the extent shrunk by the radius): the same map in every episode, as a real prior survey.
    Outside them the map's errors are the seabed's deviation from its mean, correlated over
    ``prior_correlation_m`` (None: the terrain's own 1/e autocorrelation length,
    ``GroundTruthPredictor.correlation_length_m``; 0: independent per point).
    """

    def __init__(self, count: int = 6, radius_m: float = 100.0, start_gap_m: Any = (30.0, 100.0),
                 seed: int | None = None, prior_correlation_m: float | None = None) -> None:
        check_count(count, "surveyed_patches count", 1)
        real_number("surveyed_patches radius_m", radius_m, positive=True)
        gap = np.asarray(start_gap_m, dtype=np.float64)
        if gap.shape != (2,) or not np.isfinite(gap).all() or not (0.0 <= gap[0] < gap[1]):
            raise ValueError(f"surveyed_patches start_gap_m must be (lo, hi) metres with 0 <= lo < hi, got {start_gap_m!r}")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ValueError(f"surveyed_patches seed must be an int >= 0 or None, got {seed!r}")
        if prior_correlation_m is not None:
            real_number("surveyed_patches prior_correlation_m", prior_correlation_m, positive=False)
        self.prior_correlation_m = None if prior_correlation_m is None else float(prior_correlation_m)
        self.count, self.radius_m = int(count), float(radius_m)
        self.start_gap_m = (float(gap[0]), float(gap[1]))
        self.seed = None if seed is None else int(seed)

    @classmethod
    def parse(cls, value: Any) -> SurveyedPatches | None:
        """``None``, a :class:`SurveyedPatches` or its dict (keys ``_PATCH_KEYS``: ``count``, ``radius_m``,
        ``start_gap_m``, ``seed``, ``prior_correlation_m``; unknown keys refused by name)."""
        if value is None or isinstance(value, SurveyedPatches):
            return value
        if not isinstance(value, dict):
            raise ValueError(f"surveyed_patches must be None or a dict with keys {list(_PATCH_KEYS)}, got {value!r}")
        unknown = sorted(set(value) - set(_PATCH_KEYS))
        if unknown:
            raise ValueError(f"surveyed_patches: unknown keys {unknown}; known: {list(_PATCH_KEYS)}")
        return cls(**value)

    def discs(self, extent: tuple[float, float, float, float], terrain_seed: int) -> NDArray[np.float64]:
        """``(count, 3)`` discs ``(x, y, radius)`` (map frame, m) inside ``extent``."""
        x0, x1, y0, y1 = extent
        r = self.radius_m
        if x1 - x0 <= 2 * r or y1 - y0 <= 2 * r:
            raise ValueError(f"surveyed_patches radius_m {r} m does not fit the map extent {extent}; use a smaller radius")
        rng = np.random.default_rng(np.random.SeedSequence([terrain_seed if self.seed is None else self.seed,
                                                            self.count, 7219]))
        c = np.stack([rng.uniform(x0 + r, x1 - r, self.count), rng.uniform(y0 + r, y1 - r, self.count)], axis=1)
        return np.concatenate([c, np.full((self.count, 1), r)], axis=1)



class ActiveLocalizationEnv(AUVEnvBase):
    """Active terrain-aided localization: the action steers the AUV over the ground-truth terrain.

    | | |
    |---|---|
    | Observation | ``Box((73,), float32)``: filter diagnostics, 5×5 map patch (relative depth, log variance), estimate position and heading |
    | Action | ``Box(-1, 1, (1,), float32)``: turn rate ±6 deg/s (``(2,)`` with speed when ``control_speed``) |
    | Reward | ``-(min(position error, D) + 10 m/rad * |heading error|) - control_cost * a0²``, off-map penalty on leaving; in ``[-reward_bound, 0]``; times ``reward_scale`` (1) |
    | Start state | random pose in the central half of the map (with ``surveyed_patches``: ``start_gap_m`` outside the nearest surveyed disc), estimate 20 m off |
    | Termination | the vehicle leaves the mapped area |
    | Truncation | ``episode_steps`` (200) time budget |
    | Arguments | shared (``SharedConfig``), ``control_speed``, ``max_turn_rate_deg``, ``control_cost``, ``off_map_penalty_per_step``, ``off_map_charge``, ``patch_size``, ``patch_spacing_m``, ``faults``, ``surveyed_patches``, ``render_mode`` |
    | Import | ``gym.make("auvgp_env/ActiveLocalization-v0")``; ``-v1`` (one episode-length knob): :class:`ActiveLocalizationV1Env` |

    Every step the vehicle moves for one ping period with the commanded turn rate (and optionally
    speed) at ``altitude`` above the true seabed (never above 2 m depth); the ping is simulated on
    the fly by ray casting at the true pose (``sonar.simulate_pings``), the odometry is the true
    motion plus iid yaw-rate noise (``yaw_rate_std``), and the SVGP-PF inside localizes on the map.

    ## Observation Space
    ``Box(low, high, (19 + 2 P² + 4,), float32)`` with ``P = patch_size`` (5 → 73):

    * 0-18: the filter diagnostics of FilterTuning (``DIAG_NAMES``: normalised ESS, particle
      spread, innovation statistics, map variance at the beams, log-likelihood, odometry, dt);
    * the map around the estimate on a P×P grid spaced ``patch_spacing_m`` (10 m) in the
      estimate's body frame (rows forward, columns to port): ``P²`` map-mean depths relative
      to the map mean below the estimate (m, ±50; their differences are the local slope), then
      ``P²`` log10 map variances (m², [-6, 4]);
    * the estimate's position in the map extent scaled to [-1, 1] (x, y; ±2 allowed off the map),
      ``sin`` and ``cos`` of its yaw.

    Values are clipped into the bounds (counted in ``info["n_obs_clipped"]``).

    ## Action Space
    ``Box(-1, 1, (1,), float32)``: turn rate ``r = a0 * max_turn_rate_deg`` (6 deg/s); with
    ``control_speed=True`` ``(2,)``: also speed ``= speed * (1 + 0.5 a1)`` (0.75-2.25 m/s by
    default). Out-of-bounds actions are clipped and counted; NaN/inf raise ``ValueError``.

    ## Rewards
    ``r = -(min(|(x, y) - (x_gt, y_gt)|, D) + heading_weight_m_per_rad |wrap(yaw - yaw_gt)|)
    - control_cost * a0²`` for the filter's estimate after the ping (m; 10 m/rad and 0 by default;
    ``D`` the diagonal of the map extent, so a lost filter costs at most ``D``); on the step that
    leaves the map, additionally ``- off_map_penalty_per_step`` (20 m) for every step left in the
    budget (``off_map_charge="penalty"``, this id's default), so leaving early does not pay while
    the filter's error is below that penalty; a filter lost by more than ~20 m loses about as much
    by staying (PPO left the map in 4–11 % of test episodes under it, and in 5–10 % under ``"error"``:
    a lost filter does not know it is leaving; docs/experiments.md). ``off_map_charge="error"`` (``-v1``'s
    default, :func:`off_map_reward`) charges every step left that step's own cost plus the
    penalty instead, so leaving never pays. Every reward lies in ``[-reward_bound, 0]``,
    ``reward_bound = S + off_map_penalty_per_step episode_steps`` with ``S = D +
    heading_weight_m_per_rad π + control_cost`` (``"error"``: ``S + (S + off_map_penalty_per_step)
    episode_steps``; an attribute of the env, m); the bounded filter never raises mid-episode.
    ``reward_scale`` (default 1) multiplies the returned reward; ``info["reward_m"]`` is it in metres.

    ## Starting State
    True start uniform in the central half of the map (each axis), heading uniform in [0, 2π);
    the initial estimate (and DR) ``init_offset_m`` (20 m) away in a random direction; the
    filter's particles are spread around it (std 15 m, 15 m, 0.05 rad).

    ## Episode End
    Termination: the true vehicle leaves the map extent (the mapped area). Truncation: after
    ``episode_steps`` steps (the time budget; ``gym.make``'s ``TimeLimit`` is 200).

    ## Arguments
    The shared arguments (:class:`auvgp_env.envs.config.SharedConfig`; ``mission_length_m`` is
    unused) plus ``control_speed`` (False), ``max_turn_rate_deg`` (6), ``control_cost`` (0),
    ``off_map_penalty_per_step`` (20 m), ``off_map_charge`` (None: the id's, ``"penalty"`` here and
    ``"error"`` for ``-v1``; see Rewards), ``patch_size`` (5), ``patch_spacing_m`` (10), ``faults``
    (an ``auvgp_env.sim.faults.FaultConfig`` or its dict, default none: ``inject_ping_faults`` on
    every simulated ping and ``inject_odometry_faults`` on every step's odometry, a gap being one
    step; a map of another area, ``map_offset_m``/``map_rotation_deg``, does not apply to a vehicle
    flown live and is refused), ``surveyed_patches`` (None, or a :class:`SurveyedPatches` or its dict
    ``{"count": 6, "radius_m": 100, "start_gap_m": (30, 100), "seed": None, "prior_correlation_m": None}``:
    with ``map_path="oracle"``,
    the map knows the true seabed over ``count`` fixed discs only and answers the prior elsewhere, and
    episodes start ``start_gap_m`` outside the nearest disc; see ``docs/environments.md`` for what
    today's filters do on it) and ``render_mode``.

    ## Info
    ``pose_gt``, ``estimate``, ``position_error`` (m), ``heading_error`` (rad),
    ``dr_position_error`` (m), ``reward_m`` (m), ``off_map``, ``filter_failures`` (every kind), ``offmap_updates``,
    ``lost`` (the filter is lost now: dead-reckoning fallback), ``n_lost``, ``faults`` (the
    episode's injected fault counts so far), ``action_clipped``, ``n_action_clipped``,
    ``n_obs_clipped``, ``step``.
    """

    default_off_map_charge = "penalty"  # -v0's; -v1 charges the error (ActiveLocalizationV1Env)

    def __init__(
        self,
        render_mode: str | None = None,
        control_speed: bool = False,
        max_turn_rate_deg: float = 6.0,
        control_cost: float = 0.0,
        off_map_penalty_per_step: float = 20.0,
        off_map_charge: str | None = None,
        patch_size: int = 5,
        patch_spacing_m: float = 10.0,
        faults: FaultConfig | dict[str, Any] | None = None,
        surveyed_patches: SurveyedPatches | dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(render_mode=render_mode, **kwargs)
        self.surveyed_patches = SurveyedPatches.parse(surveyed_patches)
        self._discs: NDArray[np.float64] | None = None
        if self.surveyed_patches is not None:
            if self.cfg.map_path != ORACLE_MAP:
                raise ValueError("surveyed_patches makes the map the true seabed over the surveyed discs only, so it "
                                 f"needs map_path='oracle', got map_path={self.cfg.map_path!r}")
            self._discs = self.surveyed_patches.discs(self.map_extent, int(self.cfg.terrain_seed))
            ell = self.surveyed_patches.prior_correlation_m
            key = ("patches", str(self.cfg.terrain), int(self.cfg.terrain_seed), self._discs.tobytes(), ell)
            pred = _PATCH_MAPS.get(key)
            if pred is None:
                if ell is None:
                    ell = GroundTruthPredictor.correlation_length_m(self.terrain)
                pred = _PATCH_MAPS.setdefault(key, GroundTruthPredictor(
                    self.terrain, variance=ORACLE_VARIANCE, surveyed=self._discs,
                    prior_correlation_m=ell if ell > 0 else None))
            self.predictor = pred
        self.faults = with_faults(faults)
        if self.faults.moves_map:
            raise ValueError("faults: map_offset_m / map_rotation_deg (a map of another area) apply to mission "
                             "replays (TerrainLocalization, FilterTuning), not to ActiveLocalization's live vehicle")
        self._fault_counts = FaultCounts()
        self._fault_rng: np.random.Generator | None = None
        # One ValueError naming the kwarg for strings, complex, None, NaN (float() raised TypeError on some)
        for name, v in (("max_turn_rate_deg", max_turn_rate_deg), ("patch_spacing_m", patch_spacing_m)):
            real_number(name, v, positive=True)
        for name, v in (("control_cost", control_cost), ("off_map_penalty_per_step", off_map_penalty_per_step)):
            real_number(name, v, positive=False)
        check_count(patch_size, "patch_size", 1)
        if not (isinstance(control_speed, (bool, np.bool_)) or control_speed in (0, 1)):
            raise ValueError(f"control_speed must be True or False, got {control_speed!r}")
        self.control_speed = bool(control_speed)
        self.max_turn_rate = math.radians(float(max_turn_rate_deg))
        self.control_cost = float(control_cost)
        self.off_map_penalty_per_step = float(off_map_penalty_per_step)
        charge = self.default_off_map_charge if off_map_charge is None else off_map_charge
        if charge not in OFF_MAP_CHARGES:
            raise ValueError(f"off_map_charge must be one of {list(OFF_MAP_CHARGES)} (or None: the id's default), "
                             f"got {off_map_charge!r}")
        self.off_map_charge = charge
        self._pos_cap = position_error_cap(self.map_extent)
        self._on_budget()
        P = int(patch_size)
        self.patch_size = P
        g = (np.arange(P) - (P - 1) / 2.0) * float(patch_spacing_m)
        fwd, port = np.meshgrid(g, g, indexing="ij")
        self._patch_body = np.stack([fwd.ravel(), port.ravel()], axis=-1)  # (P², 2) body-frame offsets (m)
        low = np.concatenate([DIAG_LOW, np.full(P * P, -50.0), np.full(P * P, -6.0), [-2, -2, -1, -1]])
        high = np.concatenate([DIAG_HIGH, np.full(P * P, 50.0), np.full(P * P, 4.0), [2, 2, 1, 1]])
        self.observation_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2 if self.control_speed else 1,), dtype=np.float32)
        self.feature_names = DIAG_NAMES + tuple(f"patch_dz_{i}" for i in range(P * P)) + \
            tuple(f"patch_log10_var_{i}" for i in range(P * P)) + ("x_norm", "y_norm", "sin_yaw", "cos_yaw")
        self.sonar = SonarConfig(n_beams=self.cfg.beams_per_ping)
        self.dr_noise = DRNoise(yaw_rate_std=self.cfg.yaw_rate_std)
        self.dt = self.sonar.ping_period
        self.agent = make_pf_agent(self.cfg, self.predictor, self.sonar)
        self._pose: NDArray[np.float64] | None = None

    def _on_budget(self) -> None:
        """The reward bound (m) depends on the budget through the off-map charge: the worst step,
        leaving the map on the first step (``off_map_reward`` of the worst step reward)."""
        worst = -(self._pos_cap + self.cfg.heading_weight_m_per_rad * math.pi + self.control_cost)
        self.reward_bound = -off_map_reward(worst, self.cfg.episode_steps, self.off_map_penalty_per_step,
                                            self.off_map_charge)

    @staticmethod
    def straight_action(control_speed: bool = False) -> NDArray[np.float32]:
        """The straight-line baseline policy's (constant) action: zero turn rate (and cruise speed)."""
        return np.zeros(2 if control_speed else 1, dtype=np.float32)

    # ------------------------------------------------------------------ dynamics
    def _inside(self, pose: NDArray[np.float64]) -> bool:
        x0, x1, y0, y1 = self.map_extent
        return bool(x0 <= pose[0] <= x1 and y0 <= pose[1] <= y1)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Place the vehicle and the filter (see the class docstring); no options are accepted."""
        super().reset(seed=seed)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; ActiveLocalization accepts none")
        rng = self.np_random
        x, y = self._start_xy(rng)
        yaw = float(rng.uniform(-np.pi, np.pi))
        z = altitude_hold_depth(self.terrain, x, y, self.cfg.altitude, -MIN_DEPTH - self.cfg.altitude)
        self._pose = np.array([x, y, z, 0.0, 0.0, yaw])
        init = initial_estimate(self._pose, self.cfg, rng)
        pf_seed, sim_seed = child_seeds(rng, 2)
        self._sim_rng = np.random.default_rng(sim_seed)
        self._fault_counts = FaultCounts()
        # Drawn only with faults on, so fault-free episodes keep their streams.
        self._fault_rng = np.random.default_rng(child_seeds(rng, 1)[0]) if self.faults.any else None
        self._dr = init.copy()
        self.agent.reset(init, seed=pf_seed)
        self._k = 0
        self._begin_episode()
        self._record(self._pose, self._dr, init, self.agent.filter.particles)
        obs = self._observe(np.zeros(6), 0.0)
        info = {"pose_gt": self._pose.copy(), "initial_estimate": init, **filter_info(self.agent),
                "faults": self._fault_counts.as_dict(), **self._counters()}
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _start_xy(self, rng: np.random.Generator) -> tuple[float, float]:
        """The true start (m): uniform in the central half of the map; with ``surveyed_patches``,
        uniform in the central 80 % among the points ``start_gap_m`` outside the nearest disc."""
        x0, x1, y0, y1 = self.map_extent
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        if self._discs is None:
            hx, hy = (x1 - x0) / 4, (y1 - y0) / 4
            return float(rng.uniform(cx - hx, cx + hx)), float(rng.uniform(cy - hy, cy + hy))
        assert self.surveyed_patches is not None
        lo, hi = self.surveyed_patches.start_gap_m
        hx, hy = 0.4 * (x1 - x0), 0.4 * (y1 - y0)
        d = self._discs
        for _ in range(64):  # vectorised rejection: 256 candidates per round
            x = rng.uniform(cx - hx, cx + hx, 256)
            y = rng.uniform(cy - hy, cy + hy, 256)
            gap = (np.hypot(x[:, None] - d[:, 0], y[:, None] - d[:, 1]) - d[:, 2]).min(axis=1)
            ok = np.flatnonzero((gap >= lo) & (gap <= hi))
            if ok.size:
                return float(x[ok[0]]), float(y[ok[0]])
        raise ValueError(f"surveyed_patches: no start {lo}-{hi} m outside the discs in the central 80 % of the map "
                         f"after 16384 tries; widen start_gap_m or change count / radius_m")

    def _observe(self, odometry: NDArray[np.float64], dt: float) -> NDArray[np.float32]:
        diag = filter_features(self.agent, odometry, dt, self.cfg.beams_per_ping)
        est = self.agent.filter.estimate
        c, s = math.cos(est[5]), math.sin(est[5])
        R = np.array([[c, -s], [s, c]])
        pts = est[:2] + self._patch_body @ R.T
        q = np.concatenate([pts, est[None, :2]], axis=0)
        mean, var = self.predictor.predict(q)
        mean = np.asarray(mean, dtype=np.float64)
        var = np.asarray(var, dtype=np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            dz = mean[:-1] - mean[-1]
            lv = np.log10(np.maximum(var[:-1], 1e-12))
        x0, x1, y0, y1 = self.map_extent
        pos = [2.0 * (est[0] - x0) / (x1 - x0) - 1.0, 2.0 * (est[1] - y0) / (y1 - y0) - 1.0, s, c]
        return self._clip_obs(np.concatenate([diag, dz, lv, pos]), self.observation_space)

    def step(self, action: ArrayLike) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Move one ping period, ping, filter, score."""
        if self._pose is None:
            raise ValueError("call reset() before step()")
        if self._k >= self.cfg.episode_steps or not self._inside(self._pose):
            raise ValueError("the episode is over; call reset() before stepping again")
        a, nclip = check_action(action, 2 if self.control_speed else 1)
        self.n_action_clipped += nclip
        dt = self.dt
        r = float(a[0]) * self.max_turn_rate
        u = self.cfg.speed * (1.0 + 0.5 * float(a[1])) if self.control_speed else self.cfg.speed
        pose, odo_true = kinematic_step(self._pose, u, r, dt, self.terrain, self.cfg.altitude)
        rng = self._sim_rng
        odo, da = corrupt_step(odo_true, pose, self.dr_noise, rng)
        if self._fault_rng is not None:  # faulty odometry feeds DR and the filter, as on a real vehicle
            odo, oc = inject_odometry_faults(odo, self.faults, self._fault_rng)
            self._fault_counts = self._fault_counts + oc
        self._dr = propagate_poses(self._dr, odo, dt)
        pings = simulate_pings(self.terrain, pose[None], self.sonar, rng)
        beams, valid = pings.beams[0], pings.valid[0]
        if self._fault_rng is not None:
            beams, valid, pc = inject_ping_faults(beams, valid, self.faults, self._fault_rng)
            self._fault_counts = self._fault_counts + pc
        self._pose = pose
        f = self.agent.filter
        f.predict(odo, dt, da)
        f.update(beams, valid & np.all(np.isfinite(beams), axis=-1))
        est = f.estimate
        e3 = est[[0, 1, 5]]
        ep, eh, _ = pose_error(e3, pose, self.cfg.heading_weight_m_per_rad)
        reward = -(min(ep, self._pos_cap) + self.cfg.heading_weight_m_per_rad * eh)  # m
        reward -= self.control_cost * float(a[0]) ** 2
        self._k += 1
        self._steps = self._k
        off_map = not self._inside(pose)
        if off_map:
            reward = off_map_reward(reward, self.cfg.episode_steps - self._k, self.off_map_penalty_per_step,
                                    self.off_map_charge)
        if not math.isfinite(reward):  # documented fail-safe; the bounded filter never gets here
            reward = -self.reward_bound
        self._record(pose, self._dr, est, f.particles)
        obs = self._observe(odo, dt)
        info = {"pose_gt": pose.copy(), "estimate": e3, "position_error": ep, "heading_error": eh,
                "dr_position_error": float(math.hypot(self._dr[0] - pose[0], self._dr[1] - pose[1])),
                "reward_m": float(reward), "off_map": off_map, **filter_info(self.agent),
                "faults": self._fault_counts.as_dict(), "action_clipped": nclip, **self._counters()}
        if self.render_mode == "human":
            self.render()
        truncated = (self._k >= self.cfg.episode_steps) and not off_map
        return obs, self._scaled(reward), bool(off_map), bool(truncated), info


class ActiveLocalizationV1Env(ActiveLocalizationEnv):
    """``auvgp_env/ActiveLocalization-v1``: ``-v0`` with one episode-length knob, and leaving the map
    charged at the error the filter had.

    | | |
    |---|---|
    | Truncation | after ``episode_steps`` steps: ``gym.make(id, max_episode_steps=n)`` and ``episode_steps=n`` both set that budget (and ``reward_bound``'s off-map term); no separate ``TimeLimit`` of 200 is registered |
    | Off-map charge | ``off_map_charge="error"``: on the step that leaves the map, every step left in the budget costs that step's own cost plus ``off_map_penalty_per_step`` (20 m), so leaving never pays unless staying would cost more than 20 m per step on top of the present error; ``reward_bound = S + (S + 20 m) episode_steps`` with ``S = D + heading_weight_m_per_rad π + control_cost``. ``"penalty"`` is ``-v0``'s charge (since 2026-12-16; before, ``-v1`` charged ``-v0``'s) |

    Everything else is :class:`ActiveLocalizationEnv`'s.
    """

    one_step_knob = True
    default_off_map_charge = "error"
