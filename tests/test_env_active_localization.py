"""ActiveLocalization-v0: spaces, checkers, dynamics, termination vs truncation, reward, determinism, PPO."""

import math

import gymnasium as gym
import numpy as np
import pytest
from _env_helpers import FAST, equal, pickle_roundtrip_continues, rollout, run_checkers

from auvgp_env.envs.active_localization import ActiveLocalizationEnv
from auvgp_env.envs.config import ORACLE_VARIANCE

ID = "auvgp_env/ActiveLocalization-v0"
STRAIGHT = ActiveLocalizationEnv.straight_action()


@pytest.fixture(scope="module")
def env():
    e = gym.make(ID, **FAST)
    yield e
    e.close()


def test_spaces(env):
    s = env.observation_space
    assert s.dtype == np.float32 and s.shape == (19 + 2 * 25 + 4,)
    assert np.all(np.isfinite(s.low)) and np.all(np.isfinite(s.high))
    assert env.action_space.shape == (1,) and env.action_space.dtype == np.float32
    e2 = gym.make(ID, control_speed=True, patch_size=3, **FAST)
    assert e2.action_space.shape == (2,) and e2.observation_space.shape == (19 + 18 + 4,)


def test_checkers_pass_without_warnings():
    assert run_checkers(ID, **FAST) == []


def test_bad_arguments():
    for kw in ({"patch_size": 0}, {"max_turn_rate_deg": -1.0}, {"control_cost": float("nan")}):
        with pytest.raises(ValueError):
            ActiveLocalizationEnv(**kw, **FAST)


@pytest.mark.parametrize(("kw", "match"), [
    ({"control_cost": "high"}, "control_cost must be a finite number >= 0, got 'high'"),
    ({"patch_spacing_m": 1j}, "patch_spacing_m must be a finite number > 0"),
    ({"max_turn_rate_deg": None}, "max_turn_rate_deg must be a finite number > 0, got None"),
    ({"patch_size": 2.5}, "patch_size must be a whole number"),
    ({"control_speed": "yes"}, "control_speed must be True or False"),
])
def test_env_kwargs_name_themselves(kw, match):
    """issue 16 defect 8: every bad env kwarg is a ValueError naming it and its range (no TypeError from float())."""
    with pytest.raises(ValueError, match=match):
        ActiveLocalizationEnv(**kw, **FAST)


def test_straight_policy_flies_straight_at_altitude(env):
    obs, info = env.reset(seed=3)
    p0 = info["pose_gt"]
    for _ in range(20):
        obs, r, te, tr, info = env.step(STRAIGHT)
    p = info["pose_gt"]
    # 20 pings at 1.5 m/s, zero turn rate: 30 m along the initial heading, heading unchanged.
    assert p[5] == pytest.approx(p0[5], abs=1e-12)
    assert np.hypot(p[0] - p0[0], p[1] - p0[1]) == pytest.approx(30.0, abs=1e-9)
    h = env.unwrapped.terrain.height(np.array([p[0]]), np.array([p[1]]))[0]
    assert p[2] == pytest.approx(min(h + 20.0, -2.0), abs=1e-9)


def test_turn_rate_action(env):
    env.reset(seed=3)
    y0 = env.unwrapped._pose[5]
    *_, info = env.step(np.array([0.5], np.float32))
    assert math.remainder(info["pose_gt"][5] - y0, 2 * math.pi) == pytest.approx(math.radians(3.0), abs=1e-9)


def test_reward_formula_with_control_cost():
    e = gym.make(ID, control_cost=2.0, **FAST)
    e.reset(seed=1)
    for a in (0.5, -1.0, 0.0):
        obs, r, te, tr, info = e.step(np.array([a], np.float32))
        want = -(info["position_error"] + 10.0 * info["heading_error"]) - 2.0 * a * a
        assert r == pytest.approx(want, abs=1e-9) and type(r) is float
        est = e.unwrapped.agent.filter.estimate
        assert info["position_error"] == pytest.approx(np.hypot(*(est[:2] - info["pose_gt"][:2])), abs=1e-9)


