"""FilterTuning-v0: spaces, checkers, knob mapping and baseline, determinism, reward, fail-safety, PPO."""

import gymnasium as gym
import numpy as np
import pytest
from _env_helpers import FAST, equal, pickle_roundtrip_continues, rollout, run_checkers

from agents.particle_filter import FilterConfig
from auvgp_env.envs.assets import get_terrain_cached
from auvgp_env.envs.config import SharedConfig
from auvgp_env.envs.episodes import default_transect
from auvgp_env.envs.features import DIAG_NAMES
from auvgp_env.envs.filter_tuning import FilterTuningEnv, action_from_knobs, knobs_from_action

ID = "auvgp_env/FilterTuning-v0"


@pytest.fixture(scope="module")
def env():
    e = gym.make(ID, **FAST)
    yield e
    e.close()


def test_spaces(env):
    s = env.observation_space
    assert isinstance(s, gym.spaces.Box) and s.dtype == np.float32 and s.shape == (len(DIAG_NAMES),)
    assert np.all(np.isfinite(s.low)) and np.all(np.isfinite(s.high))
    a = env.action_space
    assert a.shape == (4,) and a.dtype == np.float32 and np.all(a.low == -1) and np.all(a.high == 1)


def test_checkers_pass_without_warnings():
    assert run_checkers(ID, **FAST) == []


def test_knob_mapping_ranges_and_inverse():
    lo, hi = knobs_from_action([-1, -1, -1, -1]), knobs_from_action([1, 1, 1, 1])
    assert lo == pytest.approx({"process_noise_scale": 0.1, "measurement_noise_inflation": 0.1,
                                "ess_threshold": 0.05, "roughening_scale": 0.0})
    assert hi == pytest.approx({"process_noise_scale": 10.0, "measurement_noise_inflation": 10.0,
                                "ess_threshold": 0.95, "roughening_scale": 0.5})
    for a in np.random.default_rng(0).uniform(-1, 1, (20, 4)):
        assert np.allclose(action_from_knobs(**knobs_from_action(a)), a, atol=1e-6)


def test_baseline_action_is_the_paper_filter():
    k = knobs_from_action(FilterTuningEnv.baseline_action())
    c = FilterConfig()
    assert k == {"process_noise_scale": c.process_noise_scale, "measurement_noise_inflation": c.measurement_noise_inflation,
                 "ess_threshold": c.ess_threshold, "roughening_scale": c.roughening_scale}


def test_knobs_reach_the_filter(env):
    env.reset(seed=0)
    a = np.array([0.5, -0.5, 0.2, 0.0], np.float32)
    *_, info = env.step(a)
    f = env.unwrapped.agent.filter
    assert f.process_noise_scale == pytest.approx(10 ** 0.5, rel=1e-6)
    assert f.measurement_noise_inflation == pytest.approx(10 ** -0.5, rel=1e-6)
    assert f.ess_threshold == pytest.approx(0.5 + 0.45 * np.float32(0.2), rel=1e-6)
    assert f.roughening_scale == pytest.approx(0.25, rel=1e-6)
    assert info["knobs"]["roughening_scale"] == pytest.approx(0.25)


def test_50_step_determinism(env):
    acts = [np.random.default_rng(1).uniform(-1, 1, 4).astype(np.float32) for _ in range(50)]
    a = rollout(env, 21, acts, 50)
    b = rollout(gym.make(ID, **FAST), 21, acts, 50)
    assert len(a) == 51
    for x, y in zip(a, b):
        assert equal(x[0], y[0]) and x[1:4] == y[1:4] and equal(x[4], y[4])


def test_reward_is_minus_the_filter_pose_error(env):
    env.reset(seed=5)
    for _ in range(10):
        obs, r, te, tr, info = env.step(FilterTuningEnv.baseline_action())
        e = env.unwrapped.agent.filter.estimate
        gt = info["pose_gt"]
        yaw_err = abs((e[5] - gt[5] + np.pi) % (2 * np.pi) - np.pi)
        assert r == pytest.approx(-(np.hypot(e[0] - gt[0], e[1] - gt[1]) + 10.0 * yaw_err), abs=1e-9)
        assert type(r) is float and te is False and type(tr) is bool


