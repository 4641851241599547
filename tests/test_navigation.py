"""Tests of auvgp_env.sim.navigation: the survey platforms' navigation and its covariance."""

import numpy as np
import pytest

from auvgp_env.sim.navigation import PLATFORMS, SurveyPlatform, fix_times, navigate, navigation_state_covariance
from auvgp_env.sim.simulate import simulate_survey
from auvgp_env.sim.sonar import SonarConfig
from auvgp_env.sim.terrain_gen import make_terrain
from auvgp_env.uncertainty.propagate import propagate_mission


@pytest.fixture(scope="module")
def surveys():
    terrain = make_terrain("default", seed=0)
    return {p: simulate_survey(terrain, seed=3, sonar=SonarConfig(n_beams=16), platform=SurveyPlatform(p))
            for p in PLATFORMS}


def _err(m):
    return np.hypot(*(m.poses_dr[:, :2] - m.poses_gt[:, :2]).T)


def test_auv_platform_is_the_papers_dead_reckoning(surveys):
    from auvgp_env.sim.dead_reckoning import integrate_odometry

    m = surveys["auv"]
    # the same call as before the platforms existed: same seed, same arithmetic, bit-identical
    np.testing.assert_array_equal(m.poses_dr, integrate_odometry(m.poses_gt[0], m.odometry, m.t))
    assert m.metadata["navigation"]["name"] == "auv"
    assert simulate_survey(make_terrain("default", seed=0), seed=3, sonar=SonarConfig(n_beams=16)).metadata[
        "navigation"]["name"] == "auv"  # the default platform


def test_registered_platforms_stay_within_metres_where_dead_reckoning_drifts(surveys):
    e = {p: _err(m) for p, m in surveys.items()}
    assert e["auv"].max() > 20.0  # 1e-3 rad/s yaw-rate noise over a 1 km² survey drifts tens of metres
    # GNSS: a Gauss-Markov error of 1 m per axis, so |e| ~ Rayleigh(1): mean 1.25 m, rarely above 4 m
    assert 0.9 < e["vessel"].mean() < 1.6 and np.quantile(e["vessel"], 0.99) < 4.0
    # USBL every 10 s: 1 m at the fixes, a fraction of a metre of drift between them
    idx = np.asarray(surveys["auv_usbl"].metadata["navigation"]["fix_indices"])
    assert e["auv_usbl"][idx].mean() < 2.0 and e["auv_usbl"].mean() < 2.0 and e["auv_usbl"].max() < 6.0
    # fixes every 120 s (a surfacing AUV's GNSS): the drift between them reaches several metres
    m = surveys["auv"]
    slow, _ = navigate(SurveyPlatform("auv_usbl", fix_interval_s=120.0), m.poses_gt, m.odometry, m.t,
                       np.random.default_rng(0), m.depth_attitude)
    # measured 99th percentiles over 3 seeds: 5.3-6.1 m every 120 s against 2.5-2.7 m every 10 s
    assert np.quantile(np.hypot(*(slow[:, :2] - m.poses_gt[:, :2]).T), 0.99) > 1.5 * np.quantile(e["auv_usbl"], 0.99)


def test_vessel_sails_at_the_surface_with_wider_lines(surveys):
    v, a = surveys["vessel"], surveys["auv"]
    assert np.allclose(v.poses_gt[:, 2], -0.5)  # its draft
    # line spacing from the water depth (~45 m) instead of the 20 m altitude: fewer, longer-range pings
    assert v.n_pings < 0.7 * a.n_pings
    assert np.nanmean(v.ranges) > 1.5 * np.nanmean(a.ranges)
    with pytest.raises(ValueError, match="surface.*leave altitude and depth unset"):
        simulate_survey(make_terrain("default", seed=0), altitude=20.0, platform=SurveyPlatform("vessel"))


def test_fix_times_cover_start_interval_and_end():
    t = np.arange(0.0, 1000.0, 1.0)
    idx = fix_times(t, 120.0)
    assert idx[0] == 0 and idx[-1] == t.size - 1
    np.testing.assert_array_equal(idx[:-1], np.arange(0, 1000, 120))


def test_usbl_covariance_is_the_fix_variance_at_fixes_and_grows_between(surveys):
    m = surveys["auv_usbl"]
    idx = np.asarray(m.metadata["navigation"]["fix_indices"])
    rec = m.metadata["navigation"]
    # Through propagate_mission's own callback: the Euler-state covariance before the SE(3) Jacobian.
    from auvgp_env.uncertainty.ekf import ekf_dr_state_covariance
    from auvgp_env.uncertainty.propagate import PropagationConfig, mission_process_noise

    Q = mission_process_noise(m, PropagationConfig())
    P = navigation_state_covariance(
        rec, m.t, lambda a, b, P0: ekf_dr_state_covariance(m.poses_dr[a:b + 1], m.odometry[a:b + 1],
                                                             m.t[a:b + 1], Q, P0), m.dr_noise)
    sx = np.sqrt(P[:, 0, 0])
    np.testing.assert_allclose(sx[idx], 1.0, rtol=1e-12)  # the fix's 1 m at every fix
    mid = (idx[:-1] + idx[1:]) // 2
    assert (sx[mid] > sx[idx[:-1]]).all()  # grows away from the fixes
    assert (np.linalg.eigvalsh(P) > -1e-9).all()  # a convex blend of covariances: PSD


