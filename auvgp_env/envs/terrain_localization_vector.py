"""``TerrainLocalizationVectorEnv``: ``auvgp_env/TerrainLocalization-v1`` as one batched mission replay.

``gym.make_vec("auvgp_env/TerrainLocalization-v1", num_envs=E, vectorization_mode="vector_entry_point")``.
At each row's reset the single env (``TerrainLocalizationV1Env``) draws and simulates its
mission as it always does; this env then imports the whole replay -- every observation of the
episode (clipped as the single env clips it), the DR and true poses -- into padded ``(E, T, ...)``
buffers. A step is then a gather and the batched scoring of ``TerrainLocalizationV1Env.step``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from auvgp_env.envs.scoring import pose_error_rows
from auvgp_env.envs.terrain_localization import _V1_FLOOR, TerrainLocalizationV1Env
from auvgp_env.envs.vector_env import AUVVectorEnv, clip_obs_rows
from auvgp_env.sim.faults import FaultCounts
from auvgp_env.sim.geometry import wrap_angle

__all__ = ["TerrainLocalizationVectorEnv"]

_OBS_KEYS = ("odometry", "dt", "beams", "valid", "depth_attitude", "dr_pose")


class TerrainLocalizationVectorEnv(AUVVectorEnv):
    """``E`` ``TerrainLocalization-v1`` replays stepped as one batch (see :class:`AUVVectorEnv` for the vector API).

    | | |
    |---|---|
    | Observation | the single env's ``Dict`` batched: odometry (E, 6), dt (E, 1), beams (E, 3B), valid (E, B), depth_attitude (E, 3), dr_pose (E, 6) (float32) |
    | Action | ``Box(-1, 1, (E, 3), float32)``: row ``k`` is env ``k``'s estimate offset from DR (``TerrainLocalizationV1Env``'s mapping) |
    | Reward | ``(E,)``: the single env's ``-(min(position error, D) + 10 m/rad * |heading error|) * reward_scale`` of each row |
    | Termination | never; truncation per row after ``min(episode_steps, pings - 1)`` steps (``max_episode_steps`` is that knob) |
    | Autoreset | NEXT_STEP |
    | Seeding | env ``k`` gets ``seed + k``; each row's episode is the single env's with that seed |
    | Info | the single env's keys (``pose_gt``, ``estimate``, ``position_error``, ``heading_error``, ``dr_position_error``, ``reward_m``, ``faults``, ``action_clipped``, ``n_action_clipped``, ``n_obs_clipped``, ``step``; reset rows: its reset info) plus ``action_nonfinite``, ``n_action_nonfinite``, in Gymnasium's vector format |

    Row ``k`` reset with seed ``s`` gives the observations, rewards, truncations and infos of
    ``gym.make("auvgp_env/TerrainLocalization-v1")`` reset with ``s`` under the same actions
    (tests/test_terrain_localization_vector.py), NaN/inf rows excepted (the single env raises there).
    """

    single_env_cls = TerrainLocalizationV1Env

    def _setup(self) -> None:
        e0 = self.envs[0]
        E = self.num_envs
        self._cap = 0  # padded episode length T (pings) of the buffers
        self._scale = np.asarray(e0.action_scale, dtype=np.float64)  # (3,) m, m, rad per unit
        self._pos_cap = float(e0._pos_cap)
        self._w = float(e0.cfg.heading_weight_m_per_rad)
        self._reward_scale = float(e0.cfg.reward_scale)
        self._k = np.zeros(E, dtype=np.int64)  # index of the ping shown last (the one the action scores)
        self._n_steps = np.zeros(E, dtype=np.int64)
        self._fault_names = tuple(FaultCounts().as_dict())
        self._faults = np.zeros((E, len(self._fault_names)), dtype=np.int64)
        self._replay_obs: dict[str, NDArray[np.float32]] = {}
        self._dr = self._gt = np.zeros((E, 0, 6))
        self._clip = np.zeros((E, 0), dtype=np.int64)
        self._alloc(2)

    def _alloc(self, T: int) -> None:
        """(Re)allocate the ``(E, T, ...)`` replay buffers for episodes of up to ``T`` pings, keeping rows' data."""
        E = self.num_envs
        space: Any = self.single_observation_space  # a Dict (typed as a general Space by VectorEnv)
        new_obs = {key: np.zeros((E, T, *space[key].shape), dtype=np.float32) for key in _OBS_KEYS}
        dr, gt, clip = np.zeros((E, T, 6)), np.zeros((E, T, 6)), np.zeros((E, T), dtype=np.int64)
        c = self._cap
        if c:
            for key in _OBS_KEYS:
                new_obs[key][:, :c] = self._replay_obs[key]
            dr[:, :c], gt[:, :c], clip[:, :c] = self._dr, self._gt, self._clip
        self._replay_obs = new_obs
        self._dr, self._gt, self._clip = dr, gt, clip
        self._cap = T

    def _load_row(self, k: int, obs: Any, info: dict[str, Any]) -> None:
        env = self.envs[k]
        m = env.mission
        T = int(m.n_pings)
        if T > self._cap:
            self._alloc(T)
        b = m.beams[:, env._sel]
        v = m.valid[:, env._sel] & np.all(np.isfinite(b), axis=-1)
        raw = {
            "odometry": m.odometry, "dt": env._dt[:, None], "beams": np.where(v[..., None], b, 0.0).reshape(T, -1),
            "valid": v.astype(np.float64), "depth_attitude": m.depth_attitude, "dr_pose": env._dr,
        }
        clips = np.zeros(T, dtype=np.int64)
        space: Any = self.single_observation_space
        for key in _OBS_KEYS:
            out, n = clip_obs_rows(raw[key], space[key])
            self._replay_obs[key][k, :T] = out
            clips += n
        self._clip[k, :T] = clips
        self._dr[k, :T] = env._dr
        self._gt[k, :T] = m.poses_gt
        self._k[k] = 0
        self._n_steps[k] = int(env._n_steps)
        self._faults[k] = [int(env._fault_counts[name]) for name in self._fault_names]

    def _step_rows(self, actions: NDArray[np.float64], rows: NDArray[np.bool_]) -> tuple[
            Any, NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        E = self.num_envs
        ar = np.arange(E)
        k = self._k
        d = self._dr[ar, k]
        g = self._gt[ar, k]
        # TerrainLocalizationV1Env.action_to_estimate, row-wise (same operations in the same order)
        est = d[:, [0, 1, 5]] + self._scale * actions / np.maximum(1.0 - np.abs(actions), _V1_FLOOR)
        est[:, 2] = wrap_angle(est[:, 2])
        ep, eh, reward_m = pose_error_rows(est, g, self._pos_cap, self._w)
        kn = np.where(rows, k + 1, k)
        self._k = kn
        obs = {key: self._replay_obs[key][ar, kn] for key in _OBS_KEYS}
        self.n_obs_clipped[rows] += self._clip[ar, kn][rows]
        truncated = kn >= self._n_steps
        infos = {
            "pose_gt": g, "estimate": est, "position_error": ep, "heading_error": eh,
            "dr_position_error": np.hypot(d[:, 0] - g[:, 0], d[:, 1] - g[:, 1]), "reward_m": reward_m,
            "faults": {name: self._faults[:, i] for i, name in enumerate(self._fault_names)},
        }
        return obs, reward_m * self._reward_scale, np.zeros(E, dtype=bool), truncated, infos
