"""Tests of agents.localize: run_localization scoring, result files, and the ``auvgp localize`` CLI."""

import argparse
import dataclasses
import json

import numpy as np
import pytest
from _pf_fakes import FakePredictor, bumpy_terrain, quick_svgp_map, transect

from agents.dr_agent import DeadReckoningAgent
from agents.localize import (
    CHI2_2DOF_95,
    add_cli_arguments,
    consistency,
    initial_pose_from_prior,
    initial_pose_offset,
    run_localization,
    settings_from_args,
)
from agents.particle_filter import FilterConfig, check_filter_memory, filter_nbytes
from agents.pf_agent import PROGRESSIVE_ESS, PFAgentConfig, SVGPPFAgent, make_pf_agent
from agents.resampling import resampler_names
from auvgp_env.cli import main
from auvgp_env.limits import ResourceLimitError
from auvgp_env.sim.simulate import simulate_transect
from auvgp_env.sim.sonar import SonarConfig


@pytest.fixture(scope="module")
def world():
    ter = bumpy_terrain(2, size_m=300.0)
    return ter, transect(ter, start_xy=(70.0, 80.0), heading=0.6, n_steps=130, seed=4)


def test_pf_run_is_scored_against_ground_truth(world):
    ter, m = world
    agent = SVGPPFAgent(FakePredictor(ter, 0.05), PFAgentConfig(filter=FilterConfig(n_particles=150),
                                                                measurement_noise_std=0.3))
    res = run_localization(m, agent, init_offset=20.0, seed=3)
    assert np.linalg.norm(res.initial_pose[:2] - m.poses_gt[0, :2]) == pytest.approx(20.0, rel=1e-12)
    pe = np.linalg.norm(res.estimates[:, :3] - m.poses_gt[:, :3], axis=1)
    np.testing.assert_allclose(res.position_error, pe, rtol=1e-12)
    assert res.rmse_xyz == pytest.approx(np.sqrt(np.mean(pe ** 2)), rel=1e-12)
    assert np.all(np.abs(res.heading_error) <= np.pi)
    assert res.position_error[-1] < 1.0  # converged from the 20 m start (typically to ~0.2 m)
    np.testing.assert_allclose(res.dr_position_error, np.linalg.norm(m.poses_dr[:, :3] - m.poses_gt[:, :3], axis=1))
    np.testing.assert_array_equal(res.final_covariance, res.covariances[-1])
    assert res.diagnostics["n_updates"] == len(m.t)


def test_dr_agent_from_truth_reproduces_the_mission_dr(world):
    _, m = world
    res = run_localization(m, DeadReckoningAgent(), initial_pose=m.poses_gt[0])
    # The mission DR integrates the same measured odometry from the same start; only the
    # measured roll/pitch differ (5e-4 rad noise), which moves xy by well under 1 cm.
    # (3-D errors differ by the depth-sensor noise the agent takes; compare horizontally.)
    xy = np.linalg.norm(res.estimates[:, :2] - m.poses_gt[:, :2], axis=1)
    dr_xy = np.linalg.norm(m.poses_dr[:, :2] - m.poses_gt[:, :2], axis=1)
    np.testing.assert_allclose(xy, dr_xy, atol=0.01)
    assert res.rmse_heading == pytest.approx(res.dr_rmse_heading, abs=1e-6)


def test_initial_offset_direction_is_seeded(world):
    _, m = world
    a = initial_pose_offset(m.poses_gt[0], 20.0, np.random.default_rng(1))
    b = initial_pose_offset(m.poses_gt[0], 20.0, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a[2:], m.poses_gt[0, 2:])


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_result_files(world, tmp_path, suffix):
    _, m = world
    res = run_localization(m, DeadReckoningAgent(), init_offset=5.0)
    out, js = res.save(tmp_path / f"run{suffix}")
    summary = json.loads(js.read_text())
    assert summary["rmse_xyz_m"] == pytest.approx(res.rmse_xyz)
    if suffix == ".npz":
        with np.load(out) as z:
            np.testing.assert_array_equal(z["estimates"], res.estimates)
    else:
        data = np.loadtxt(out, delimiter=",", skiprows=1)
        np.testing.assert_allclose(data[:, 13], res.position_error, rtol=1e-12)
    with pytest.raises(ValueError, match="npz"):
        res.save(tmp_path / "run.txt")


