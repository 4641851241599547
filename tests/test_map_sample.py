"""Tests of maps.map_sample (posterior samples of an SVGP map) and of the map-sample consistency test
built on it (auvgp_env.experiments.consistency.map_sample_test)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _pf_fakes import bumpy_terrain, quick_svgp_map

from agents.pf_agent import PFSettings
from auvgp_env.experiments.consistency import COVERAGE_GOAL, MapSampleResult, map_sample_test
from auvgp_env.experiments.survey import SurveyOptions
from maps.map_sample import MapSample, sample_map


@pytest.fixture(scope="module")
def small_map():
    """A briefly trained S = 40 map of a 160 m bumpy seabed, and its float64 compiled predictor."""
    ter = bumpy_terrain(3, size_m=160.0, res_m=2.0, n_bumps=15)
    svgp = quick_svgp_map(ter, n_points=800, n_inducing=40, steps=25)
    return svgp, svgp.compiled()


def _points(extent, n: int = 300, seed: int = 9) -> np.ndarray:
    x0, x1, y0, y1 = extent
    g = np.random.default_rng(seed)
    return np.stack([g.uniform(x0, x1, n), g.uniform(y0, y1, n)], axis=1)


def test_sample_is_deterministic_under_its_seed(small_map):
    svgp, comp = small_map
    q = _points(svgp.extent, 50)
    a = sample_map(svgp, seed=3, compiled=comp)
    assert isinstance(a, MapSample) and a.seed == 3 and a.n_features == 1024 and a.extent == svgp.extent
    np.testing.assert_array_equal(a.height(q), sample_map(svgp, seed=3).height(q))  # own compiled: same numbers
    assert not np.allclose(a.height(q), sample_map(svgp, seed=4, compiled=comp).height(q))
    # One function: the same point answers the same height whatever the batch it is queried in.
    np.testing.assert_allclose(a.height(q[:7]), a.height(q)[:7], rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.height(q), comp.predict_mean(q) + a.deviation(q), rtol=0, atol=1e-12)
    h = a.height(np.array([[np.nan, 1.0], [80.0, 80.0]]))
    assert np.isnan(h[0]) and np.isfinite(h[1])


def test_sample_variance_matches_the_posterior_variance(small_map):
    """30 samples at 300 points: the mean over the points of the empirical variance of the deviations
    against the mean latent posterior variance.

    Tolerance: one point's 30-sample variance has a relative std sqrt(2/29) ≈ 0.26; over 300 points
    (correlated over the map's length-scale, a few dozen independent ones) the ratio's std is
    ≈ 0.05, and 1024 random features add a few % of prior error. ±25 % is ~4-5 sigma, while a sample
    that missed the part k(x,x) − Q(x,x) the inducing points cannot represent, or the variational
    covariance, would be off by far more on an S = 40 map. (Measured here: see the print; 1.01 with
    4096 features on the demo map.)
    """
    svgp, comp = small_map
    q = _points(svgp.extent)
    dev = np.stack([sample_map(svgp, seed=s, compiled=comp).deviation(q) for s in range(30)])
    emp = dev.var(axis=0, ddof=1)
    post = comp.predict_latent(q)[1]
    ratio = float(emp.mean() / post.mean())
    print(f"sample variance / posterior variance = {ratio:.3f} (30 samples, 300 points, S = 40)")
    assert 0.75 < ratio < 1.25
    # The deviations have mean ~0 (the map mean is the sample mean): |mean| ≲ 3 std / sqrt(30).
    assert np.mean(np.abs(dev.mean(axis=0)) / np.sqrt(post)) < 3.0 / math.sqrt(30)


def test_grid_and_rms(small_map):
    svgp, comp = small_map
    s = sample_map(svgp, seed=1, compiled=comp, n_features=64)
    assert s.n_features == 64
    z, x, y = s.grid(8.0)
    x0, x1, y0, y1 = svgp.extent
    assert z.shape == (y.size, x.size)
    assert x[0] == x0 and y[0] == y0 and x[-1] <= x1 + 1e-9 and x1 - x[-1] < 8.0 and y1 - y[-1] < 8.0
    np.testing.assert_allclose(np.diff(x), 8.0)
    gx, gy = np.meshgrid(x, y)
    np.testing.assert_allclose(z, s.height(np.stack([gx, gy], axis=-1)), rtol=0, atol=1e-9)
    rms = s.rms_from_mean()
    assert rms > 0 and rms == s.rms_from_mean()  # fixed evaluation points
    assert rms < 3.0 * math.sqrt(float(comp.predict_latent(_points(svgp.extent))[1].max()))


def test_bad_arguments(small_map):
    svgp, comp = small_map
    s = sample_map(svgp, seed=0, compiled=comp, n_features=8)
    for r in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="resolution_m"):
            s.grid(r)
    with pytest.raises(ValueError, match="n_features"):
        sample_map(svgp, n_features=0)


# ------------------------------------------------------------------- the map-sample test
@pytest.fixture(scope="module")
def tiny_run(small_map):
    svgp, _ = small_map
    return map_sample_test(svgp, n_samples=1, settings=PFSettings(particles=20, beams_per_ping=8),
                           survey=SurveyOptions(n_beams=16, speed=2.0), length_m=40.0, resolution_m=4.0,
                           mean_seabed=True, seed=2)


def test_map_sample_test_rows_and_keys(tiny_run):
    r = tiny_run
    assert isinstance(r, MapSampleResult)
    assert r.methods() == ["DR", "PF (correlated)", "PF (paper)", "DR on map mean", "PF (correlated) on map mean",
                           "PF (paper) on map mean"]
    keys = {"sample", "seabed", "method", "rmse_xyz", "rmse_heading", "coverage95", "nees", "dr_rmse_xyz", "beats_dr"}
    for run in r.runs:
        assert keys <= set(run)
        assert run["sample"] == 2 and run["seabed"] == ("mean" if run["method"].endswith("map mean") else "sample")
        assert np.isfinite(run["rmse_xyz"]) and run["rmse_xyz"] >= 0
        assert run["beats_dr"] == (not run["method"].startswith("DR") and run["rmse_xyz"] < run["dr_rmse_xyz"])
    dr = [x for x in r.runs if x["method"] == "DR"][0]
    assert math.isnan(dr["coverage95"]) and dr["rmse_xyz"] == dr["dr_rmse_xyz"]
    assert len(r.sample_rms_m) == 1 and r.sample_rms_m[0] > 0
    assert r.config["n_samples"] == 1 and r.config["likelihoods"] == ["correlated", "paper"]


def test_map_sample_summary_goals_markdown(tiny_run):
    r = tiny_run
    s = r.summary()
    assert set(s) == set(r.methods())
    pf = s["PF (correlated)"]
    run = [x for x in r.runs if x["method"] == "PF (correlated)"][0]
    assert pf["n_runs"] == 1 and pf["rmse_xyz_mean"] == run["rmse_xyz"]
    assert pf["fraction_below_dr"] == float(run["beats_dr"])
    g = r.goals()
    assert set(g) == {"below_dr_in_90pct_of_runs", "coverage95_in_[0.8,0.99]"}
    assert g["below_dr_in_90pct_of_runs"] == (pf["fraction_below_dr"] >= 0.9)
    assert g["coverage95_in_[0.8,0.99]"] == (COVERAGE_GOAL[0] <= pf["coverage95_mean"] <= COVERAGE_GOAL[1])
    assert r.goals("PF (nothing)") == {}
    md = r.to_markdown()
    assert md.count("\n| ") == 1 + len(s) and "PF (paper) on map mean" in md


def test_map_sample_test_refuses_bad_arguments(small_map):
    svgp, _ = small_map
    with pytest.raises(ValueError, match="n_samples"):
        map_sample_test(svgp, n_samples=0)
    with pytest.raises(ValueError, match="likelihoods"):
        map_sample_test(svgp, n_samples=1, likelihoods=("correlated", "robust"))
