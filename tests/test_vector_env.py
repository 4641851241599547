"""AUVVectorEnv (the native vector envs' base) through TerrainLocalization-v1: registration, spaces,
NEXT_STEP autoreset, reset_mask, seeds, bad-action rows, Gymnasium-style vector checks, pickling."""

import functools
import pickle

import gymnasium as gym
import numpy as np
import pytest
from _env_helpers import FAST, equal
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode

from auvgp_env.envs.budget import EpisodeBudget
from auvgp_env.envs.terrain_localization_vector import TerrainLocalizationVectorEnv
from auvgp_env.envs.vector_env import AUVVectorEnv, check_actions, clip_obs_rows

# Two arithmetic paths compared (make test-portable reruns these, tests/conftest.py).
pytestmark = pytest.mark.portability

ID = "auvgp_env/TerrainLocalization-v1"
KW = {**FAST, "max_episode_steps": 4}  # 4-step episodes: autoresets within a few steps
VEC_ONLY = ("action_nonfinite", "_action_nonfinite", "n_action_nonfinite", "_n_action_nonfinite")


def make(n=3, **kw):
    return gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point", **{**KW, **kw})


def single(seed, **kw):
    e = gym.make(ID, **{**KW, **kw})
    return e, e.reset(seed=seed)


def row(tree, k):
    """Row k of a batched observation (dict of arrays)."""
    return {key: v[k] for key, v in tree.items()}


def strip(info):
    return {k: v for k, v in info.items() if k not in VEC_ONLY}


def test_make_vec_returns_the_native_env_and_gym_make_keeps_the_budget_wrapper():
    v = gym.make_vec(ID, num_envs=2, **KW)  # default mode: the registered vector entry point
    assert isinstance(v, TerrainLocalizationVectorEnv) and isinstance(v, AUVVectorEnv)
    assert v.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert v.spec is not None and v.spec.id == ID
    assert v.observation_space["beams"].shape == (2, 96) and v.action_space.shape == (2, 3)
    assert v.single_action_space == gym.make(ID, **FAST).action_space
    e = gym.make(ID, **KW)
    assert isinstance(e, EpisodeBudget) and e.unwrapped.cfg.episode_steps == 4
    s = gym.make_vec(ID, num_envs=2, vectorization_mode="sync", **KW)
    assert isinstance(s, gym.vector.SyncVectorEnv)
    assert all(isinstance(x, EpisodeBudget) for x in s.envs)
    with pytest.raises(ValueError, match="disagree"):
        make(2, episode_steps=5)  # max_episode_steps=4 and episode_steps=5: one knob in -v1
    with pytest.raises(ValueError, match="render a single env"):
        make(2, render_mode="rgb_array")
    with pytest.raises(ValueError, match="num_envs"):
        make(0)


def test_seeds_are_s_plus_k_or_a_list_and_reset_mask_resets_only_those_rows():
    v = make(3)
    obs, info = v.reset(seed=10)
    for k in range(3):
        _, (o, i) = single(10 + k)
        assert equal(row(obs, k), o) and info["agent_seed"][k] == i["agent_seed"]
    obs2, info2 = v.reset(seed=[7, None, 3])
    assert equal(row(obs2, 0), single(7)[1][0]) and equal(row(obs2, 2), single(3)[1][0])
    mask = np.array([False, True, False])
    obs3, info3 = v.reset(seed=20, options={"reset_mask": mask})
    assert equal(row(obs3, 1), single(21)[1][0])  # row 1 gets seed + 1, as SyncVectorEnv's scheme
    for k in (0, 2):
        assert equal(row(obs3, k), row(obs2, k))  # untouched rows keep their observation
    assert info3["_agent_seed"].tolist() == [False, True, False]
    for bad in (np.array([1, 0, 1]), np.zeros(3, bool), np.ones(2, bool)):
        with pytest.raises(ValueError, match="reset_mask"):
            v.reset(options={"reset_mask": bad})
    with pytest.raises(ValueError, match="seed"):
        v.reset(seed=[1, 2])