def test_cli_localize_end_to_end(tmp_path, capsys):
    ter = bumpy_terrain(3, size_m=240.0)
    mission = simulate_transect(ter, (60.0, 120.0), 0.0, 90.0, seed=0)
    mission.save(tmp_path / "m.npz")
    quick_svgp_map(ter, n_points=800, n_inducing=60, steps=25).save(tmp_path / "map.pt")
    for predictor in ("raster", "compiled"):
        out = tmp_path / f"loc_{predictor}.npz"
        rc = main(["localize", "--map", str(tmp_path / "map.pt"), "--mission", str(tmp_path / "m.npz"),
                   "--particles", "40", "--predictor", predictor, "--seed", "1", "--out", str(out)])
        assert rc == 0
        text = capsys.readouterr().out
        assert "PF  RMSE position" in text and "DR  RMSE position" in text
        summary = json.loads(out.with_suffix(".json").read_text())
        assert np.isfinite(summary["rmse_xyz_m"]) and summary["n_pings"] == mission.n_pings
        with np.load(out) as z:
            assert np.all(np.isfinite(z["estimates"]))
    rc = main(["localize", "--map", str(tmp_path / "missing.pt"), "--mission", str(tmp_path / "m.npz"),
               "--out", str(tmp_path / "x.npz")])
    assert rc == 2 and "not found" in capsys.readouterr().err


def _parse(argv):
    p = argparse.ArgumentParser()
    add_cli_arguments(p)
    return p.parse_args(["--map", "m.pt", "--mission", "m.npz", "--out", "o.npz", *argv])


@pytest.mark.parametrize("argv", [[], ["--particles", "33", "--resampler", "stratified", "--init-yaw-std-deg", "5",
                                       "--xy-noise", "0.3", "--yaw-noise", "0.002", "--beams", "11",
                                       "--measurement-noise", "0.9", "--init-std", "8", "--predictor", "compiled"]])
def test_cli_settings_build_the_agent_the_cli_built_before_the_factory(world, argv):
    ter, _ = world
    args = _parse(argv)
    sonar = SonarConfig(mount_xyz=(0.3, 0.0, 0.1))
    agent = make_pf_agent(FakePredictor(ter, 0.05), settings_from_args(args), sonar)
    old = PFAgentConfig.from_sonar(
        sonar, filter=FilterConfig(n_particles=args.particles, resampler=args.resampler,
                                   progressive_ess=PROGRESSIVE_ESS),  # issue 12: the baseline's progressive updates
        measurement_noise_std=args.measurement_noise, beams_per_ping=args.beams,
        process_noise_std=(args.xy_noise, args.xy_noise, 0.0, 0.0, 0.0, args.yaw_noise),
        initial_std=(args.init_std, args.init_std, 0.1, 0.01, 0.01, np.radians(args.init_yaw_std_deg)),
    )
    assert agent.config == old


def test_cli_choices_come_from_the_registries():
    assert _parse(["--resampler", resampler_names()[-1]]).resampler == resampler_names()[-1]
    with pytest.raises(SystemExit):
        _parse(["--resampler", "nope"])
    with pytest.raises(ValueError, match="particles"):
        settings_from_args(_parse(["--particles", "0"]))


def test_initial_pose_offset_is_one_uniform_draw_of_the_direction():
    gt = np.array([10.0, -5.0, -20.0, 0.01, 0.02, 0.3])
    rng_a, rng_b = np.random.default_rng(9), np.random.default_rng(9)
    p = initial_pose_offset(gt, 20.0, rng_a)
    a = rng_b.uniform(0.0, 2.0 * np.pi)
    expected = gt.copy()
    expected[:2] += 20.0 * np.array([np.cos(a), np.sin(a)])
    np.testing.assert_array_equal(p, expected)
    assert rng_a.random() == rng_b.random()  # both generators are at the same state


