"""Tests of auvgp_env.envs.features: the diagnostics vector and the env's PF agent."""

import math
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

from agents.diagnostics import FilterDiagnostics
from agents.motion_model import DEFAULT_PROCESS_NOISE_STD
from agents.particle_filter import FilterConfig
from agents.pf_agent import PROGRESSIVE_ESS, PFAgentConfig
from auvgp_env.envs import assets, features
from auvgp_env.envs.config import SharedConfig
from auvgp_env.sim.sonar import SonarConfig


def test_filter_features_are_finite_and_inside_the_box_after_reset():
    cfg = SharedConfig(map_path="oracle", n_particles=10)
    t = assets.get_terrain_cached("default", 0)
    pred, _ = assets.get_predictor(cfg, t)
    agent = features.make_pf_agent(cfg, pred, SonarConfig(n_beams=32))
    agent.reset(np.array([500.0, 500, -30, 0, 0, 0]), seed=0)
    x = features.filter_features(agent, np.zeros(6), 0.0, 32)
    assert x.shape == (len(features.DIAG_NAMES),) and np.all(np.isfinite(x))
    assert np.all(x >= features.DIAG_LOW) and np.all(x <= features.DIAG_HIGH)
    assert math.isclose(x[features.DIAG_NAMES.index("log10_std_x")], math.log10(15.0), abs_tol=0.5)


def test_env_agent_is_the_pre_factory_configuration():
    # The env's agent before PFSettings existed: these exact numbers must not change.
    cfg = SharedConfig(map_path="oracle", n_particles=17, beams_per_ping=12, measurement_noise_std=0.7)
    sonar = SonarConfig(n_beams=12, mount_xyz=(0.5, 0.0, 0.2), mount_rpy=(0.0, 0.01, 0.0))
    pred, _ = assets.get_predictor(cfg, assets.get_terrain_cached("default", 0))
    agent = features.make_pf_agent(cfg, pred, sonar)
    # Issue 12 added the progressive updates of the (correlated) baseline; the rest is unchanged.
    old = PFAgentConfig.from_sonar(sonar, filter=FilterConfig(n_particles=17, progressive_ess=PROGRESSIVE_ESS),
                                   beams_per_ping=12,
                                   measurement_noise_std=0.7)
    assert agent.config == old
    assert agent.predictor is pred
    st = features.pf_settings(cfg)
    assert st.particles == 17 and st.beams_per_ping == 12 and st.initial_std == (15.0, 15.0, 0.1, 0.01, 0.01, 0.05)



def test_beam_likelihood_reaches_the_env_filter_and_is_validated():
    """Issue 16: the robust beam likelihood is a gym.make kwarg (SharedConfig.beam_likelihood)."""
    assert features.pf_settings(SharedConfig(beam_likelihood="student_t", likelihood="paper")).beam_likelihood == "student_t"
    with pytest.raises(ValueError, match="needs likelihood='paper'"):
        SharedConfig(beam_likelihood="student_t")  # the default likelihood is the correlated joint Gaussian
    assert features.pf_settings(SharedConfig()).beam_likelihood == "gaussian"  # the paper's, unchanged
    with pytest.raises(ValueError, match="beam_likelihood must be one of"):
        SharedConfig(beam_likelihood="cauchy")
    e = gym.make("auvgp_env/FilterTuning-v0", map_path="oracle", beam_likelihood="outlier_mixture",
                 likelihood="paper")
    e.reset(seed=0)
    assert e.unwrapped.agent.filter.measurement_model.beam_likelihood == "outlier_mixture"


def test_map_error_scale_reaches_the_env_filter_and_is_validated():
    """Issue 12: the PF's map error scale is a gym.make kwarg (SharedConfig.map_error_scale)."""
    base = gym.make("auvgp_env/FilterTuning-v1", n_particles=10).unwrapped
    e = gym.make("auvgp_env/FilterTuning-v1", n_particles=10, map_error_scale=3.0).unwrapped
    base.reset(seed=0)
    e.reset(seed=0)
    c0, c = base.agent.predictor.calibration, e.agent.predictor.calibration
    assert c.variance_scale == 3.0 * c0.variance_scale and c.model_error_var_m2 == 3.0 * c0.model_error_var_m2
    assert e.predictor.calibration == c0  # the env's (cached, shared) map is left as it is
    assert features.pf_settings(SharedConfig()).map_error_scale == 1.0
    with pytest.raises(ValueError, match="map_error_scale"):
        SharedConfig(map_error_scale=0.0)
    with pytest.raises(ValueError, match="oracle map"):  # the true seabed has no error to scale
        gym.make("auvgp_env/FilterTuning-v1", map_path="oracle", map_error_scale=2.0)


def test_process_noise_reaches_the_env_filter_and_is_validated():
    """The PF's process noise is a gym.make kwarg (SharedConfig.xy_process_noise / yaw_process_noise)."""
    assert features.pf_settings(SharedConfig()).process_noise() == DEFAULT_PROCESS_NOISE_STD  # the agent's default
    e = gym.make("auvgp_env/ActiveLocalization-v1", n_particles=10, yaw_process_noise=0.002,
                 xy_process_noise=0.05).unwrapped
    np.testing.assert_array_equal(e.agent.filter.motion_model.process_noise_std, [0.05, 0.05, 0, 0, 0, 0.002])
    for name in ("yaw_process_noise", "xy_process_noise"):
        with pytest.raises(ValueError, match=name):
            SharedConfig(**{name: -1e-3})


def test_filter_info_and_position_error_cap():
    assert features.position_error_cap((0.0, 300.0, 0.0, 400.0)) == pytest.approx(500.0)
    d = FilterDiagnostics(n_failed_updates=7, n_offmap_updates=3, lost=1, n_lost=2)
    agent = SimpleNamespace(filter=SimpleNamespace(diagnostics=d))
    assert features.filter_info(agent) == {"lost": True, "filter_failures": 7, "offmap_updates": 3, "n_lost": 2}
