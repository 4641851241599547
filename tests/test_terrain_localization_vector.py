"""TerrainLocalizationVectorEnv is TerrainLocalization-v1: row k with seed s equals gym.make(ID) with seed s
under the same actions, step by step and across autoresets (observations, rewards, flags and infos)."""

import gymnasium as gym
import numpy as np
import pytest
from _env_helpers import FAST, equal

from auvgp_env.envs.assets import get_terrain_cached
from auvgp_env.envs.config import SharedConfig
from auvgp_env.envs.episodes import default_transect

# Two arithmetic paths compared (make test-portable reruns these, tests/conftest.py).
pytestmark = pytest.mark.portability

ID = "auvgp_env/TerrainLocalization-v1"
VEC_ONLY = ("action_nonfinite", "n_action_nonfinite")


def rows_of(infos, n):
    from auvgp_env.envs.sb3_vec_env import split_infos
    return split_infos(infos, n)


def assert_same_info(vi, si):
    vi = {k: v for k, v in vi.items() if k not in VEC_ONLY}
    assert vi.keys() == si.keys()
    for key in si:  # bitwise: the rows run the single env's arithmetic (np.hypot on both sides, envs/scoring.py)
        if isinstance(si[key], dict):
            assert vi[key] == si[key]
        else:
            assert np.array_equal(np.asarray(vi[key]), np.asarray(si[key])), key


def run_pair(n_envs, seed, steps, kw, options=None, action_scale=1.05):
    """Step the vector env and n single envs with one random finite action sequence (a few
    values beyond ±1, so clipping is exercised); compare everything at every step."""
    v = gym.make_vec(ID, num_envs=n_envs, vectorization_mode="vector_entry_point", **kw)
    singles = [gym.make(ID, **kw) for _ in range(n_envs)]
    obs, info = v.reset(seed=seed, options=options)
    vinfo = rows_of(info, n_envs)
    done = [False] * n_envs
    for k, e in enumerate(singles):
        o, i = e.reset(seed=seed + k, options=options)
        assert equal({key: x[k] for key, x in obs.items()}, o)
        assert_same_info(vinfo[k], i)
    rng = np.random.default_rng(seed)
    n_resets = 0
    for _ in range(steps):
        a = rng.uniform(-action_scale, action_scale, (n_envs, 3)).astype(np.float32)
        obs, r, te, tr, info = v.step(a)
        vinfo = rows_of(info, n_envs)
        for k, e in enumerate(singles):
            if done[k]:  # NEXT_STEP: the vector env resets this row now; the single env's own reset
                o, i = e.reset()
                rs, tes, trs = 0.0, False, False
                n_resets += 1
            else:
                o, rs, tes, trs, i = e.step(a[k])
            assert equal({key: x[k] for key, x in obs.items()}, o)  # float32 observations: bitwise
            assert r[k] == rs
            assert te[k] == tes and tr[k] == trs
            assert_same_info(vinfo[k], i)
            done[k] = tes or trs
    return n_resets


def test_rows_equal_single_envs_across_autoresets():
    # 8-step episodes, 20 steps: every row goes through two autoresets
    assert run_pair(3, 100, 20, {**FAST, "max_episode_steps": 8}) == 6


def test_episode_steps_kwarg_faults_and_reward_scale_are_the_single_envs():
    kw = {**FAST, "episode_steps": 5, "reward_scale": 0.01,
          "faults": {"drop_ping_rate": 0.3, "nan_beam_rate": 0.05, "odometry_spike_rate": 0.2}}
    assert run_pair(2, 7, 13, kw, action_scale=1.5) == 4


def test_an_initial_heading_error_is_the_single_envs():
    assert run_pair(2, 31, 6, {**FAST, "max_episode_steps": 5, "init_heading_std_deg": 5.0}) == 2


def test_a_longer_mission_option_grows_the_replay_buffers():
    cfg = SharedConfig.from_kwargs({**FAST, "mission_length_m": 30.0})
    m = default_transect(cfg, get_terrain_cached(cfg.terrain, cfg.terrain_seed), np.random.default_rng(3))
    kw = {**FAST, "max_episode_steps": 6}  # default transect: 7 pings; the option has more
    assert m.n_pings > 7
    run_pair(2, 1, 9, kw, options={"mission": m})


@pytest.mark.parametrize("n_envs", [1, 4])
def test_one_and_four_rows(n_envs):
    run_pair(n_envs, 42, 6, {**FAST, "max_episode_steps": 3})
