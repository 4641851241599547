"""BatchedEstimateToAction: row k acts as EstimateToAction.svgp_pf on the single env k."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import auvgp_env  # noqa: F401  (registers the ids)
from auvgp_env.envs.batched_estimate_to_action import BatchedEstimateToAction
from auvgp_env.envs.terrain_localization import EstimateToAction

ID = "auvgp_env/TerrainLocalization-v1"
KW = {"n_particles": 24, "episode_steps": 10}


def test_rows_act_as_the_single_pf_policy_across_autoresets():
    E = 3
    venv = gym.make_vec(ID, num_envs=E, vectorization_mode="vector_entry_point", **KW)
    obs, infos = venv.reset(seed=5)
    policy = BatchedEstimateToAction.svgp_pf(venv)
    policy.reset(obs, infos)
    singles = [gym.make(ID, **KW) for _ in range(E)]
    s_obs, s_pol = [], []
    for k, env in enumerate(singles):
        o, i = env.reset(seed=5 + k)
        p = EstimateToAction.svgp_pf(env)
        p.reset(o, i)
        s_obs.append(o)
        s_pol.append(p)
    ended = np.zeros(E, bool)
    worst, resets = 0.0, 0
    for _ in range(25):  # 10-step episodes: two autoresets per row
        a = policy.act(obs)
        for k in range(E):
            if not ended[k]:
                worst = max(worst, float(np.abs(s_pol[k].act(s_obs[k]) - a[k]).max()))
        obs, _, te, tr, infos = venv.step(a)
        for k in range(E):
            if ended[k]:
                o, i = singles[k].reset()
                s_pol[k].reset(o, i)
                s_obs[k] = o
                resets += 1
            else:
                s_obs[k] = singles[k].step(a[k])[0]
        if ended.any():
            policy.reset(obs, infos, rows=ended)
        ended = te | tr
    # float32 actions of filters that agree to ~1e-12 m: equal to float32 rounding (1e-6 of a
    # unit action is ~5e-5 m at the 50 m range, far below any estimate difference that matters).
    assert worst <= 1e-6
    assert resets >= 2 * E


def test_needs_a_terrain_localization_vector_env():
    venv = gym.make_vec("auvgp_env/FilterTuning-v1", num_envs=2, vectorization_mode="vector_entry_point",
                        n_particles=8)
    with pytest.raises(ValueError, match="TerrainLocalization-v1 native vector env"):
        BatchedEstimateToAction.svgp_pf(venv)
    with pytest.raises(ValueError, match="native vector env"):
        BatchedEstimateToAction.svgp_pf(gym.vector.SyncVectorEnv([lambda: gym.make(ID, **KW)]))