def test_propagation_uses_the_platforms_covariance(surveys):
    # The beams' horizontal std: metres under GNSS or fixes, growing with the drift under dead reckoning.
    sd = {p: np.sqrt(propagate_mission(m).cov_xy[:, 0, 0]) for p, m in surveys.items()}
    assert np.median(sd["vessel"]) < 1.5 and np.median(sd["auv_usbl"]) < 3.0
    assert np.quantile(sd["auv"], 0.9) > 3.0 * np.quantile(sd["auv_usbl"], 0.9)


def test_vessel_covariance_is_constant_gnss():
    t = np.arange(5.0)
    P = navigation_state_covariance(SurveyPlatform("vessel", gnss_std=2.0).to_dict(), t, lambda a, b, P0: None,
                                    None)
    assert P.shape == (5, 6, 6) and np.all(P[:, 0, 0] == 4.0) and np.all(P[:, 1, 1] == 4.0)
    assert navigation_state_covariance(None, t, lambda a, b, P0: None, None) is None
    assert navigation_state_covariance({"name": "auv"}, t, lambda a, b, P0: None, None) is None


def test_navigate_is_deterministic_under_its_generator(surveys):
    m = surveys["vessel"]
    a, _ = navigate(SurveyPlatform("vessel"), m.poses_gt, m.odometry, m.t, np.random.default_rng(1))
    b, _ = navigate(SurveyPlatform("vessel"), m.poses_gt, m.odometry, m.t, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)  # same generator, same path: bit-identical


@pytest.mark.parametrize("bad, match", [
    ({"name": "boat"}, "unknown survey platform 'boat'; valid: auv, vessel, auv_usbl"),
    ({"name": "vessel", "gnss_std": -1.0}, "gnss_std must be finite and >= 0"),
    ({"name": "auv_usbl", "fix_interval_s": 0.0}, r"fix_interval_s must be finite and > 0 \(s\)"),
])
def test_bad_platform_settings_are_clear_errors(bad, match):
    with pytest.raises(ValueError, match=match):
        SurveyPlatform(**bad)


def test_simulate_cli_takes_a_platform_and_refuses_it_for_a_transect(tmp_path, capsys):
    from auvgp_env.cli import main
    from auvgp_env.sim.mission import Mission

    out = tmp_path / "v.npz"
    assert main(["simulate", "--platform", "vessel", "--beams", "8", "--out", str(out)]) == 0
    m = Mission.load(out)
    assert m.metadata["navigation"]["name"] == "vessel" and np.allclose(m.poses_gt[:, 2], -0.5)
    assert main(["simulate", "--platform", "vessel", "--transect", "--beams", "8", "--out", str(tmp_path / "t.npz")]) == 2
    assert "--platform vessel sets a survey's navigation" in capsys.readouterr().err


def test_the_usbl_auvs_heading_is_its_gyrocompass_not_the_drifting_gyro(surveys):
    m, a = surveys["auv_usbl"], surveys["auv"]
    from auvgp_env.sim.geometry import wrap_angle

    h_usbl = np.rad2deg(np.abs(wrap_angle(m.poses_dr[:, 5] - m.poses_gt[:, 5])))
    h_dr = np.rad2deg(np.abs(wrap_angle(a.poses_dr[:, 5] - a.poses_gt[:, 5])))
    assert np.quantile(h_usbl, 0.99) < 0.35  # N(0, 0.1°): 99 % within 2.6 σ
    assert h_dr.max() > 1.0  # the integrated gyro drifts by degrees over the survey


def test_the_usbl_auv_navigates_with_its_measured_depth_and_attitude(surveys):
    # The integrated odometry's depth drifts by metres with its pitch error; the pressure sensor does not.
    m, a = surveys["auv_usbl"], surveys["auv"]
    np.testing.assert_array_equal(m.poses_dr[:, 2:5], m.depth_attitude)  # copied through
    assert np.abs(m.poses_dr[:, 2] - m.poses_gt[:, 2]).max() < 0.3  # 0.05 m pressure noise: < 6 sigma
    # the beams' vertical georeferencing error stays at the centimetre level (the DR's reaches metres)
    ez = np.abs(m.point_cloud("dr")[:, 2] - m.point_cloud("gt")[:, 2])
    assert np.quantile(ez, 0.99) < 0.5
    with pytest.raises(ValueError, match="pass depth_attitude"):
        navigate(SurveyPlatform("auv_usbl"), a.poses_gt, a.odometry, a.t, np.random.default_rng(0))
