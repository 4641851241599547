"""TerrainLocalization-v0: spaces, checkers, determinism, reward formula, agents acting, vector envs, PPO."""

import pickle

import gymnasium as gym
import numpy as np
import pytest
from _env_helpers import FAST, equal, pickle_roundtrip_continues, rollout, run_checkers

from agents.dr_agent import DeadReckoningAgent
from auvgp_env.envs.assets import get_terrain_cached
from auvgp_env.envs.config import SharedConfig
from auvgp_env.envs.episodes import default_transect
from auvgp_env.envs.terrain_localization import EstimateToAction, TerrainLocalizationEnv, observation_for_agent
from auvgp_env.sim.geometry import wrap_angle

ID = "auvgp_env/TerrainLocalization-v0"


@pytest.fixture(scope="module")
def env():
    e = gym.make(ID, **FAST)
    yield e
    e.close()


def test_spaces_are_float32_finite_one_level_dict(env):
    s = env.observation_space
    assert isinstance(s, gym.spaces.Dict)
    assert set(s.spaces) == {"odometry", "dt", "beams", "valid", "depth_attitude", "dr_pose"}
    for sub in s.spaces.values():
        assert isinstance(sub, gym.spaces.Box) and sub.dtype == np.float32
        assert np.all(np.isfinite(sub.low)) and np.all(np.isfinite(sub.high))
    assert s["beams"].shape == (96,) and s["valid"].shape == (32,)
    a = env.action_space
    assert a.dtype == np.float32 and a.shape == (3,) and np.all(a.low == -1) and np.all(a.high == 1)


def test_gymnasium_and_sb3_checkers_pass_without_warnings():
    msgs = run_checkers(ID, **FAST)
    assert msgs == []


def test_default_gym_make_uses_the_bundled_map():
    # A fresh install: no kwargs at all (bundled UI map, raster predictor).
    e = gym.make(ID)
    obs, info = e.reset(seed=0)
    assert e.observation_space.contains(obs)
    assert e.unwrapped.predictor.__class__.__name__ == "RasterPredictor"
    e.close()


def test_50_step_determinism(env):
    acts = [np.random.default_rng(0).uniform(-1, 1, 3).astype(np.float32) for _ in range(50)]
    a = rollout(env, 11, acts, 50)
    b = rollout(gym.make(ID, **FAST), 11, acts, 50)
    assert len(a) == 51
    for x, y in zip(a, b):
        assert equal(x[0], y[0]) and x[1:4] == y[1:4] and equal(x[4], y[4])
    c = rollout(env, 12, acts, 5)
    assert not equal(a[1][0], c[1][0])  # another seed, another mission


def test_reward_is_the_documented_formula_and_types(env):
    obs, info = env.reset(seed=4)
    for a in ([0.3, -0.2, 0.5], [0.0, 0.0, 0.0], [-1.0, 1.0, -1.0]):
        dr = obs["dr_pose"].astype(np.float64)
        obs, r, te, tr, info = env.step(np.array(a, np.float32))
        gt = info["pose_gt"]
        # The env maps the action from its float64 DR; the float32 observation of it rounds at ~1e-4 m.
        x = dr[0] + 50 * np.float32(a[0])
        y = dr[1] + 50 * np.float32(a[1])
        yaw = dr[5] + np.pi / 4 * np.float32(a[2])
        want = -(np.hypot(x - gt[0], y - gt[1]) + 10.0 * abs(wrap_angle(yaw - gt[5])))
        assert r == pytest.approx(want, abs=1e-3)
        assert r == pytest.approx(-(info["position_error"] + 10.0 * info["heading_error"]), abs=1e-9)
        assert type(r) is float and type(te) is bool and type(tr) is bool and te is False


def test_zero_action_reports_dead_reckoning_which_starts_20m_off(env):
    obs, info = env.reset(seed=2)
    d0 = np.hypot(*(info["initial_estimate"][:2] - info["pose_gt"][:2]))
    assert d0 == pytest.approx(20.0, abs=1e-9)
    obs, r, *_ , info = env.step(np.zeros(3, np.float32))
    assert info["position_error"] == pytest.approx(info["dr_position_error"], abs=1e-9)
    assert info["position_error"] == pytest.approx(20.0, abs=1e-6)  # ping 0: DR is the initial estimate


