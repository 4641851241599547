"""Baseline policies: SB3's predict interface, batching, schedules, the greedy heuristic's geometry."""

from __future__ import annotations

import numpy as np
import pytest

from auvgp_env.envs.features import DIAG_NAMES
from auvgp_env.experiments.rl_baselines import (
    ConstantPolicy,
    GreedyGradientPolicy,
    LawnmowerPolicy,
    RandomPolicy,
)

P = 5
N_OBS = len(DIAG_NAMES) + 2 * P * P + 4


def _obs(dz: np.ndarray, log_var: float = -0.6, pos=(0.0, 0.0), yaw: float = 0.0) -> np.ndarray:
    x = np.zeros(N_OBS, dtype=np.float32)
    n = len(DIAG_NAMES)
    x[n:n + P * P] = dz.ravel()
    x[n + P * P:n + 2 * P * P] = log_var
    x[-4:] = [pos[0], pos[1], np.sin(yaw), np.cos(yaw)]
    return x


def test_constant_policy_batches_like_an_sb3_model():
    p = ConstantPolicy([0.5, -1.0])
    a, s = p.predict(np.zeros(7))
    assert a.shape == (2,) and s is None and a.dtype == np.float32
    a, _ = p.predict(np.zeros((3, 7)))
    np.testing.assert_array_equal(a, np.tile([0.5, -1.0], (3, 1)))
    a, _ = p.predict({"x": np.zeros((4, 2)), "y": np.zeros((4, 1))})  # a Dict observation batch
    assert a.shape == (4, 2)
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        ConstantPolicy([1.5])


def test_lawnmower_schedule_and_episode_start():
    p = LawnmowerPolicy(leg_steps=3, turn_steps=2)
    obs, state, acts = np.zeros((1, 4)), None, []
    for k in range(12):
        a, state = p.predict(obs, state, episode_start=np.array([k == 0]))
        acts.append(float(a[0, 0]))
    assert acts == [0, 0, 0, 1, 1, 0, 0, 0, -1, -1, 0, 0]  # legs, port turn, leg, starboard turn
    a, state = p.predict(obs, state, episode_start=np.array([True]))
    assert state.tolist() == [1] and a[0, 0] == 0.0


def test_random_policy_is_uniform_and_reproducible_per_episode():
    def episode(p: RandomPolicy) -> np.ndarray:
        return np.array([p.predict(np.zeros((1, 3)), episode_start=np.array([k == 0]))[0][0] for k in range(200)])

    p, q = RandomPolicy(2, seed=7), RandomPolicy(2, seed=7)
    e1, e2 = episode(p), episode(p)
    np.testing.assert_array_equal(e1, episode(q))  # same seed, same episode order: same actions
    assert not np.array_equal(e1, e2)  # a new episode draws new actions
    assert np.all(np.abs(e1) <= 1)
    assert abs(float(e1.mean())) < 0.15  # mean of 400 U(-1, 1): std 0.029, so 5 sigma


def test_greedy_turns_toward_the_slope_and_home_near_the_edge():
    fwd, port = np.meshgrid(np.arange(P), np.arange(P), indexing="ij")
    ramp_port = np.where(port > 2, 3.0 * (port - 2) ** 2, 0.0)  # relief only on the port side
    p = GreedyGradientPolicy()
    assert p.predict(_obs(ramp_port))[0][0] > 0.5
    assert p.predict(_obs(ramp_port[:, ::-1].copy()))[0][0] < -0.5
    # equal slopes on both sides: the side with the far larger map variance is the less informative
    both = ramp_port + ramp_port[:, ::-1]
    lv = np.full((P, P), -0.6)
    lv[:, 3:] = 3.0  # port: 1000 m² against 0.25 m²
    x = _obs(both)
    n = len(DIAG_NAMES)
    x[n + P * P:n + 2 * P * P] = lv.ravel()
    assert p.predict(x)[0][0] < -0.5
    assert abs(p.predict(_obs(both))[0][0]) < 1e-6  # symmetric relief, equal variance: straight on
    # near the east edge heading east: turn (either way) toward the centre at full rate
    a = p.predict(_obs(ramp_port, pos=(0.9, 0.0), yaw=0.0))[0][0]
    assert abs(a) == pytest.approx(1.0)
    # heading north at the east edge: the centre is to port
    assert p.predict(_obs(np.zeros((P, P)), pos=(0.9, 0.0), yaw=np.pi / 2))[0][0] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="layout"):
        p.predict(np.zeros(10))
