"""Tests of agents.dr_agent.DeadReckoningAgent."""

import numpy as np
import pytest
from _pf_fakes import flat_terrain, transect

from agents.base import Agent, observations_from_mission
from agents.dr_agent import DeadReckoningAgent
from auvgp_env.sim.dead_reckoning import integrate_odometry


@pytest.fixture(scope="module")
def mission():
    return transect(flat_terrain(), n_steps=80, yaw_rate=0.01, seed=1)


def test_follows_the_observed_dr_pose(mission):
    agent = DeadReckoningAgent()
    assert isinstance(agent, Agent)
    agent.reset()
    outs = np.array([agent.act(o) for o in observations_from_mission(mission)])
    np.testing.assert_array_equal(outs, mission.poses_dr[:, [0, 1, 5]])
    np.testing.assert_array_equal(agent.covariance, np.zeros((6, 6)))


def test_integrates_odometry_from_a_given_pose(mission):
    start = mission.poses_gt[0] + np.array([20.0, -5.0, 0, 0, 0, 0.1])
    agent = DeadReckoningAgent()
    agent.reset(start)
    outs = np.array([agent.act(o) for o in observations_from_mission(mission)])
    ref = integrate_odometry(start, mission.odometry, mission.t)
    # Same motion model; only the measured roll/pitch (noise 5e-4 rad) replace the integrated
    # ones, which moves xy by < speed * dt * 5e-4 per step: 1 mm over 80 m is generous.
    np.testing.assert_allclose(outs[:, :2], ref[:, :2], atol=1e-3)
    np.testing.assert_allclose(outs[:, 2], ref[:, 5], atol=1e-6)
    np.testing.assert_allclose(agent.estimate[2:5], mission.depth_attitude[-1], atol=1e-12)


def test_bad_initial_pose_raises():
    with pytest.raises(ValueError, match="initial pose"):
        DeadReckoningAgent().reset([0.0, 1.0, np.nan, 0, 0, 0])