def test_action_mapping_round_trip(env):
    base = env.unwrapped
    dr = np.array([100.0, 200.0, -30.0, 0.0, 0.0, 3.0])
    for a in np.random.default_rng(1).uniform(-1, 1, (20, 3)):
        e = base.action_to_estimate(a, dr)
        assert np.allclose(base.estimate_to_action(e, dr), a, atol=1e-6)
    # An estimate beyond the range is clipped to the bound.
    assert base.estimate_to_action([200.0, 200.0, 3.0], dr).tolist() == [1.0, 0.0, 0.0]


def test_svgp_pf_acting_through_the_adapter_beats_dead_reckoning(env):
    pf = EstimateToAction.svgp_pf(env)
    dr = EstimateToAction(DeadReckoningAgent(), env)
    res = {}
    for name, pol in (("pf", pf), ("dr", dr)):
        obs, info = env.reset(seed=0)
        pol.reset(obs, info)
        errs = []
        while True:
            obs, r, te, tr, info = env.step(pol.act(obs))
            errs.append(info["position_error"])
            if te or tr:
                break
        res[name] = np.mean(errs[-50:])
        assert len(errs) == 200
    # Oracle map, 100 particles: the PF settles to about a metre while DR keeps its ~20 m offset.
    assert res["pf"] < 3.0 and res["dr"] > 15.0


def test_adapter_rejects_other_envs():
    with pytest.raises(ValueError, match="TerrainLocalizationEnv"):
        EstimateToAction(DeadReckoningAgent(), gym.make("auvgp_env/FilterTuning-v0", **FAST))


def test_observation_for_agent_reshapes_beams(env):
    obs, _ = env.reset(seed=0)
    o = observation_for_agent(obs)
    assert o["beams"].shape == (32, 3) and o["beams"].dtype == np.float64


def test_mission_option_object_and_path(tmp_path, env):
    cfg = SharedConfig(mission_length_m=45.0)
    m = default_transect(cfg, get_terrain_cached("default"), np.random.default_rng(0))
    p = tmp_path / "m.npz"
    m.save(p)
    for opt in (m, str(p)):
        obs, info = env.reset(seed=0, options={"mission": opt})
        assert info["n_pings"] == m.n_pings
        n = 0
        while True:
            *_, te, tr, info = env.step(np.zeros(3, np.float32))
            n += 1
            if tr:
                break
        assert n == m.n_pings - 1  # every ping but the last is scored
    with pytest.raises(ValueError, match="step"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"missoin": m})
    with pytest.raises(ValueError, match="Mission"):
        env.reset(seed=0, options={"mission": 3})


@pytest.mark.parametrize(("kw", "match"), [({"action_range_m": "far"}, "action_range_m must be a finite number > 0"),
                                         ({"action_range_rad": 4.0}, r"action_range_rad must be a finite number > 0 and <= 3.14")])
def test_env_kwargs_name_themselves(kw, match):
    """issue 16 defect 8: a bad env kwarg is a ValueError naming it and its range."""
    with pytest.raises(ValueError, match=match):
        TerrainLocalizationEnv(**kw, **FAST)


def test_bad_actions(env):
    env.reset(seed=0)
    for bad in ([np.nan, 0, 0], [0, 0, np.inf]):
        with pytest.raises(ValueError, match="NaN or inf"):
            env.step(np.array(bad, np.float32))
    *_, info = env.step(np.array([3.0, 0.0, -2.0], np.float32))
    assert info["action_clipped"] == 2 and info["n_action_clipped"] == 2
    *_, info = env.step(np.array([0.0, 5.0, 0.0], np.float32))
    assert info["n_action_clipped"] == 3


def test_out_of_box_observations_are_clipped_and_counted(env):
    m = default_transect(SharedConfig(mission_length_m=30.0), get_terrain_cached("default"), np.random.default_rng(0))
    m.odometry[1:, 0] = 25.0  # 25 m/s, beyond the ±10 m/s bound (and a DR that runs away)
    obs, info = env.reset(seed=0, options={"mission": m})
    obs, *_, info = env.step(np.zeros(3, np.float32))
    assert env.observation_space.contains(obs)
    assert obs["odometry"][0] == 10.0 and info["n_obs_clipped"] >= 1


