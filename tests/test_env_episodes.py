"""Tests of auvgp_env.envs.episodes: child seeds."""

import numpy as np

from auvgp_env.envs.episodes import child_seeds


def test_child_seeds_are_deterministic():
    a = child_seeds(np.random.default_rng(5), 3)
    b = child_seeds(np.random.default_rng(5), 3)
    assert a == b and len(set(a)) == 3 and all(isinstance(s, int) for s in a)