def test_next_step_autoreset_returns_the_reset_observation_reward_0_and_the_reset_info():
    v = make(2)
    a = np.full((2, 3), 0.1, np.float32)
    obs, _ = v.reset(seed=0)
    singles = [single(k) for k in range(2)]
    for t in range(4):
        obs, r, te, tr, info = v.step(a)
        assert tr.tolist() == ([True, True] if t == 3 else [False, False]) and not te.any()
    obs, r, te, tr, info = v.step(a)  # the rows ended: this step resets them (np_random continues)
    assert r.tolist() == [0.0, 0.0] and not te.any() and not tr.any()
    assert info["_agent_seed"].all() and not info.get("_estimate", np.zeros(2, bool)).any()
    for k, (e, _) in enumerate(singles):
        for _ in range(4):
            e.step(a[k])
        o, i = e.reset()  # no seed: the env's generator goes on
        assert equal(row(obs, k), o) and info["agent_seed"][k] == i["agent_seed"]
    obs, r, te, tr, info = v.step(a)
    assert info["step"].tolist() == [1, 1] and (r < 0).all()


def test_a_nan_row_gets_the_neutral_action_is_counted_and_leaves_the_other_rows_alone():
    v, ref = make(3), make(3)
    v.reset(seed=5)
    ref.reset(seed=5)
    a = np.random.default_rng(0).uniform(-0.9, 0.9, (3, 3)).astype(np.float32)
    bad = a.copy()
    bad[1, 0] = np.nan
    bad[2, 2] = np.inf
    good = a.copy()
    good[1:] = 0.0  # the neutral (zero) action of -v1
    for n in (1, 2):
        x, y = v.step(bad), ref.step(good)
        assert data_equivalence(x[:4], y[:4], exact=True)
        assert equal(strip(x[4]), strip(y[4]))
        assert x[4]["action_nonfinite"].tolist() == [False, True, True]
        assert x[4]["n_action_nonfinite"].tolist() == [0, n, n]
        assert x[4]["n_action_clipped"].tolist() == [0, 0, 0]  # a neutral row counts no clip


def test_out_of_bounds_values_are_clipped_and_counted_per_row_like_the_single_env():
    v = make(2)
    v.reset(seed=3)
    e, _ = single(4)
    a = np.array([[0.2, 0.1, 0.0], [1.5, -2.0, 0.3]], np.float32)
    for n in (1, 2):
        _, r, _, _, info = v.step(a)
        _, rs, _, _, i1 = e.step(a[1])
        assert info["action_clipped"].tolist() == [0, 2] and info["n_action_clipped"].tolist() == [0, 2 * n]
        # scored clipped, like the single env; bitwise: both score with np.hypot (envs/scoring.py)
        assert i1["n_action_clipped"] == 2 * n and r[1] == rs


def test_bad_actions_are_value_errors_naming_the_shape():
    v = make(2)
    with pytest.raises(ValueError, match="reset"):
        v.step(np.zeros((2, 3)))
    v.reset(seed=0)
    for a in (None, "x", np.zeros((2, 2)), np.zeros((3, 3)), np.zeros((2, 3), complex), [[0, 0], [0, 0, 0]]):
        with pytest.raises(ValueError, match="actions must be"):
            v.step(a)
    with pytest.raises(ValueError, match="render a single env"):
        v.render()


def test_check_actions_and_clip_obs_rows_match_the_single_env_helpers():
    from auvgp_env.envs.scoring import check_action, clip_into
    rng = np.random.default_rng(1)
    a = rng.uniform(-2, 2, (50, 4))
    c, n, bad = check_actions(a, 50, 4, np.zeros(4))
    for k in range(50):
        ck, nk = check_action(a[k], 4)
        assert np.array_equal(c[k], ck) and n[k] == nk and not bad[k]
    box = gym.spaces.Box(-1.0, 1.0, (5,), np.float32)
    x = rng.normal(0, 1.5, (20, 5))
    x[3, 1] = np.nan
    out, cnt = clip_obs_rows(x, box)
    for k in range(20):
        ok, nk = clip_into(x[k], box.low.astype(np.float64), box.high.astype(np.float64))
        assert np.array_equal(out[k], ok) and cnt[k] == nk


