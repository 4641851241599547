"""SB3VecEnv: the SB3 VecEnv contract over the native vector env -- the same observations, rewards,
dones and infos (terminal_observation, TimeLimit.truncated) as DummyVecEnv over single envs with the
same seeds and actions; seed/options semantics; sub-env access; SB3 wrappers and PPO run on it."""

import gymnasium as gym
import numpy as np
import pytest
from _env_helpers import FAST, equal
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

from auvgp_env.envs.budget import EpisodeBudget
from auvgp_env.envs.sb3_vec_env import SB3VecEnv, make_sb3_vec_env, split_infos

# Two arithmetic paths compared (make test-portable reruns these, tests/conftest.py).
pytestmark = pytest.mark.portability

ID = "auvgp_env/TerrainLocalization-v1"
KW = {**FAST, "max_episode_steps": 4}
VEC_ONLY = ("action_nonfinite", "n_action_nonfinite")


def dummy(n, seed):
    d = DummyVecEnv([lambda: gym.make(ID, **KW) for _ in range(n)])
    d.seed(seed)
    return d


def strip(info):
    return {k: v for k, v in info.items() if k not in VEC_ONLY}


def test_same_trajectories_as_dummy_vec_env_across_autoresets():
    n = 3
    ours, ref = make_sb3_vec_env(ID, n, seed=11, **KW), dummy(n, 11)
    assert isinstance(ours, SB3VecEnv)
    assert ours.observation_space == ref.observation_space and ours.action_space == ref.action_space
    assert equal(dict(ours.reset()), dict(ref.reset()))
    assert equal(ours.reset_infos, ref.reset_infos)
    rng = np.random.default_rng(0)
    n_done = 0
    for _ in range(10):  # 4-step episodes: two same-step resets per env
        a = rng.uniform(-1.1, 1.1, (n, 3)).astype(np.float32)
        o1, r1, d1, i1 = ours.step(a)
        o2, r2, d2, i2 = ref.step(a)
        # bitwise: rewards are float32 on both sides, from float64 rewards equal to the last bit here
        assert equal(dict(o1), dict(o2)) and equal(r1, r2) and equal(d1, d2)
        assert equal([strip(i) for i in i1], i2)  # incl. terminal_observation and TimeLimit.truncated
        assert equal(ours.reset_infos, ref.reset_infos)
        n_done += int(d1.sum())
    assert n_done == 2 * n and all(i["TimeLimit.truncated"] for i in i1 if "terminal_observation" in i)


def test_seed_is_used_at_the_next_reset_only_and_options_reach_the_envs():
    v = make_sb3_vec_env(ID, 2, **KW)
    assert v.seed(5) == [5, 6]
    a = v.reset()
    b = v.reset()  # seeds were used once: a different episode now
    v.seed(5)
    c = v.reset()
    assert equal(dict(a), dict(c)) and not np.array_equal(a["dr_pose"], b["dr_pose"])
    from auvgp_env.envs.assets import get_terrain_cached
    from auvgp_env.envs.config import SharedConfig
    from auvgp_env.envs.episodes import default_transect
    cfg = SharedConfig.from_kwargs({**FAST, "mission_length_m": 12.0})
    m = default_transect(cfg, get_terrain_cached(cfg.terrain, cfg.terrain_seed), np.random.default_rng(0))
    v.set_options({"mission": m})
    v.reset()
    assert [i["n_pings"] for i in v.reset_infos] == [m.n_pings] * 2
    v.set_options([{"mission": m}, {}])  # per-env options
    v.reset()
    assert v.reset_infos[0]["n_pings"] == m.n_pings and v.reset_infos[1]["n_pings"] != m.n_pings


def test_sub_env_access():
    v = make_sb3_vec_env(ID, 3, seed=0, **KW)
    assert v.get_attr("one_step_knob") == [True] * 3
    v.set_attr("tag", 7, indices=[0, 2])
    assert v.get_attr("tag", indices=[0, 2]) == [7, 7] and not hasattr(v.venv.envs[1], "tag")
    assert [x.shape for x in v.env_method("estimate_to_action", np.zeros(3), np.zeros(6), indices=1)] == [(3,)]
    assert v.env_is_wrapped(EpisodeBudget) == [False] * 3  # the rows are the bare -v1 envs
    assert v.render_mode is None
    with pytest.raises(ValueError, match="NEXT_STEP"):
        SB3VecEnv(gym.make_vec(ID, num_envs=2, vectorization_mode="sync", vector_kwargs={
            "autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}, **KW))
    v.close()


def test_split_infos_keeps_only_masked_keys_and_python_scalars():
    infos = {"a": np.array([1.5, 0.0]), "_a": np.array([True, False]),
             "d": {"x": np.array([1, 2]), "_x": np.array([True, True])}, "_d": np.array([False, True]),
             "p": np.zeros((2, 3)), "_p": np.array([True, True])}
    s = split_infos(infos, 2)
    assert s[0] == {"a": 1.5, "p": s[0]["p"]} and type(s[0]["a"]) is float and s[0]["p"].shape == (3,)
    assert s[1]["d"] == {"x": 2} and "a" not in s[1]


def test_sb3_wrappers_and_ppo_train_on_it():
    v = VecNormalize(VecMonitor(make_sb3_vec_env(ID, 4, seed=0, **KW)), norm_reward=True)
    model = PPO("MultiInputPolicy", v, n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu",
                policy_kwargs={"net_arch": [16]})
    model.learn(64)
    assert model.num_timesteps == 64 and len(model.ep_info_buffer) >= 4  # 16 steps x 4 envs, 4-step episodes
    assert all(np.isfinite(ep["r"]) for ep in model.ep_info_buffer)
