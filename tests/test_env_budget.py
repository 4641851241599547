"""auvgp_env.envs.budget: one episode-length knob for the -v1 ids (issue 13)."""

import math

import gymnasium as gym
import numpy as np
import pytest
from _env_helpers import FAST, IDS, IDS_V1

from auvgp_env.envs.budget import EpisodeBudget, time_limit_steps
from auvgp_env.envs.filter_tuning import FilterTuningEnv

CHEAP = {"n_particles": 5, "beams_per_ping": 8, **FAST}


def _steps(env, action):
    env.reset(seed=0)
    n = 0
    while True:
        *_, te, tr, info = env.step(action)
        n += 1
        if te or tr:
            assert tr and not te  # the budget truncates; these policies never leave the map
            return n


def _action(env_id):
    # ActiveLocalization: a full turn circles (radius ~14 m) and stays on the map; the replays: zeros.
    return np.ones(1, np.float32) if "Active" in env_id else np.zeros(4 if "Filter" in env_id else 3, np.float32)


@pytest.mark.parametrize("env_id", IDS_V1)
@pytest.mark.parametrize("knob", ["max_episode_steps", "episode_steps"])
def test_either_knob_gives_400_steps(env_id, knob):
    e = gym.make(env_id, **{knob: 400}, **CHEAP)
    assert _steps(e, _action(env_id)) == 400
    assert e.unwrapped.cfg.episode_steps == 400


@pytest.mark.parametrize("env_id", IDS_V1)
def test_default_is_200_steps_for_every_id(env_id):
    # -v0's FilterTuning gave 201 where TerrainLocalization gave 200 with a raised limit.
    assert _steps(gym.make(env_id, **CHEAP), _action(env_id)) == 200


def test_the_default_transect_follows_the_budget_and_an_explicit_one_is_kept():
    e = gym.make("auvgp_env/TerrainLocalization-v1", max_episode_steps=50, **CHEAP)
    assert e.unwrapped.cfg.mission_length_m == pytest.approx(50 * 1.5 * 1.0)  # 50 steps at 1.5 m/s, 1 Hz pings
    _, info = e.reset(seed=0)
    assert info["n_pings"] == 51
    e = gym.make("auvgp_env/FilterTuning-v1", episode_steps=50, mission_length_m=30.0, **CHEAP)
    assert e.unwrapped.cfg.mission_length_m == 30.0
    assert _steps(e, _action("Filter")) == 21  # the mission's 21 pings end it first


def test_disagreeing_knobs_are_a_clear_error():
    with pytest.raises(ValueError, match="episode_steps=300 and max_episode_steps=400 disagree"):
        gym.make("auvgp_env/FilterTuning-v1", episode_steps=300, max_episode_steps=400, **CHEAP)
    e = gym.make("auvgp_env/FilterTuning-v1", episode_steps=30, max_episode_steps=30, **CHEAP)
    assert _steps(e, _action("Filter")) == 30


def test_active_localization_reward_bound_follows_the_budget():
    a = gym.make("auvgp_env/ActiveLocalization-v1", **CHEAP).unwrapped
    b = gym.make("auvgp_env/ActiveLocalization-v1", max_episode_steps=400, **CHEAP).unwrapped
    # The off-map charge is the only budget-dependent term of the bound: -v1 charges each step
    # left the worst step cost S plus 20 m, the "penalty" charge 20 m alone.
    S = a._pos_cap + 10.0 * math.pi
    assert b.reward_bound - a.reward_bound == pytest.approx((S + 20.0) * 200)
    a = gym.make("auvgp_env/ActiveLocalization-v1", off_map_charge="penalty", **CHEAP).unwrapped
    b = gym.make("auvgp_env/ActiveLocalization-v1", off_map_charge="penalty", max_episode_steps=400, **CHEAP).unwrapped
    assert b.reward_bound - a.reward_bound == pytest.approx(20.0 * 200)


def test_v0_keeps_its_two_knobs():
    # -v0's contract is unchanged: the registered TimeLimit (200) still caps episode_steps.
    e = gym.make(IDS[1], episode_steps=300, **CHEAP)
    assert time_limit_steps(e) == 200 and _steps(e, FilterTuningEnv.baseline_action()) == 200
    with pytest.raises(ValueError, match="-v0"):
        e.unwrapped.set_episode_steps(400)


def test_wrapper_without_a_time_limit_changes_nothing():
    env = gym.make(IDS_V1[1], max_episode_steps=-1, **CHEAP)  # -1: gym.make adds no TimeLimit
    assert time_limit_steps(env) is None and env.unwrapped.cfg.episode_steps == 200
    assert isinstance(env, EpisodeBudget)


def test_a_made_envs_spec_remakes_the_same_budget():
    e = gym.make(IDS_V1[1], max_episode_steps=40, **CHEAP)
    again = gym.make(e.spec)  # the spec carries max_episode_steps and the EpisodeBudget wrapper
    assert again.spec.max_episode_steps == 40 and again.unwrapped.cfg.episode_steps == 40
    assert _steps(again, _action("Filter")) == 40
