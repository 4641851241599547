"""Tests of agents.pf_agent (SVGPPFAgent, PFSettings, make_pf_agent) and the observation stream of agents.base."""

import numpy as np
import pytest
from _pf_fakes import FakePredictor, bumpy_terrain, small_sonar, transect

from agents.base import OBSERVATION_KEYS, Agent, observations_from_mission, swath_subsample
from agents.particle_filter import FilterConfig
from agents.pf_agent import PROGRESSIVE_ESS, PFAgentConfig, PFSettings, SVGPPFAgent, make_pf_agent
from agents.resampling import resampler_names
from maps.calibration import MapCalibration
from maps.predictor import predictor_names


@pytest.fixture(scope="module")
def world():
    ter = bumpy_terrain(1)
    sonar = small_sonar(mount_xyz=(0.4, 0.0, -0.3), mount_rpy=(0.0, 0.05, 0.0))
    return ter, transect(ter, start_xy=(80.0, 120.0), heading=0.3, n_steps=120, yaw_rate=0.004, sonar=sonar, seed=5)


def test_observations_have_the_documented_keys_shapes_and_no_nan(world):
    _, m = world
    m.beams[3, :5] = np.nan
    m.valid[3, :5] = False
    obs = list(observations_from_mission(m, beams_per_ping=16))
    assert len(obs) == len(m.t)
    o = obs[3]
    assert tuple(o) == OBSERVATION_KEYS
    shapes = {k: v.shape for k, v in o.items()}
    assert shapes == {"odometry": (6,), "dt": (1,), "beams": (16, 3), "valid": (16,), "depth_attitude": (3,),
                      "dr_pose": (6,)}
    assert all(np.all(np.isfinite(v)) and v.dtype == np.float64 for v in o.values())
    assert o["valid"][0] == 0.0 and np.all(o["beams"][0] == 0.0)
    assert obs[0]["dt"][0] == 0.0 and obs[1]["dt"][0] == pytest.approx(1.0)
    np.testing.assert_array_equal(swath_subsample(64, 16), np.round(np.linspace(0, 63, 16)).astype(int))
    with pytest.raises(ValueError, match="mission lacks"):
        next(observations_from_mission(object()))


def test_agent_localizes_with_a_sensor_mount(world):
    ter, m = world
    cfg = PFAgentConfig.from_sonar(m.sonar, filter=FilterConfig(n_particles=150), measurement_noise_std=0.3,
                                   initial_std=(12, 12, 0.1, 0.01, 0.01, 0.05))
    assert cfg.mount_xyz == (0.4, 0.0, -0.3) and cfg.mount_rpy == (0.0, 0.05, 0.0)
    agent = SVGPPFAgent(FakePredictor(ter, 0.05), cfg)
    assert isinstance(agent, Agent)
    start = m.poses_gt[0].copy()
    start[:2] += [14.0, -14.0]  # ~20 m off
    agent.reset(start, seed=0)
    outs = np.array([agent.act(o) for o in observations_from_mission(m)])
    assert outs.shape == (len(m.t), 3)
    err = np.linalg.norm(outs[-1, :2] - m.poses_gt[-1, :2])
    assert err < 1.0  # converged (typical 0.2 m) from 20 m; bound as in test_particle_filter
    np.testing.assert_allclose(outs[-1], agent.estimate[[0, 1, 5]])
    assert agent.covariance.shape == (6, 6) and agent.diagnostics.n_updates == len(m.t)


def test_reset_from_an_observation_uses_the_dr_pose_and_sensors(world):
    ter, m = world
    agent = SVGPPFAgent(FakePredictor(ter), PFAgentConfig(initial_std=np.zeros(6)))
    o0 = next(observations_from_mission(m))
    agent.reset(o0, seed=1)
    want = o0["dr_pose"].copy()
    want[2:5] = o0["depth_attitude"]
    np.testing.assert_allclose(agent.estimate, want, atol=1e-12)


@pytest.mark.portability
def test_same_seed_same_estimates(world):
    ter, m = world
    outs = []
    for seed in (3, 3):
        agent = SVGPPFAgent(FakePredictor(ter), PFAgentConfig())
        agent.reset(m.poses_gt[0], seed=seed)
        outs.append([agent.act(o) for o in list(observations_from_mission(m))[:30]])
    np.testing.assert_array_equal(outs[0], outs[1])


