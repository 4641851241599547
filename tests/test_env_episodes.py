"""Tests of auvgp_env.envs.episodes: child seeds, the initial estimate."""

import numpy as np
import pytest

from agents.localize import initial_pose_offset
from auvgp_env.envs.config import SharedConfig
from auvgp_env.envs.episodes import child_seeds, initial_estimate


def test_child_seeds_are_deterministic():
    a = child_seeds(np.random.default_rng(5), 3)
    b = child_seeds(np.random.default_rng(5), 3)
    assert a == b and len(set(a)) == 3 and all(isinstance(s, int) for s in a)


def test_initial_estimate_adds_a_heading_error_only_when_asked():
    gt = np.array([100.0, 200.0, -20.0, 0.0, 0.0, 0.3])
    plain = initial_estimate(gt, SharedConfig(map_path="oracle"), np.random.default_rng(5))
    # the option off: the same single uniform draw as before it existed (same call, bit-identical)
    np.testing.assert_array_equal(plain, initial_pose_offset(gt, 20.0, np.random.default_rng(5)))
    cfg = SharedConfig(map_path="oracle", init_heading_std_deg=4.0)
    draws = np.array([initial_estimate(gt, cfg, np.random.default_rng(s)) for s in range(2000)])
    np.testing.assert_allclose(np.hypot(*(draws[:, :2] - gt[:2]).T), 20.0, rtol=1e-12)
    err = np.rad2deg(draws[:, 5] - gt[5])
    # N(0, 4°): the sample std of 2000 draws within ±8 % (about 2.5 standard errors), mean within 0.25°
    assert abs(err.std() - 4.0) < 0.32 and abs(err.mean()) < 0.25
    with pytest.raises(ValueError, match=r"init_heading_std_deg must be a finite number >= 0 and <= 180"):
        SharedConfig(map_path="oracle", init_heading_std_deg=-1.0)