def test_episode_steps_truncates():
    e = gym.make(ID, episode_steps=7, **FAST)
    out = rollout(e, 0, lambda o: np.zeros(3, np.float32), 100)
    assert len(out) == 8 and out[-1][3] is True and not any(x[3] for x in out[:-1])


def test_pickle_round_trip():
    e = TerrainLocalizationEnv(render_mode="rgb_array", **FAST)
    pickle_roundtrip_continues(e, np.array([0.1, -0.1, 0.0], np.float32))
    e.render()
    clone = pickle.loads(pickle.dumps(e))  # a live figure is not pickled; it is rebuilt
    assert clone.render().shape == e.render().shape


def test_vector_envs():
    from gymnasium.vector import AsyncVectorEnv, SyncVectorEnv
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    # Spawned workers start with a bare registry: the "module:" prefix imports auvgp_env there.
    fns = [lambda: gym.make("auvgp_env:" + ID, **FAST) for _ in range(2)]
    for V in (SyncVectorEnv, lambda f: AsyncVectorEnv(f, context="spawn")):
        v = V(fns)
        obs, _ = v.reset(seed=[0, 1])
        obs, r, te, tr, _ = v.step(np.zeros((2, 3), np.float32))
        assert obs["beams"].shape == (2, 96) and r.shape == (2,) and np.all(np.isfinite(r))
        v.close()
    for V in (DummyVecEnv, lambda f: SubprocVecEnv(f, start_method="forkserver")):
        v = V(fns)
        v.seed(0)
        obs = v.reset()
        obs, r, done, infos = v.step(np.zeros((2, 3), np.float32))
        assert obs["dr_pose"].shape == (2, 6) and np.all(np.isfinite(r))
        v.close()


def test_ppo_smoke(tmp_path):
    from stable_baselines3 import PPO

    e = gym.make(ID, episode_steps=50, **FAST)
    model = PPO("MultiInputPolicy", e, n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=256)
    model.save(tmp_path / "ppo")
    loaded = PPO.load(tmp_path / "ppo", device="cpu")
    obs, _ = e.reset(seed=0)
    a, _ = loaded.predict(obs, deterministic=True)
    assert a.shape == (3,) and e.action_space.contains(a.astype(np.float32))
    assert np.allclose(a, model.predict(obs, deterministic=True)[0])


def test_mission_with_too_few_beams_is_a_clear_error(env):
    m = default_transect(SharedConfig(mission_length_m=15.0, beams_per_ping=8), get_terrain_cached("default"),
                         np.random.default_rng(0))
    with pytest.raises(ValueError, match="beams_per_ping"):
        env.reset(seed=0, options={"mission": m})


def test_rewards_are_bounded_and_faults_are_counted():
    """Issue 16 defect 5 and the fault matrix, TerrainLocalization: with injected faults (outliers,
    NaN/inf beams, dropped pings, odometry gaps, out-of-order stamps) the SVGP-PF policy's rewards
    stay in [-reward_bound, 0] and the faults show in info["faults"]; observations stay finite."""
    faults = {"outlier_beam_rate": 0.05, "inf_beam_rate": 0.02, "drop_ping_rate": 0.1, "odometry_gap_rate": 0.05,
              "out_of_order_rate": 0.05}
    e = gym.make(ID, faults=faults, n_particles=40, **FAST)
    base = e.unwrapped
    x0, x1, y0, y1 = base.map_extent
    assert base.reward_bound == pytest.approx(np.hypot(x1 - x0, y1 - y0) + 10.0 * np.pi)
    obs, info = e.reset(seed=4)
    c = info["faults"]
    assert c["outlier_beams"] > 0 and c["inf_beams"] > 0 and c["dropped_pings"] > 0
    assert c["odometry_gap_rows"] > 0 and c["out_of_order_stamps"] > 0
    policy = EstimateToAction.svgp_pf(e)
    policy.reset(obs, info)
    for _ in range(60):
        obs, r, te, tr, info = e.step(policy.act(obs))
        assert all(np.all(np.isfinite(v)) for v in obs.values()) and -base.reward_bound <= r <= 0
    assert info["faults"] == c
    # A position error beyond the map diagonal is capped in the reward, not in info.
    far = base.mission.poses_gt[base._k].copy()
    far[0] += 1e9
    base._dr[base._k] = far
    *_, r, te, tr, info = e.step(np.zeros(3, np.float32))
    assert info["position_error"] > 1e8 and r >= -base.reward_bound