def test_gymnasium_style_vector_checks():
    """gymnasium 1.4 ships no vector-env checker (gymnasium.utils.env_checker checks single envs):
    its single-env checks, applied to the batch, plus equality with SyncVectorEnv."""
    v, w = make(3), make(3)
    obs, info = v.reset(seed=1)
    assert v.observation_space.contains(obs) and isinstance(info, dict)
    assert data_equivalence(v.reset(seed=1), w.reset(seed=1), exact=True)  # seed determinism
    v.action_space.seed(0)
    for _ in range(6):  # step determinism across an autoreset; returned data is not reused
        a = v.action_space.sample()
        x, y = v.step(a), w.step(a)
        assert data_equivalence(x, y, exact=True) and v.observation_space.contains(x[0])
        assert x[1].dtype == np.float64 and x[2].dtype == np.bool_ and x[3].dtype == np.bool_
        x[0]["beams"][:] = 1e9
        assert not np.array_equal(v._obs_buf["beams"], x[0]["beams"])
    s = gym.make_vec(ID, num_envs=3, vectorization_mode="sync", **KW)
    # the native env's rows are the single envs' resets (docs/environments.md "It is the same environment")
    assert data_equivalence(make(3).reset(seed=2), s.reset(seed=2), exact=True)


def test_the_factory_and_the_spec_pickle_and_build_an_equal_env():
    factory = functools.partial(gym.make_vec, ID, num_envs=2, vectorization_mode="vector_entry_point", **KW)
    again = pickle.loads(pickle.dumps(factory))
    a, b = factory(), again()
    assert data_equivalence(a.reset(seed=4), b.reset(seed=4), exact=True)
    act = np.full((2, 3), -0.3, np.float32)
    assert data_equivalence(a.step(act), b.step(act), exact=True)
    c = gym.make_vec(pickle.loads(pickle.dumps(a.spec)))  # the spec records num_envs and the mode
    assert isinstance(c, TerrainLocalizationVectorEnv) and c.num_envs == 2
    assert data_equivalence(c.reset(seed=4)[0], a.reset(seed=4)[0], exact=True)
    d = pickle.loads(pickle.dumps(a))  # the env itself too (its single envs pickle)
    assert data_equivalence(d.step(act), a.step(act), exact=True)


def test_get_set_call_and_close():
    v = make(2)
    assert v.get_attr("one_step_knob") == (True, True)
    v.set_attr("tag", [1, 2])
    assert v.get_attr("tag") == (1, 2)
    assert [x.shape for x in v.call("estimate_to_action", np.zeros(3), np.zeros(6))] == [(3,), (3,)]
    v.close()
    assert v.closed


def test_gymnasium_vector_wrappers_run_on_it():
    """RecordEpisodeStatistics reads metadata["autoreset_mode"] (NEXT_STEP) and the flags;
    DictInfoToList reads the vector-format infos."""
    v = gym.wrappers.vector.RecordEpisodeStatistics(make(2))
    v.reset(seed=0)
    total = np.zeros(2)
    for _ in range(4):
        _, r, _, tr, info = v.step(np.zeros((2, 3), np.float32))
        total += r
    assert tr.all() and np.allclose(info["episode"]["r"], total, rtol=1e-6) and info["episode"]["l"].tolist() == [4, 4]
    d = gym.wrappers.vector.DictInfoToList(make(2))
    _, infos = d.reset(seed=0)
    _, (_, i1) = single(1)
    assert isinstance(infos, list) and infos[1]["agent_seed"] == i1["agent_seed"]
