"""``ActiveLocalizationVectorEnv``: ``auvgp_env/ActiveLocalization-v1`` with E vehicles flown, pinged and filtered as one batch.

``gym.make_vec("auvgp_env/ActiveLocalization-v1", num_envs=E, vectorization_mode="vector_entry_point")``.
Each row's reset is the single env's own (``ActiveLocalizationV1Env.reset``: start pose, initial
estimate, child seeds, filter cloud); this env then imports the row's vehicle, DR pose and
generators, and its filter into a :class:`agents.batched_particle_filter.BatchedParticleFilter`.
A step is then batched over the stepped rows (``auvgp_env.sim.vehicle_batch``):

1. the kinematic step at ``altitude`` over the true seabed (:func:`kinematic_step_batch`);
2. the navigation sensors' noise (:func:`corrupt_step_batch`) and DR;
3. one ping per row by **one** batched ray cast (:func:`simulate_pings_batch`);
4. the filters' predict and update (one batched particle filter);
5. reward, termination on leaving the map (with the off-map penalty), and the observation: the
   filter diagnostics, the map patch around each estimate (one map query for all rows) and the
   estimate's position.

Every random draw comes from row k's own generators (the single env's ``_sim_rng``, the filter's
``rng``, the fault generator) in the single env's order, so row k is the single episode.

Faults (``faults=``) are the one per-row path: a row's odometry and ping faults are injected by
the single env's functions (``inject_odometry_faults`` / ``inject_ping_faults`` on that row, with
its own fault generator), a loop over the rows only when faults are configured; the rest of the
step stays batched.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.batched_particle_filter import BatchedParticleFilter
from auvgp_env.envs.active_localization import ActiveLocalizationV1Env, off_map_reward
from auvgp_env.envs.features import filter_features_batch, filter_info_batch
from auvgp_env.envs.scoring import pose_error_rows
from auvgp_env.envs.vector_env import AUVVectorEnv, clip_obs_rows
from auvgp_env.sim.dead_reckoning import propagate_poses
from auvgp_env.sim.faults import FaultCounts, inject_odometry_faults, inject_ping_faults
from auvgp_env.sim.vehicle_batch import corrupt_step_batch, kinematic_step_batch, simulate_pings_batch

__all__ = ["ActiveLocalizationVectorEnv"]


class ActiveLocalizationVectorEnv(AUVVectorEnv):
    """``E`` ``ActiveLocalization-v1`` episodes stepped as one batch (see :class:`AUVVectorEnv` for the vector API).

    | | |
    |---|---|
    | Observation | ``Box((E, 73), float32)``: row ``k`` is env ``k``'s observation (diagnostics, map patch, estimate position) |
    | Action | ``Box(-1, 1, (E, 1), float32)`` turn rate (``(E, 2)`` with speed when ``control_speed``); a NaN/inf row flies straight at cruise speed (the zero action) |
    | Reward | ``(E,)``: the single env's reward of each row (m, times ``reward_scale``) |
    | Termination | per row, the vehicle leaves the mapped area; truncation after ``episode_steps`` (``max_episode_steps``) |
    | Autoreset | NEXT_STEP |
    | Seeding | env ``k`` gets ``seed + k``; each row's episode is the single env's with that seed |
    | Info | the single env's keys (``pose_gt``, ``estimate``, ``position_error``, ``heading_error``, ``dr_position_error``, ``reward_m``, ``off_map``, ``lost``, ``filter_failures``, ``offmap_updates``, ``n_lost``, ``faults``, ``action_clipped``, ``n_action_clipped``, ``n_obs_clipped``, ``step``; reset rows: its reset info) plus ``action_nonfinite``, ``n_action_nonfinite``, in Gymnasium's vector format |

    Row ``k`` reset with seed ``s`` gives the observations, rewards, terminations, truncations and
    infos of ``gym.make("auvgp_env/ActiveLocalization-v1")`` reset with ``s`` under the same
    actions (``tests/test_active_localization_vector.py``), NaN/inf rows excepted (the single env
    raises there). The vehicle, sensors and pings are bitwise the single env's; the filter agrees
    to rounding (see :class:`~agents.batched_particle_filter.BatchedParticleFilter`).
    """

    single_env_cls = ActiveLocalizationV1Env

    def _setup(self) -> None:
        e0 = self.envs[0]
        E = self.num_envs
        self._pose = np.zeros((E, 6))  # true vehicle poses (map frame)
        self._dr = np.zeros((E, 6))  # dead-reckoned poses (map frame)
        self._fault_names = tuple(FaultCounts().as_dict())
        self._faults = np.zeros((E, len(self._fault_names)), dtype=np.int64)
        # Each row's env._sim_rng, replaced at the row's reset (the base refuses to step rows never reset).
        self._sim_rngs: list[np.random.Generator] = [np.random.default_rng(0) for _ in range(E)]
        self._fault_rngs: list[np.random.Generator | None] = [None] * E
        self.bpf = BatchedParticleFilter([env.agent.filter for env in self.envs])
        self._n_beams = int(e0.cfg.beams_per_ping)
        self._patch_body = np.asarray(e0._patch_body, dtype=np.float64)  # (P², 2) body-frame offsets (m)

    def _load_row(self, k: int, obs: Any, info: dict[str, Any]) -> None:
        env = self.envs[k]
        self._pose[k] = env._pose
        self._dr[k] = env._dr
        # The single env's own generators (same objects): row k continues their streams.
        self._sim_rngs[k] = env._sim_rng
        self._fault_rngs[k] = env._fault_rng
        self._faults[k] = [int(v) for v in env._fault_counts.as_dict().values()]
        self.bpf.load(k)

    # ------------------------------------------------------------------ the batched step
    def _step_rows(self, actions: NDArray[np.float64], rows: NDArray[np.bool_]) -> tuple[
            Any, NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        e0 = self.envs[0]
        cfg = e0.cfg
        E = self.num_envs
        idx = np.flatnonzero(rows)
        dt = float(e0.dt)
        a = actions[idx]
        # ActiveLocalizationEnv.step's action mapping, row-wise (same operations, same order)
        turn = a[:, 0] * e0.max_turn_rate
        speed = cfg.speed * (1.0 + 0.5 * a[:, 1]) if e0.control_speed else np.full(idx.size, cfg.speed)
        pose, odo_true = kinematic_step_batch(self._pose[idx], speed, turn, dt, e0.terrain, cfg.altitude)
        sim = [self._sim_rngs[k] for k in idx]
        odo, da = corrupt_step_batch(odo_true, pose, e0.dr_noise, sim)
        faulty = [i for i, k in enumerate(idx) if self._fault_rngs[k] is not None]
        for i in faulty:  # faults configured: the single env's per-step functions on that row
            odo[i], oc = inject_odometry_faults(odo[i], e0.faults, self._fault_rngs[idx[i]])
            self._faults[idx[i]] += list(oc.as_dict().values())
        self._dr[idx] = propagate_poses(self._dr[idx], odo, dt)
        pings = simulate_pings_batch(e0.terrain, pose, e0.sonar, sim)
        beams, valid = pings.beams, pings.valid
        for i in faulty:
            beams[i], valid[i], pc = inject_ping_faults(beams[i], valid[i], e0.faults, self._fault_rngs[idx[i]])
            self._faults[idx[i]] += list(pc.as_dict().values())
        self._pose[idx] = pose

        odo_all, dt_all, da_all = np.zeros((E, 6)), np.full(E, dt), np.zeros((E, 3))
        odo_all[idx], da_all[idx] = odo, da
        b_all = np.zeros((E, beams.shape[1], 3))
        v_all = np.zeros((E, beams.shape[1]), dtype=bool)
        b_all[idx], v_all[idx] = beams, valid & np.all(np.isfinite(beams), axis=-1)
        self.bpf.predict(odo_all, dt_all, da_all, rows=rows)
        self.bpf.update(b_all, v_all, rows=rows)
        est = self.bpf.estimate

        reward_m, ep, eh, off_map = self._score(est[idx], pose, a[:, 0], self.steps[idx])
        obs = self._observe(est, odo_all, dt_all, idx)
        # full-size (E, ...) values; the base keeps the stepped rows
        full = lambda v, fill=0.0: _scatter(E, idx, v, fill)  # noqa: E731
        dr_err = np.hypot(self._dr[idx, 0] - pose[:, 0], self._dr[idx, 1] - pose[:, 1])
        infos: dict[str, Any] = {
            "pose_gt": self._pose.copy(), "estimate": est[:, [0, 1, 5]], "position_error": full(ep),
            "heading_error": full(eh), "dr_position_error": full(dr_err), "reward_m": full(reward_m),
            "off_map": full(off_map, False), **filter_info_batch(self.bpf),
            "faults": {name: self._faults[:, j].copy() for j, name in enumerate(self._fault_names)},
        }
        truncated = full((self.steps[idx] >= cfg.episode_steps) & ~off_map, False)
        return obs, full(reward_m * cfg.reward_scale), full(off_map, False), truncated, infos

    def _score(self, est: NDArray[np.float64], pose: NDArray[np.float64], a0: NDArray[np.float64],
               k: NDArray[np.int64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
                                               NDArray[np.bool_]]:
        """Reward (m), position error (m), |heading error| (rad) and off-map flag of stepped rows.

        ``ActiveLocalizationEnv.step``'s scoring row-wise (``scoring.pose_error_rows``, then the
        same float64 operations in the same order; rewards agree to ~1e-14 m).
        """
        e0 = self.envs[0]
        ep, eh, reward = pose_error_rows(est[:, [0, 1, 5]], pose, e0._pos_cap, e0.cfg.heading_weight_m_per_rad)
        reward = reward - e0.control_cost * a0 ** 2
        off_map = ~self._inside(pose)
        reward = np.where(off_map, off_map_reward(reward, e0.cfg.episode_steps - k, e0.off_map_penalty_per_step,
                                                  e0.off_map_charge), reward)
        reward = np.where(np.isfinite(reward), reward, -e0.reward_bound)  # the single env's fail-safe
        return reward, ep, eh, off_map

    def _inside(self, pose: NDArray[np.float64]) -> NDArray[np.bool_]:
        """``ActiveLocalizationEnv._inside`` row-wise: the true position inside the map extent (inclusive)."""
        x0, x1, y0, y1 = self.envs[0].map_extent
        return (x0 <= pose[:, 0]) & (pose[:, 0] <= x1) & (y0 <= pose[:, 1]) & (pose[:, 1] <= y1)

    def _observe(self, est: NDArray[np.float64], odo: NDArray[np.float64], dt: NDArray[np.float64],
                 idx: NDArray[np.intp]) -> NDArray[np.float32]:
        """``ActiveLocalizationEnv._observe`` of rows ``idx`` (other rows zero); counts their clips.

        The patch points are the single env's ``patch_body @ R.T`` per row (one stacked matmul, the
        same per-row product), and all rows' patches go to the map in one query.
        """
        e0 = self.envs[0]
        E = self.num_envs
        obs = np.zeros((E, e0.observation_space.shape[0]), dtype=np.float32)
        if idx.size == 0:
            return obs
        diag = filter_features_batch(self.bpf, odo, dt, self._n_beams)[idx]
        obs[idx], n = self._observe_rows(diag, est[idx])
        self.n_obs_clipped[idx] += n
        return obs

    def _observe_rows(self, diag: NDArray[np.float64], est: NDArray[np.float64]) -> tuple[
            NDArray[np.float32], NDArray[np.int64]]:
        """Observations ``(R, d)`` of rows with diagnostics ``diag`` ``(R, 19)`` and estimates
        ``est`` ``(R, 6)``, and each row's count of clipped values."""
        e0 = self.envs[0]
        c, s = np.cos(est[:, 5]), np.sin(est[:, 5])
        R = np.empty((est.shape[0], 2, 2))
        R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = c, -s, s, c
        pts = est[:, None, :2] + self._patch_body @ np.swapaxes(R, -1, -2)
        q = np.concatenate([pts, est[:, None, :2]], axis=1)
        mean, var = e0.predictor.predict(q)
        mean = np.asarray(mean, dtype=np.float64)
        var = np.asarray(var, dtype=np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            dz = mean[:, :-1] - mean[:, -1:]
            lv = np.log10(np.maximum(var[:, :-1], 1e-12))
        x0, x1, y0, y1 = e0.map_extent
        pos = np.stack([2.0 * (est[:, 0] - x0) / (x1 - x0) - 1.0, 2.0 * (est[:, 1] - y0) / (y1 - y0) - 1.0, s, c],
                       axis=1)
        return clip_obs_rows(np.concatenate([diag, dz, lv, pos], axis=1), e0.observation_space)


def _scatter(E: int, idx: NDArray[np.intp], v: NDArray[Any], fill: Any) -> NDArray[Any]:
    """An ``(E, ...)`` array with ``v`` at rows ``idx`` and ``fill`` elsewhere."""
    v = np.asarray(v)
    out = np.full((E, *v.shape[1:]), fill, dtype=v.dtype)
    out[idx] = v
    return out