# ---------------------------------------------------------------------- issue 13: -v1, unclipped scoring
ID_V1 = "auvgp_env/TerrainLocalization-v1"


class _PFFromTruth:
    """The env's SVGP-PF started at the true pose instead of DR: with DR 80 m off (init_offset_m),
    its estimates (metre level on the oracle map) lie ~80 m from DR, beyond -v0's ±50 m box."""

    def __init__(self, env, pose_gt):
        self.pf = env.unwrapped.make_pf_agent()
        self.pose = np.asarray(pose_gt, dtype=np.float64)
        self.estimates = []

    def reset(self, observation, seed=None):
        self.pf.reset(self.pose, seed=seed)

    def act(self, observation):
        e = self.pf.act(observation)
        self.estimates.append((e.copy(), np.asarray(observation["dr_pose"], dtype=np.float64).copy()))
        return e


def _run_pf_from_truth(env_id, steps=60):
    e = gym.make(env_id, init_offset_m=80.0, n_particles=50, episode_steps=steps, **FAST)
    obs, info = e.reset(seed=3)
    agent = _PFFromTruth(e, info["pose_gt"])
    policy = EstimateToAction(agent, e)
    policy.reset(obs, info)
    infos = []
    while True:
        obs, r, te, tr, info = e.step(policy.act(obs))
        infos.append((r, info))
        if te or tr:
            break
    return e, agent, infos


def test_v0_counts_the_clips_of_estimates_beyond_the_box():
    """Issue 13: EstimateToAction clipped the PF's estimate before the env saw it, so
    n_action_clipped stayed 0 while a true error was scored at the box edge."""
    e, agent, infos = _run_pf_from_truth(ID)
    off = np.array([est[:2] - dr[:2] for est, dr in agent.estimates])
    outside = np.any(np.abs(off) > 50.0, axis=1)  # the ±50 m box of -v0, per axis
    assert outside.sum() >= len(infos) // 2  # not vacuous: most estimates leave the box
    assert infos[-1][1]["n_action_clipped"] >= outside.sum()  # every such estimate is a counted clip
    # and is scored at the box edge: worse than the agent's own (metre-level) error
    errs = np.array([i["position_error"] for _, i in infos])
    own = np.array([np.hypot(*(est[:2] - i["pose_gt"][:2])) for (est, _), (_, i) in zip(agent.estimates, infos)])
    assert np.all(errs[outside] > own[outside] + 1.0)


def test_v1_scores_every_estimate_unclipped():
    e, agent, infos = _run_pf_from_truth(ID_V1)
    assert infos[-1][1]["n_action_clipped"] == 0
    for (est, _), (r, info) in zip(agent.estimates, infos):
        # float32 action rounding: the offset a/(1-|a|)·50 m of ~80 m moves by < 1e-4 m
        assert np.allclose(info["estimate"][:2], est[:2], atol=1e-3)
        own = np.hypot(*(est[:2] - info["pose_gt"][:2]))
        assert info["position_error"] == pytest.approx(own, abs=1e-3)
        assert r == pytest.approx(info["reward_m"]) and r == pytest.approx(-(info["position_error"] + 10.0 * info["heading_error"]))
    # The estimates really are far from DR (~80 m), and the filter tracks the truth: metres, not 30 m.
    assert np.mean([np.hypot(*(est[:2] - dr[:2])) for est, dr in agent.estimates]) > 60.0
    assert np.mean([i["position_error"] for _, i in infos[-20:]]) < 5.0