def test_misuse_raises(world):
    ter, m = world
    agent = SVGPPFAgent(FakePredictor(ter))
    with pytest.raises(ValueError, match="reset"):
        agent.act(next(observations_from_mission(m)))
    with pytest.raises(ValueError, match="initial"):
        agent.reset(None)


def test_make_pf_agent_builds_the_documented_config_from_settings(world):
    ter, m = world
    st = PFSettings(particles=25, measurement_noise_std=0.8, beams_per_ping=9, xy_noise=0.2, yaw_noise=0.02,
                    init_std=7.0, init_yaw_std_deg=4.0, resampler="systematic", depth_bias_std=1.5)
    pred = FakePredictor(ter, 0.05)
    agent = make_pf_agent(pred, st, m.sonar)
    # The construction Table II used before the factory existed, field by field.
    expected = PFAgentConfig.from_sonar(
        m.sonar, filter=FilterConfig(n_particles=25, resampler="systematic", progressive_ess=PROGRESSIVE_ESS),
        measurement_noise_std=0.8,
        beams_per_ping=9, process_noise_std=(0.2, 0.2, 0.0, 0.0, 0.0, 0.02),
        initial_std=(7.0, 7.0, 0.1, 0.01, 0.01, float(np.radians(4.0))), depth_bias_std=1.5,
    )
    assert agent.config == expected and agent.predictor is pred
    assert agent.config.mount_xyz == (0.4, 0.0, -0.3)


def test_map_error_scale_reaches_the_filter_through_a_scaled_copy_of_the_map(world):
    ter, m = world
    raster = FakeRaster(ter)
    agent = make_pf_agent(raster, PFSettings(particles=10, map_error_scale=3.0), m.sonar)
    assert agent.predictor is not raster and agent.filter.measurement_model.predictor is agent.predictor
    cal = agent.predictor.calibration
    assert (cal.variance_scale, cal.model_error_var_m2) == (6.0, pytest.approx(0.3, rel=1e-15))  # (3 · 2, 3 · 0.1)
    assert raster.calibration == MapCalibration(2.0, 0.1)
    assert make_pf_agent(raster, PFSettings(particles=10), m.sonar).predictor is raster  # 1: the map as it is
    with pytest.raises(ValueError, match="map calibration"):  # a predictor without one cannot be scaled
        make_pf_agent(FakePredictor(ter), PFSettings(particles=10, map_error_scale=2.0), m.sonar)


class FakeRaster(FakePredictor):
    """A FakePredictor that carries a map calibration, as the SVGP raster and compiled predictors do."""

    def __init__(self, terrain) -> None:
        super().__init__(terrain)
        self.calibration = MapCalibration(2.0, 0.1)


def test_pf_settings_defaults_are_the_agent_defaults_and_initial_std_overrides():
    d = PFSettings()
    assert d.process_noise() == PFAgentConfig().process_noise_std
    assert d.initial_cloud_std()[:5] == PFAgentConfig().initial_std[:5]
    assert d.initial_cloud_std()[5] == pytest.approx(np.radians(3.0))
    st = PFSettings(initial_std=PFAgentConfig.initial_std)
    assert st.initial_cloud_std() == PFAgentConfig().initial_std


@pytest.mark.parametrize("kw, word", [
    ({"particles": 0}, "particles"), ({"predictor": "gpu"}, "predictor"), ({"resampler": "best"}, "resampler"),
    ({"measurement_noise_std": 0.0}, "measurement_noise_std"), ({"beams_per_ping": 0}, "beams_per_ping"),
    ({"depth_bias_std": -1.0}, "depth_bias_std"), ({"initial_std": (1.0, 2.0)}, "initial_std"),
    ({"map_error_scale": 0.0}, "map_error_scale"), ({"map_error_scale": float("nan")}, "map_error_scale"),
])
def test_pf_settings_validate_names_the_bad_field(kw, word):
    with pytest.raises(ValueError, match=word):
        PFSettings(**kw).validate()
    with pytest.raises(ValueError, match=word):
        make_pf_agent(FakePredictor(bumpy_terrain(1)), PFSettings(**kw), small_sonar())


def test_pf_settings_accept_every_registered_resampler_and_predictor():
    for name in resampler_names():
        PFSettings(resampler=name).validate()
    for name in predictor_names():
        PFSettings(predictor=name).validate()