def test_leaving_the_map_terminates_with_the_penalty():
    e = gym.make(ID, episode_steps=1000, max_episode_steps=1000, n_particles=20, **FAST)
    out = rollout(e, 0, lambda o: STRAIGHT, 1000)
    last = out[-1]
    assert last[2] is True and last[3] is False and last[4]["off_map"] is True
    k = last[4]["step"]
    assert k < 1000  # a straight line leaves a 1 km square within ~1000 m / 1.5 m/s
    base = -(last[4]["position_error"] + 10.0 * last[4]["heading_error"])
    assert last[1] == pytest.approx(base - 20.0 * (1000 - k), abs=1e-6)
    assert not any(x[2] or x[3] for x in out[1:-1])
    with pytest.raises(ValueError, match="over"):
        e.unwrapped.step(STRAIGHT)


def test_time_budget_truncates():
    e = gym.make(ID, episode_steps=15, **FAST)
    out = rollout(e, 0, lambda o: STRAIGHT, 100)
    assert len(out) == 16 and out[-1][3] is True and out[-1][2] is False


def test_50_step_determinism(env):
    acts = [np.random.default_rng(2).uniform(-1, 1, 1).astype(np.float32) for _ in range(50)]
    a = rollout(env, 7, acts, 50)
    b = rollout(gym.make(ID, **FAST), 7, acts, 50)
    assert len(a) == 51
    for x, y in zip(a, b):
        assert equal(x[0], y[0]) and x[1:4] == y[1:4] and equal(x[4], y[4])


def test_filter_localizes_while_flying(env):
    out = rollout(env, 0, lambda o: STRAIGHT, 200)
    errs = [x[4]["position_error"] for x in out[1:]]
    dr = [x[4]["dr_position_error"] for x in out[1:]]
    assert np.mean(errs[-30:]) < 3.0 and np.mean(dr[-30:]) > 15.0