def test_initial_pose_from_prior_draws_a_gaussian_xy_error_and_nothing_else():
    gt = np.array([10.0, -5.0, -20.0, 0.01, 0.02, 0.3])
    rng = np.random.default_rng(3)
    draws = np.stack([initial_pose_from_prior(gt, 15.0, rng) for _ in range(4000)])
    np.testing.assert_array_equal(draws[:, 2:], np.broadcast_to(gt[2:], (4000, 4)))  # only x, y move
    e = (draws[:, :2] - gt[:2]) / 15.0
    # q = |e|² is chi-square with 2 dof (mean 2, sd 2): the mean of 4000 has sd 0.032, so ±0.15 is ~5 sd.
    q = (e ** 2).sum(1)
    assert abs(q.mean() - 2.0) < 0.15
    # 95 % of the draws lie inside the 95 % ellipse of the cloud (binomial sd 0.0034 at n = 4000).
    assert abs(np.mean(q <= CHI2_2DOF_95) - 0.95) < 0.015
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    p = initial_pose_from_prior(gt, 2.0, a)
    np.testing.assert_array_equal(p[:2], gt[:2] + 2.0 * b.standard_normal(2))  # one draw of two normals
    assert a.random() == b.random()
    np.testing.assert_array_equal(initial_pose_from_prior(gt, 0.0, a), gt)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="initial x, y error std"):
            initial_pose_from_prior(gt, bad, a)


def test_transect_off_the_map_warns_and_falls_back_to_dead_reckoning(world, capsys):
    """Issue 16 defect 5: a transect outside the map failed every update yet reported a PF RMSE of
    396,013 m (DR 0.04 m) without a word. Now the updates count as off-map failures, the filter is
    lost and follows the odometry, and the result says so."""
    ter, m = world
    pred = FakePredictor(ter, 0.05)
    pred.extent = (1000.0, 1300.0, 1000.0, 1300.0)  # a map of another area: the swath never touches it
    agent = SVGPPFAgent(pred, PFAgentConfig(filter=FilterConfig(n_particles=60), measurement_noise_std=0.3))
    res = run_localization(m, agent, init_offset=20.0, seed=0)
    assert res.lost and res.n_failed == res.n_offmap == len(m.t) and res.n_offmap_pings == len(m.t)
    # DR fallback from the 20 m offset start: the error stays about the offset plus the cloud's
    # mean and process-noise drift (0.1 m/√s over 130 s), nowhere near the old 396 km.
    assert res.rmse_xyz < 30.0
    s = res.summary()
    assert s["lost"] is True and s["n_failed"] == len(m.t) and s["n_offmap"] == len(m.t)
    w = res.warnings()
    assert len(w) == 2 and "lost" in w[0] and "outside the map extent" in w[1]


def test_healthy_run_has_no_warnings(world):
    ter, m = world
    agent = SVGPPFAgent(FakePredictor(ter, 0.05), PFAgentConfig(filter=FilterConfig(n_particles=100),
                                                                measurement_noise_std=0.3))
    res = run_localization(m, agent, init_offset=20.0, seed=3)
    assert res.warnings() == [] and not res.lost and res.n_offmap_pings == 0 and res.n_failed == 0