def test_baseline_localizes_on_the_oracle_map(env):
    out = rollout(env, 0, lambda o: FilterTuningEnv.baseline_action(), 500)
    assert len(out) == 201 and out[-1][3] is True
    errs = [x[4]["position_error"] for x in out[1:]]
    # From a 20 m offset with 100 particles on the true terrain: metre level by the end.
    # The first ping's progressive update already takes the 20 m start to a few metres (4.4 m
    # measured with the correlated baseline; the single update of v0's filter left > 5 m).
    assert errs[0] > 2.0 and np.mean(errs[-50:]) < 3.0


def test_bad_actions(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(np.array([np.nan, 0, 0, 0], np.float32))
    *_, info = env.step(np.array([0, 0, 2.0, -4.0], np.float32))
    assert info["n_action_clipped"] == 2 and info["knobs"]["ess_threshold"] == pytest.approx(0.95)


def test_filter_failures_never_give_nan(env):
    # A mission flown over a different seabed than the map: every ping is off by ~30 m, so the
    # updates fail (gate) and the filter re-spreads; observations and rewards must stay finite.

    m = default_transect(SharedConfig(mission_length_m=60.0), get_terrain_cached("default"), np.random.default_rng(0))
    m.beams[:, :, 2] -= 30.0
    obs, info = env.reset(seed=0, options={"mission": m})
    for _ in range(m.n_pings):
        obs, r, te, tr, info = env.step(np.array([1, 1, 1, 1], np.float32))
        assert np.all(np.isfinite(obs)) and np.isfinite(r) and env.observation_space.contains(obs)
        if tr:
            break
    assert info["filter_failures"] > 0 and env.unwrapped.agent.filter.diagnostics.n_respreads > 0


def test_pickle_round_trip():
    pickle_roundtrip_continues(FilterTuningEnv(**FAST), FilterTuningEnv.baseline_action())


def test_vector_envs():
    from gymnasium.vector import AsyncVectorEnv, SyncVectorEnv
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    fns = [lambda: gym.make("auvgp_env:" + ID, n_particles=20, **FAST) for _ in range(2)]
    act = np.tile(FilterTuningEnv.baseline_action(), (2, 1))
    for V in (SyncVectorEnv, lambda f: AsyncVectorEnv(f, context="forkserver")):
        v = V(fns)
        v.reset(seed=[0, 1])
        obs, r, *_ = v.step(act)
        assert obs.shape == (2, 19) and np.all(np.isfinite(r))
        v.close()
    for V in (DummyVecEnv, lambda f: SubprocVecEnv(f, start_method="spawn")):
        v = V(fns)
        v.reset()
        obs, r, done, infos = v.step(act)
        assert obs.shape == (2, 19) and np.all(np.isfinite(r))
        v.close()


def test_ppo_smoke(tmp_path):
    from stable_baselines3 import PPO

    e = gym.make(ID, episode_steps=50, n_particles=30, **FAST)
    model = PPO("MlpPolicy", e, n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=256)
    model.save(tmp_path / "ppo")
    loaded = PPO.load(tmp_path / "ppo", device="cpu")
    obs, _ = e.reset(seed=0)
    a, _ = loaded.predict(obs, deterministic=True)
    assert a.shape == (4,) and np.allclose(a, model.predict(obs, deterministic=True)[0])


def test_a_mission_off_the_map_stays_finite(env):
    # Every particle and beam far outside the map: the predictor answers its prior, nothing is NaN.

    m = default_transect(SharedConfig(mission_length_m=30.0), get_terrain_cached("default"), np.random.default_rng(1))
    m.poses_gt[:, :2] += 5000.0
    obs, info = env.reset(seed=0, options={"mission": m})
    for _ in range(m.n_pings):
        obs, r, te, tr, info = env.step(FilterTuningEnv.baseline_action())
        assert np.all(np.isfinite(obs)) and np.isfinite(r) and env.observation_space.contains(obs)
        if tr:
            break
    est = env.unwrapped.agent.filter.estimate
    assert est[0] > 4000.0 and est[1] > 4000.0  # the filter really ran off the 1 km map


def test_200_step_episode_of_unexplainable_pings_keeps_rewards_bounded():
    """Issue 16 defect 5: 200-step episodes reached rewards of -1.9e19 (re-spreads x3 each time,
    estimates to 1.9e153 m, then a ValueError mid-episode). Every ping 1 km off the map now: the
    filter fails, re-spreads (capped) and reports lost; each reward stays in [-reward_bound, 0]."""
    e = gym.make(ID, mission_length_m=300.0, **FAST)
    m = default_transect(SharedConfig(mission_length_m=300.0), get_terrain_cached("default"), np.random.default_rng(0))
    m.beams[:, :, 2] -= 1000.0
    obs, info = e.reset(seed=0, options={"mission": m})
    base = e.unwrapped
    bound = base.reward_bound
    x0, x1, y0, y1 = base.map_extent
    assert bound == pytest.approx(np.hypot(x1 - x0, y1 - y0) + 10.0 * np.pi)
    rewards = []
    for _ in range(200):
        obs, r, te, tr, info = e.step(FilterTuningEnv.baseline_action())
        rewards.append(r)
        assert np.all(np.isfinite(obs)) and e.observation_space.contains(obs)
        est = info["estimate"]
        # Inside the map ± the filter's margin (50 m) plus the process-noise drift of a lost cloud.
        assert x0 - 60 <= est[0] <= x1 + 60 and y0 - 60 <= est[1] <= y1 + 60
        if tr:
            break
    rewards = np.array(rewards)
    assert rewards.size == 200 and np.all(rewards >= -bound) and np.all(rewards <= 0)
    assert info["lost"] is True and info["n_lost"] == 1 and info["filter_failures"] == 200
    assert info["offmap_updates"] == 0  # the swath is on the map; the depths are wrong (gate)
    assert info["n_obs_clipped"] == 0  # a long failure streak saturates its feature, no clipping


def test_faults_option_is_injected_counted_and_stays_finite():
    """Issue 16 fault matrix, FilterTuning: outlier, NaN and inf beams, dropped pings, odometry
    spikes and repeated stamps, counted in info["faults"]; no NaN, rewards in their bound."""
    faults = {"outlier_beam_rate": 0.05, "nan_beam_rate": 0.02, "inf_beam_rate": 0.02, "drop_ping_rate": 0.1,
              "odometry_spike_rate": 0.05, "repeated_stamp_rate": 0.05}
    e = gym.make(ID, faults=faults, n_particles=40, **FAST)
    obs, info = e.reset(seed=1)
    c = info["faults"]
    assert c["outlier_beams"] > 0 and c["nan_beams"] > 0 and c["dropped_pings"] > 0 and c["repeated_stamps"] > 0
    for _ in range(60):
        obs, r, te, tr, info = e.step(FilterTuningEnv.baseline_action())
        assert np.all(np.isfinite(obs)) and -e.unwrapped.reward_bound <= r <= 0
    assert info["faults"] == c  # the episode's totals, on every step
    # Same seed, same faults: deterministic.
    obs2, info2 = e.reset(seed=1)
    assert info2["faults"] == c
    # Without faults the episode is the one of an env built without the option.
    a = rollout(gym.make(ID, n_particles=40, **FAST), 2, [FilterTuningEnv.baseline_action()] * 5, 5)
    b = rollout(gym.make(ID, n_particles=40, faults=None, **FAST), 2, [FilterTuningEnv.baseline_action()] * 5, 5)
    assert equal(a, b)


# ---------------------------------------------------------------------- issue 13: -v1, zero action = baseline
from agents.base import swath_subsample  # noqa: E402
from auvgp_env.envs.features import make_pf_agent  # noqa: E402
from auvgp_env.envs.filter_tuning import (  # noqa: E402
    FilterTuningV1Env,
    action_from_knobs_v1,
    baseline_knobs,
    knobs_from_action_v1,
)

ID_V1 = "auvgp_env/FilterTuning-v1"


def test_v1_knobs_are_centred_on_the_baseline():
    assert FilterTuningV1Env.baseline_action().tolist() == [0, 0, 0, 0]
    assert knobs_from_action_v1(np.zeros(4)) == baseline_knobs() == knobs_from_action(FilterTuningEnv.baseline_action())
    lo, hi = knobs_from_action_v1([-1, -1, -1, -1]), knobs_from_action_v1([1, 1, 1, 1])
    # Same ranges as -v0 around the paper's filter (1, 1, 0.5, 0); roughening grows with |a3|.
    assert lo == pytest.approx({"process_noise_scale": 0.1, "measurement_noise_inflation": 0.1,
                                "ess_threshold": 0.05, "roughening_scale": 0.5})
    assert hi == pytest.approx({"process_noise_scale": 10.0, "measurement_noise_inflation": 10.0,
                                "ess_threshold": 0.95, "roughening_scale": 0.5})
    # Another baseline is scaled, not replaced; the ESS threshold stays inside (0, 1).
    b = {"process_noise_scale": 2.0, "measurement_noise_inflation": 3.0, "ess_threshold": 0.9, "roughening_scale": 0.1}
    k = knobs_from_action_v1([1, -1, 1, -0.5], b)
    assert k["process_noise_scale"] == pytest.approx(20.0) and k["measurement_noise_inflation"] == pytest.approx(0.3)
    assert 0.9 < k["ess_threshold"] < 1.0 and k["roughening_scale"] == pytest.approx(0.35)
    for a in np.random.default_rng(0).uniform(-1, 1, (20, 4)):
        a[3] = abs(a[3])  # the inverse gives a3 >= 0
        assert np.allclose(action_from_knobs_v1(**knobs_from_action_v1(a)), a, atol=1e-6)


def _baseline_agent_errors(env, seed, n):
    """The baseline agent outside the env: an SVGPPFAgent from the env's settings, reset at the
    episode's initial estimate with its seed, fed the mission's pings through Agent.act."""
    obs, info = env.reset(seed=seed)
    base = env.unwrapped
    m = base.mission
    agent = make_pf_agent(base.cfg, base.predictor, m.sonar)
    pose0 = info["initial_estimate"].copy()
    pose0[2:5] = m.depth_attitude[0]
    agent.reset(pose0, seed=info["agent_seed"])
    sel = swath_subsample(m.n_beams, base.cfg.beams_per_ping)
    dt = np.diff(m.t, prepend=m.t[:1])
    errs = []
    for k in range(n):
        b = m.beams[k, sel]
        o = {"odometry": m.odometry[k], "dt": dt[k:k + 1], "beams": b, "depth_attitude": m.depth_attitude[k],
             "valid": (m.valid[k, sel] & np.all(np.isfinite(b), axis=-1)).astype(np.float64), "dr_pose": m.poses_dr[k]}
        e = agent.act(o)
        errs.append(float(np.hypot(*(e[:2] - m.poses_gt[k, :2]))))
    return errs


def test_v1_zero_action_episode_is_the_baseline_agent_episode():
    e = gym.make(ID_V1, n_particles=40, episode_steps=40, **FAST)
    out = rollout(e, 7, lambda o: np.zeros(4, np.float32), 100)
    env_errs = [x[4]["position_error"] for x in out[1:]]
    assert len(env_errs) == 40
    want = _baseline_agent_errors(gym.make(ID_V1, n_particles=40, episode_steps=40, **FAST), 7, 40)
    # Same filter, same seed, same pings: the same arithmetic, so bitwise-equal up to float64 noise.
    assert np.allclose(env_errs, want, rtol=0, atol=1e-9)
    # ... and the -v0 baseline action runs the same filter (on -v1's 40-step transect, 60 m).
    v0 = rollout(gym.make(ID, n_particles=40, episode_steps=40, mission_length_m=60.0, **FAST), 7,
                 lambda o: FilterTuningEnv.baseline_action(), 40)
    assert np.allclose([x[4]["position_error"] for x in v0[1:]], env_errs, rtol=0, atol=1e-9)


def test_v1_checkers_pass_and_knobs_reach_the_filter():
    assert run_checkers(ID_V1, **FAST) == []
    e = gym.make(ID_V1, **FAST)
    e.reset(seed=0)
    *_, info = e.step(np.array([0.5, -0.5, 0.0, -0.4], np.float32))
    f = e.unwrapped.agent.filter
    assert f.process_noise_scale == pytest.approx(10 ** 0.5, rel=1e-6)
    assert f.measurement_noise_inflation == pytest.approx(10 ** -0.5, rel=1e-6)
    assert f.ess_threshold == 0.5 and f.roughening_scale == pytest.approx(0.2, rel=1e-6)


def test_reward_scale():
    acts = [FilterTuningV1Env.baseline_action()] * 5
    a = rollout(gym.make(ID_V1, n_particles=20, **FAST), 3, acts, 5)
    b = rollout(gym.make(ID_V1, n_particles=20, reward_scale=1e-3, **FAST), 3, acts, 5)
    for x, y in zip(a[1:], b[1:]):
        assert y[1] == pytest.approx(1e-3 * x[1], rel=1e-12) and y[4]["reward_m"] == x[1]