def test_v1_action_mapping():
    e = gym.make(ID_V1, **FAST)
    base = e.unwrapped
    dr = np.array([100.0, 200.0, -30.0, 0.0, 0.0, 3.0])
    # 0 is DR; ±0.5 is the v0 range; ±0.8 four times it; the yaw offset wraps.
    assert np.allclose(base.action_to_estimate([0, 0, 0], dr), [100.0, 200.0, 3.0])
    assert np.allclose(base.action_to_estimate([0.5, -0.8, 0.0], dr), [150.0, 0.0, 3.0])
    assert np.allclose(base.action_to_estimate([0, 0, 0.5], dr)[2], wrap_angle(3.0 + np.pi / 4))
    # Every finite estimate maps into (-1, 1) and back (float32 rounding: relative 1e-6 of the offset).
    rng = np.random.default_rng(0)
    for off in rng.normal(0, 1, (50, 3)) * [[300.0, 3000.0, 1.0]]:
        est = np.array([dr[0] + off[0], dr[1] + off[1], wrap_angle(dr[5] + off[2])])
        a = base.estimate_to_action(est, dr)
        assert np.all(np.abs(a) < 1.0)
        back = base.action_to_estimate(a, dr)
        assert np.allclose(back[:2], est[:2], atol=1e-6 * (50.0 + np.abs(off[:2])) ** 2 / 50.0 + 1e-6)
        assert abs(wrap_angle(back[2] - est[2])) < 1e-5
    # ±1 exactly is finite (capped in the reward, not NaN).
    assert np.all(np.isfinite(base.action_to_estimate([1, -1, 1], dr)))
    obs, _ = e.reset(seed=0)
    *_, r, te, tr, info = e.step(np.ones(3, np.float32))
    assert -base.reward_bound <= r <= 0 and info["position_error"] > 1e8


def test_v1_zero_action_is_dead_reckoning_and_checkers_pass():
    assert run_checkers(ID_V1, **FAST) == []
    e = gym.make(ID_V1, **FAST)
    e.reset(seed=2)
    *_, info = e.step(np.zeros(3, np.float32))
    assert info["position_error"] == pytest.approx(info["dr_position_error"], abs=1e-9)


def test_reward_scale_multiplies_the_reward_and_info_keeps_metres():
    acts = [np.array([0.2, -0.1, 0.0], np.float32)] * 5
    a = rollout(gym.make(ID_V1, **FAST), 4, acts, 5)
    b = rollout(gym.make(ID_V1, reward_scale=0.01, **FAST), 4, acts, 5)
    for x, y in zip(a[1:], b[1:]):
        assert y[1] == pytest.approx(0.01 * x[1], rel=1e-12) and y[4]["reward_m"] == x[4]["reward_m"] == x[1]
        assert equal(x[0], y[0])  # only the reward changes


def _paper_filter_kwargs(monkeypatch):
    """The issue's filter: the paper's independent-beam likelihood, through SharedConfig's
    ``likelihood`` where it exists, else by wrapping ``features.pf_settings`` (the PFSettings field)."""
    import dataclasses

    from agents.pf_agent import PFSettings
    from auvgp_env.envs import features

    if "likelihood" in {f.name for f in dataclasses.fields(SharedConfig)}:
        return {"likelihood": "paper"}
    if "likelihood" in {f.name for f in dataclasses.fields(PFSettings)}:
        orig = features.pf_settings
        monkeypatch.setattr(features, "pf_settings", lambda cfg: dataclasses.replace(orig(cfg), likelihood="paper"))
    return {}


def _pf_errors(env_id, seed, **kw):
    e = gym.make(env_id, **kw)
    obs, info = e.reset(seed=seed)
    policy = EstimateToAction.svgp_pf(e) if "Terrain" in env_id else None
    if policy is not None:
        policy.reset(obs, info)
    errs = []
    while True:
        a = policy.act(obs) if policy is not None else np.zeros(4, np.float32)
        obs, r, te, tr, info = e.step(a)
        errs.append(info["position_error"])
        if te or tr:
            return np.array(errs), info


def test_issue_seed_1005_v0_counts_the_clips_and_v1_scores_what_filter_tuning_scores(monkeypatch):
    """Issue 13, bundled UI map, seed 1005: the PF's estimate leaves DR ± 50 m (its true final
    error was scored as 45 m in v0, where FilterTuning scores the same filter's 151 m)."""
    kw = _paper_filter_kwargs(monkeypatch)
    v0, info0 = _pf_errors(ID, 1005, **kw)
    v1, info1 = _pf_errors(ID_V1, 1005, **kw)
    ft, _ = _pf_errors("auvgp_env/FilterTuning-v1", 1005, **kw)
    assert info0["n_action_clipped"] > 0 and info1["n_action_clipped"] == 0
    # Same mission, filter and seed; the TerrainLocalization agent reads float32 observations
    # (measured differences < 1e-4 m), a different resampling draw would differ by metres.
    assert np.allclose(v1, ft, rtol=0, atol=1e-3)
    assert v1.max() > 60.0  # the filter's error really exceeds the box ...
    assert (v1 - v0).max() > 10.0  # ... and v0 scored it at the box edge instead