def test_cli_beam_likelihood_flag_reaches_the_measurement_model(world):
    p = argparse.ArgumentParser()
    add_cli_arguments(p)
    st = settings_from_args(p.parse_args(["--map", "m", "--mission", "x", "--out", "o.npz",
                                          "--beam-likelihood", "student_t", "--likelihood", "paper"]))
    assert st.beam_likelihood == "student_t"
    ter, m = world
    agent = make_pf_agent(FakePredictor(ter), st, m.sonar)
    assert agent.filter.measurement_model.beam_likelihood == "student_t"
    with pytest.raises(SystemExit):
        p.parse_args(["--map", "m", "--mission", "x", "--out", "o.npz", "--beam-likelihood", "cauchy"])
    # A robust per-beam density needs the paper's likelihood: the default (correlated) says so.
    with pytest.raises(ValueError, match="likelihood='paper'"):
        settings_from_args(p.parse_args(["--map", "m", "--mission", "x", "--out", "o.npz",
                                         "--beam-likelihood", "student_t"]))


# ---------------------------------------------------------------------- issue 16
def test_cli_refuses_a_filter_above_the_memory_limit(tmp_path, capsys, monkeypatch):
    """issue 16 defect 6: ``localize --particles 1e7`` hung at 6-17.7 GB; now one line, exit 2, nothing written."""
    monkeypatch.setenv("AUVGP_MAX_MEMORY", "8G")  # the default (half the RAM) differs between machines
    assert filter_nbytes(100, 32) == pytest.approx(100 * 384 + 100 * 32 * 256)
    assert filter_nbytes(10, 10, n_inducing=100) == pytest.approx(10 * 384 + 100 * (256 + 2400))
    with pytest.raises(ResourceLimitError, match="1e\\+07 particles x 32 beams"):
        check_filter_memory(10**7, 32, limit="1G")
    check_filter_memory(100, 32, limit="1G")  # a normal filter passes
    ter = bumpy_terrain(3, size_m=240.0)
    simulate_transect(ter, (60.0, 120.0), 0.0, 20.0, seed=0).save(tmp_path / "m.npz")
    quick_svgp_map(ter, n_points=300, n_inducing=20, steps=5).save(tmp_path / "map.pt")
    out = tmp_path / "loc.npz"
    base = ["localize", "--map", str(tmp_path / "map.pt"), "--mission", str(tmp_path / "m.npz"), "--out", str(out)]
    assert main([*base, "--particles", "10000000"]) == 2
    err = capsys.readouterr().err
    assert "memory limit" in err and "--max-memory" in err and len(err.strip().splitlines()) == 1
    assert main([*base, "--particles", "40", "--max-memory", "1K"]) == 2
    assert "1.0 KiB" in capsys.readouterr().err and not out.exists()


def test_cli_warns_when_the_transect_is_off_the_map(tmp_path, capsys):
    """Issue 16 defect 5 through ``auvgp localize``: a mission 2 km off the map exits 0 as before,
    but prints the lost and off-map warnings, and the summary records them."""
    ter = bumpy_terrain(3, size_m=240.0)
    m = simulate_transect(ter, (60.0, 120.0), 0.0, 60.0, seed=0)
    shift = np.array([2000.0, 2000.0, 0.0, 0.0, 0.0, 0.0])
    dataclasses.replace(m, poses_gt=m.poses_gt + shift, poses_dr=m.poses_dr + shift).save(tmp_path / "m.npz")
    quick_svgp_map(ter, n_points=500, n_inducing=40, steps=10).save(tmp_path / "map.pt")
    out = tmp_path / "loc.npz"
    rc = main(["localize", "--map", str(tmp_path / "map.pt"), "--mission", str(tmp_path / "m.npz"),
               "--particles", "30", "--out", str(out)])
    assert rc == 0
    err = capsys.readouterr().err
    assert "warning: the filter was lost" in err and "outside the map extent" in err
    s = json.loads(out.with_suffix(".json").read_text())
    assert s["lost"] is True and s["n_offmap"] == s["n_failed"] == s["n_pings"] == s["n_offmap_pings"]