def test_bad_actions(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(np.array([np.inf], np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2, np.float32))
    *_, info = env.step(np.array([7.0], np.float32))
    assert info["n_action_clipped"] == 1


def test_observations_stay_finite_and_in_the_box_under_random_steering(env):
    rng = np.random.default_rng(0)
    env.reset(seed=9)
    for _ in range(100):
        obs, r, te, tr, info = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
        assert env.observation_space.contains(obs) and np.isfinite(r)
        if te or tr:
            break


def test_pickle_round_trip():
    pickle_roundtrip_continues(ActiveLocalizationEnv(**FAST), np.array([0.2], np.float32))


def test_vector_envs():
    from gymnasium.vector import SyncVectorEnv
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    fns = [lambda: gym.make("auvgp_env:" + ID, n_particles=20, **FAST) for _ in range(2)]
    v = SyncVectorEnv(fns)
    v.reset(seed=[0, 1])
    obs, r, *_ = v.step(np.zeros((2, 1), np.float32))
    assert obs.shape == (2, 73) and np.all(np.isfinite(r))
    v.close()
    for V in (DummyVecEnv, lambda f: SubprocVecEnv(f, start_method="spawn")):
        v = V(fns)
        v.reset()
        obs, r, done, infos = v.step(np.zeros((2, 1), np.float32))
        assert obs.shape == (2, 73) and np.all(np.isfinite(r))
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
    assert a.shape == (1,) and np.allclose(a, model.predict(obs, deterministic=True)[0])


class _DeeperMap:
    """The env's map answering 1 km too deep: no particle can explain any ping (a wrong map)."""

    def __init__(self, predictor):
        self.inner = predictor
        self.extent = predictor.extent

    def predict(self, xy, include_noise=False):
        mu, var = self.inner.predict(xy, include_noise)
        return mu - 1000.0, var

    def __getattr__(self, name):
        # Everything else (the correlated likelihood's predict_covariance, ...) is the inner map's:
        # a constant depth offset leaves the map's error covariance unchanged.
        if name == "inner":  # not set yet (copy/pickle): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)


def test_v1_charges_the_error_it_leaves_with():
    """-v1: leaving costs every step left its own cost plus 20 m, so a lost filter cannot escape its
    error by leaving; "penalty" gives -v0's charge back; a bad choice is a clear error."""
    kw = dict(episode_steps=1000, n_particles=20, **FAST)
    e = gym.make("auvgp_env/ActiveLocalization-v1", **kw)
    assert e.unwrapped.off_map_charge == "error"
    x0, x1, y0, y1 = e.unwrapped.map_extent
    step = math.hypot(x1 - x0, y1 - y0) + 10.0 * math.pi
    assert e.unwrapped.reward_bound == pytest.approx(step + (step + 20.0) * 1000)
    last = rollout(e, 0, lambda o: STRAIGHT, 1000)[-1]
    assert last[2] is True and last[4]["off_map"] is True
    k = last[4]["step"]
    base = -(last[4]["position_error"] + 10.0 * last[4]["heading_error"])
    assert last[1] == pytest.approx(base - (20.0 - base) * (1000 - k), abs=1e-6)
    assert last[1] <= base * (1001 - k)  # at least as bad as staying at that error to the end
    old = gym.make("auvgp_env/ActiveLocalization-v1", off_map_charge="penalty", **kw)
    last = rollout(old, 0, lambda o: STRAIGHT, 1000)[-1]
    base = -(last[4]["position_error"] + 10.0 * last[4]["heading_error"])
    assert last[1] == pytest.approx(base - 20.0 * (1000 - last[4]["step"]), abs=1e-6)
    with pytest.raises(ValueError, match="off_map_charge"):
        gym.make(ID, off_map_charge="free", **FAST)


def test_200_steps_with_a_map_that_explains_nothing_stay_bounded():
    """Issue 16 defect 5: a filter that cannot explain its pings re-spread x3 each time (rewards to
    -1.9e19, then a ValueError mid-episode). Now: capped re-spreads, lost, DR fallback; every
    reward in [-reward_bound, 0] and a full 200-step episode without an exception."""
    e = gym.make(ID, **FAST)
    base = e.unwrapped
    obs, info = e.reset(seed=2)
    mm = base.agent.filter.measurement_model
    mm.predictor = _DeeperMap(mm.predictor)
    x0, x1, y0, y1 = base.map_extent
    assert base.reward_bound == pytest.approx(math.hypot(x1 - x0, y1 - y0) + 10.0 * math.pi + 20.0 * 200)
    n = 0
    for _ in range(200):
        # Turn steadily so the vehicle stays on the map for the whole budget.
        obs, r, te, tr, info = e.step(np.array([0.5], np.float32))
        n += 1
        assert np.all(np.isfinite(obs)) and -base.reward_bound <= r <= 0
        if te or tr:
            break
    assert n == 200 and tr and not te
    assert info["lost"] is True and info["filter_failures"] == 200 and info["n_lost"] == 1


def test_faults_option_injects_into_every_ping_and_step():
    """Issue 16 fault matrix, ActiveLocalization: per-ping beam faults and per-step odometry faults,
    counted in info["faults"]; a map of another area is refused with a clear error."""
    faults = {"outlier_beam_rate": 0.05, "nan_beam_rate": 0.02, "inf_beam_rate": 0.02, "drop_ping_rate": 0.1,
              "odometry_gap_rate": 0.1, "odometry_spike_rate": 0.1}
    e = gym.make(ID, faults=faults, n_particles=40, **FAST)
    obs, info = e.reset(seed=0)
    assert sum(info["faults"].values()) == 0
    for _ in range(40):
        obs, r, te, tr, info = e.step(np.array([0.2], np.float32))
        assert np.all(np.isfinite(obs)) and -e.unwrapped.reward_bound <= r <= 0
        if te or tr:
            break
    c = info["faults"]
    assert c["outlier_beams"] > 0 and c["nan_beams"] > 0 and c["inf_beams"] > 0 and c["dropped_pings"] > 0
    assert c["odometry_gap_rows"] > 0 and c["odometry_spikes"] > 0
    with pytest.raises(ValueError, match="map_offset_m"):
        ActiveLocalizationEnv(faults={"map_offset_m": (100.0, 0.0)}, **FAST)
    # Same seed, same faults and the same episode.
    a = rollout(gym.make(ID, faults=faults, n_particles=40, **FAST), 3, [np.array([0.1], np.float32)] * 5, 5)
    b = rollout(gym.make(ID, faults=faults, n_particles=40, **FAST), 3, [np.array([0.1], np.float32)] * 5, 5)
    assert equal(a, b)


def test_reward_scale_and_reward_m():
    """Issue 13: reward_scale multiplies the reward (metres by default); info["reward_m"] keeps metres."""
    a = rollout(gym.make(ID, n_particles=20, **FAST), 1, [STRAIGHT] * 5, 5)
    b = rollout(gym.make("auvgp_env/ActiveLocalization-v1", n_particles=20, reward_scale=0.1, **FAST), 1, [STRAIGHT] * 5, 5)
    for x, y in zip(a[1:], b[1:]):  # -v1 differs from -v0 only in the step knob: the same episode
        assert x[1] == x[4]["reward_m"] and y[1] == pytest.approx(0.1 * x[1], rel=1e-12)
        assert equal(x[0], y[0])


PATCHES = {"count": 3, "radius_m": 60.0, "start_gap_m": (40.0, 120.0)}


def test_surveyed_patches_map_and_starts():
    """``surveyed_patches``: the map is the truth over fixed discs only, and every start lies
    ``start_gap_m`` outside the nearest disc (20 resets), the same discs in every episode."""
    env = gym.make("auvgp_env/ActiveLocalization-v1", **FAST, surveyed_patches=PATCHES)
    u = env.unwrapped
    d = u._discs
    assert d.shape == (3, 3) and (d[:, 2] == 60.0).all()
    x0, x1, y0, y1 = u.map_extent
    assert ((d[:, 0] >= x0 + 60) & (d[:, 0] <= x1 - 60) & (d[:, 1] >= y0 + 60) & (d[:, 1] <= y1 - 60)).all()
    for s in range(20):
        _, info = env.reset(seed=s)
        xy = info["pose_gt"][:2]
        gap = (np.hypot(xy[0] - d[:, 0], xy[1] - d[:, 1]) - d[:, 2]).min()
        assert 40.0 <= gap <= 120.0
    mean, var = u.predictor.predict(d[:, :2])
    assert (var == ORACLE_VARIANCE).all()  # the oracle map's variance over the discs
    far = np.array([[xy[0], xy[1]]])  # the last start: outside every disc, the prior
    assert u.predictor.predict(far)[0][0] == u.predictor.prior_mean
    again = gym.make("auvgp_env/ActiveLocalization-v1", **FAST, surveyed_patches=PATCHES)
    np.testing.assert_array_equal(again.unwrapped._discs, d)  # fixed per seabed
    assert again.unwrapped.predictor is u.predictor  # one map object per seabed and disc set
    o1, _ = env.reset(seed=5)
    o2, _ = again.reset(seed=5)
    np.testing.assert_array_equal(o1, o2)
    other = gym.make("auvgp_env/ActiveLocalization-v1", **FAST, surveyed_patches={**PATCHES, "seed": 9})
    assert not np.array_equal(other.unwrapped._discs, d)


@pytest.mark.parametrize("patches, match", [
    ({"count": 0}, "count"), ({"radius_m": -1.0}, "radius_m"), ({"start_gap_m": (50.0, 10.0)}, "start_gap_m"),
    ({"radius": 5.0}, "unknown keys"), ("four", "dict"), ({"radius_m": 600.0}, "does not fit"),
    ({"start_gap_m": (2000.0, 3000.0)}, "no start"),  # no point of a 1 km map is 2 km from a disc
])
def test_surveyed_patches_bad_values(patches, match):
    with pytest.raises(ValueError, match=match):
        gym.make("auvgp_env/ActiveLocalization-v1", **FAST, surveyed_patches=patches).reset(seed=0)


def test_surveyed_patches_need_the_oracle_map():
    with pytest.raises(ValueError, match="map_path='oracle'"):
        gym.make("auvgp_env/ActiveLocalization-v1", surveyed_patches=PATCHES)