def test_result_save_follows_the_output_rule(world, tmp_path):
    """issue 16 defects 2, 3, 4: both result files are checked before either is written (an existing
    summary alone refuses without force), the input is never replaced, and a missing folder is refused
    instead of created."""
    _, m = world
    res = run_localization(m, DeadReckoningAgent(), init_offset=5.0)
    mission = tmp_path / "m.npz"
    mission.write_bytes(b"the input")
    (tmp_path / "run.json").write_text("{}")
    with pytest.raises(FileExistsError, match="run.json.*--force"):
        res.save(tmp_path / "run.npz", force=False)
    assert not (tmp_path / "run.npz").exists() and (tmp_path / "run.json").read_text() == "{}"
    with pytest.raises(ValueError, match="input file"):
        res.save(mission, inputs=[mission])
    assert mission.read_bytes() == b"the input"
    with pytest.raises(FileNotFoundError, match="create it first"):
        res.save(tmp_path / "nope" / "run.npz")
    assert not (tmp_path / "nope").exists()
    out, js = res.save(tmp_path / "run.npz", force=True)
    assert json.loads(js.read_text())["n_pings"] == res.t.size
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_consistency_on_known_numbers():
    """coverage95 / NEES of agents.localize.consistency on errors placed exactly on the 95 % ellipse."""
    from scipy.stats import chi2

    assert CHI2_2DOF_95 == pytest.approx(chi2.ppf(0.95, 2), rel=1e-12)
    C = np.array([[4.0, 1.2], [1.2, 1.0]])  # correlated x, y covariance (m²)
    L = np.linalg.cholesky(C)
    u = np.array([np.cos(0.3), np.sin(0.3)])
    # e = L u r gives eᵀ C⁻¹ e = r²: on the boundary (r² = χ²₂(0.95)), just inside, just outside, far.
    r2 = np.array([CHI2_2DOF_95, CHI2_2DOF_95 * (1 - 1e-9), CHI2_2DOF_95 * (1 + 1e-6), 100.0, 0.0])
    err = (L @ u)[None, :] * np.sqrt(r2)[:, None]
    truth = np.zeros((5, 6))
    est = truth.copy()
    est[:, :2] = err
    cov = np.zeros((5, 6, 6))
    cov[:, :2, :2] = C
    cov[:, 5, 5] = 0.01  # only x, y count
    cov95, nees = consistency(est, cov, truth)
    assert cov95 == pytest.approx(3 / 5)  # the boundary is inside (q ≤ χ²), then inside, out, out, the centre
    assert nees == pytest.approx(np.mean(r2), rel=1e-9)
    # No step with a covariance (dead reckoning has none): NaN, not a number that looks real.
    assert all(np.isnan(v) for v in consistency(est, np.zeros((5, 6, 6)), truth))
    # A step whose covariance is not positive definite (a collapsed cloud) covers nothing: the boundary
    # step 0 drops out of the coverage and its NEES is inf; the zero-error step 4 still counts as covered.
    bad = cov.copy()
    bad[0, :2, :2] = [[1.0, 2.0], [2.0, 1.0]]  # indefinite
    bad[4, :2, :2] = 0.0  # collapsed, but on the truth
    cov95, nees = consistency(est, bad, truth)
    assert cov95 == pytest.approx(2 / 5) and nees == np.inf
    assert all(np.isnan(v) for v in consistency(np.zeros((0, 6)), np.zeros((0, 6, 6)), np.zeros((0, 6))))


def test_localization_result_reports_coverage_and_nees(world):
    ter, m = world
    res = run_localization(m, DeadReckoningAgent(), init_offset=20.0, seed=1)
    assert np.isnan(res.coverage95) and np.isnan(res.nees)  # DR has no covariance
    agent = SVGPPFAgent(FakePredictor(ter, 0.05), PFAgentConfig(filter=FilterConfig(n_particles=100),
                                                                measurement_noise_std=0.3))
    res = run_localization(m, agent, init_offset=20.0, seed=3)
    want = consistency(res.estimates, res.covariances, m.poses_gt)
    assert (res.coverage95, res.nees) == want and 0.0 <= res.coverage95 <= 1.0 and res.nees > 0
    summ = res.summary()
    assert summ["coverage95"] == res.coverage95 and summ["nees"] == res.nees
