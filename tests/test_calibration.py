"""Map calibration: MapCalibration algebra and metadata, coverage statistics, the fit, every
predictor applying it, held-out survey lines and ``auvgp calibrate-map``."""

import json
import math

import numpy as np
import pytest
import scipy.signal
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from auvgp_env.cli import main as cli
from maps.calibrate import calibrate_map, calibrated_copy, heldout_soundings
from maps.calibration import (
    COVERAGE_1SIGMA,
    COVERAGE_2SIGMA,
    IDENTITY,
    MapCalibration,
    coverage_report,
    fit_calibration,
    fit_correlation_length,
    residual_autocorrelation,
    with_error_scale,
    zscores,
)
from maps.map_products import predict_points
from maps.points_io import PointSet, save_points_csv
from maps.raster import RasterPredictor
from maps.survey_lines import holdout_line_ids, segment_lines
from maps.svgp_map import SVGPMap
from maps.train import TrainConfig, split_holdout_lines, train_map

FAST = dict(num_inducing=40, batch_size=400, max_steps=60, use_stopping=False, optimizer="ngd", ngd_lr=0.3,
            inducing_init="kmeans", dtype="float64")


@pytest.fixture(scope="module")
def small_map():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 100, size=(600, 2))
    z = -40 + 3 * np.sin(xy[:, 0] / 15) + 2 * np.cos(xy[:, 1] / 20) + 0.1 * rng.standard_normal(600)
    return train_map(xy, z, config=TrainConfig(**FAST), progress=False)


# ---------------------------------------------------------------------------- MapCalibration
def test_identity_and_values():
    assert IDENTITY.is_identity and MapCalibration(1.0, 0.0, 30.0).is_identity
    c = MapCalibration(2.5, 0.3, 40.0)
    assert not c.is_identity
    np.testing.assert_allclose(c.variance([[0.0, 1.0], [2.0, 4.0]]), [[0.3, 2.8], [5.3, 10.3]])
    assert np.isnan(c.variance([np.nan]))[0]
    assert c.to_json() == {"variance_scale": 2.5, "model_error_var_m2": 0.3, "error_correlation_m": 40.0}
    assert MapCalibration.from_metadata({"calibration": {**c.to_json(), "report": {"n": 3}}}) == c
    assert MapCalibration.from_metadata({}) is IDENTITY
    assert MapCalibration.from_metadata({"calibration": None}) is IDENTITY


@pytest.mark.parametrize("bad", [{"variance_scale": -1.0}, {"variance_scale": float("nan")},
                                 {"model_error_var_m2": float("inf")}, {"error_correlation_m": 0.0},
                                 {"error_correlation_m": -5.0}, {"variance_scale": "2"}, {"variance_scale": True}])
def test_bad_values_are_value_errors(bad):
    with pytest.raises(ValueError, match="calibration"):
        MapCalibration.from_metadata({"calibration": bad})
    with pytest.raises(ValueError, match="calibration"):
        MapCalibration(**bad)
    with pytest.raises(ValueError, match="calibration"):
        MapCalibration.from_metadata({"calibration": [1.0]})


def test_covariance_white_and_correlated():
    xy = np.array([[0.0, 0.0], [30.0, 40.0], [0.0, 10.0]])
    cov = np.diag([1.0, 2.0, 3.0])
    np.testing.assert_allclose(MapCalibration(2.0, 0.5).covariance(cov, xy), np.diag([2.5, 4.5, 6.5]))
    out = MapCalibration(1.0, 0.5, 50.0).covariance(cov, xy)
    assert out[0, 1] == pytest.approx(0.5 * math.exp(-1.0))  # |x0 - x1| = 50 m = one correlation length
    assert out[0, 2] == pytest.approx(0.5 * math.exp(-0.2))
    with pytest.raises(ValueError, match="xy must have shape"):
        MapCalibration(1.0, 0.5).covariance(cov, xy[:2])
    with pytest.raises(ValueError, match="square"):
        MapCalibration(1.0, 0.5).covariance(np.ones((2, 3)), xy[:2])
    # A stack of point sets is one call, equal to one call per set (exactly: the same arithmetic).
    cal = MapCalibration(1.5, 0.5, 50.0)
    stack = cal.covariance(np.stack([cov, 2.0 * cov]), np.stack([xy, xy[::-1]]))
    np.testing.assert_array_equal(stack[0], cal.covariance(cov, xy))
    np.testing.assert_array_equal(stack[1], cal.covariance(2.0 * cov, xy[::-1]))
    white = MapCalibration(2.0, 0.5).covariance(np.stack([cov, cov]), np.stack([xy, xy]))
    np.testing.assert_allclose(white, np.stack([np.diag([2.5, 4.5, 6.5])] * 2))


@settings(max_examples=40, deadline=None)
@given(s=st.floats(0.0, 50.0), tau2=st.floats(0.0, 10.0), ell=st.one_of(st.none(), st.floats(0.5, 500.0)),
       seed=st.integers(0, 10_000), n=st.integers(1, 12))
def test_covariance_is_psd_and_matches_variance(s, tau2, ell, seed, n):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-200, 200, size=(n, 2))
    a = rng.standard_normal((n, n))
    cov = a @ a.T  # PSD
    cal = MapCalibration(s, tau2, ell)
    out = cal.covariance(cov, xy)
    np.testing.assert_allclose(out, out.T, atol=1e-12)
    # PSD up to round-off of an (n x n) eigen-decomposition of entries ~ 50 * 12²
    assert np.linalg.eigvalsh(out).min() >= -1e-9 * max(1.0, np.abs(out).max())
    np.testing.assert_allclose(np.diag(out), cal.variance(np.diag(cov)), rtol=1e-12, atol=1e-12)
    assert (cal.variance(np.diag(cov)) >= 0).all()


# ---------------------------------------------------------------------------- statistics and fit
def test_coverage_report_of_a_gaussian_and_bad_input():
    z = np.random.default_rng(1).standard_normal(200_000)
    r = coverage_report(z)
    # 200k draws: binomial std of a fraction ~ 0.001, of the RMS ~ 0.0016; 5 std margins
    assert r["n"] == 200_000 and abs(r["z_rms"] - 1) < 0.008
    assert abs(r["within_1sigma"] - COVERAGE_1SIGMA) < 0.006 and abs(r["within_2sigma"] - COVERAGE_2SIGMA) < 0.004
    with pytest.raises(ValueError, match="no finite z-scores"):
        coverage_report([np.nan])
    assert np.isnan(zscores([1.0], [np.nan], [1.0], 0.1))[0]


def test_fit_recovers_a_variance_scale():
    rng = np.random.default_rng(2)
    n = 50_000
    v = rng.uniform(0.1, 2.0, n)
    noise = 0.05
    s_true = 4.0
    z = rng.standard_normal(n) * np.sqrt(s_true * v + noise)
    cal, info = fit_calibration(z, np.zeros(n), v, noise, model_error="none")
    # ML estimate of a variance scale from 50k points: relative std ~ sqrt(2/n) = 0.6 %; 3 % margin
    assert cal.variance_scale == pytest.approx(s_true, rel=0.03) and cal.model_error_var_m2 == 0
    assert info["before"]["within_1sigma"] < 0.45  # overconfident before (true σ is 2x the map's)
    assert abs(info["after"]["within_1sigma"] - COVERAGE_1SIGMA) < 0.01
    assert abs(info["after"]["within_2sigma"] - COVERAGE_2SIGMA) < 0.01


def test_fit_adds_a_model_error_when_it_helps_and_finds_its_correlation_length():
    rng = np.random.default_rng(3)
    n_lines, per = 6, 3000
    s_along = np.tile(np.arange(per) * 1.0, n_lines)  # 1 m apart along each line
    line = np.repeat(np.arange(n_lines), per)
    xy = np.column_stack([s_along, 500.0 * line])
    ell_true, tau2_true = 40.0, 1.0
    # AR(1) along each line = exponential correlation exp(-d / ell) at 1 m spacing
    phi = math.exp(-1.0 / ell_true)
    w = rng.standard_normal((n_lines, per))
    w[:, 1:] *= math.sqrt(1 - phi * phi)  # stationary start: e_0 = w_0 ~ N(0, 1)
    e = scipy.signal.lfilter([1.0], [1.0, -phi], w, axis=1).reshape(-1)
    v = rng.uniform(0.05, 1.0, e.size)  # a varying latent variance: s and τ² are identifiable
    noise = 0.1
    z = math.sqrt(tau2_true) * e + rng.standard_normal(e.size) * np.sqrt(v + noise)
    cal, info = fit_calibration(z, np.zeros(z.size), v, noise, xy=xy, line_id=line, model_error="auto")
    assert cal.model_error_var_m2 == pytest.approx(tau2_true, rel=0.2) and cal.error_correlation_m is not None
    assert cal.variance_scale == pytest.approx(1.0, rel=0.2)
    # 18 km of line against a 40 m correlation: the fitted length within 35 % (a correlated
    # sample, and the latent part of the residual is white here, lowering the correlated fraction)
    assert cal.error_correlation_m == pytest.approx(ell_true, rel=0.35)
    # 1.0 of ~1.65 m² total residual variance is correlated
    assert 0.4 < info["autocorrelation"]["correlated_fraction"] < 0.9
    assert abs(info["after"]["z_rms"] - 1) < 0.05
    # With model_error "none" the same data is fitted by a scale only.
    cal0, _ = fit_calibration(z, np.zeros(z.size), v, noise, model_error="none")
    assert cal0.model_error_var_m2 == 0 and cal0.variance_scale > 2


def test_autocorrelation_of_white_residuals_is_near_zero():
    rng = np.random.default_rng(4)
    xy = np.column_stack([np.arange(5000.0), np.zeros(5000)])
    ac = residual_autocorrelation(xy, rng.standard_normal(5000), np.zeros(5000, dtype=int))
    # ~20k pairs per lag bin: std of the correlation ~ 0.007; a generous 0.05
    assert np.abs(ac["rho"][ac["pairs"] > 1000]).max() < 0.05
    with pytest.raises(ValueError, match="pairs"):
        residual_autocorrelation(xy[:2], [1.0, 2.0], [0, 1])
    with pytest.raises(ValueError, match="too few"):
        fit_correlation_length([1.0], [0.5], [100])


def test_fit_bad_input():
    with pytest.raises(ValueError, match="no finite held-out"):
        fit_calibration([np.nan], [0.0], [1.0], 0.1)
    with pytest.raises(ValueError, match="model_error"):
        fit_calibration([1.0], [0.0], [1.0], 0.1, model_error="bogus")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="match"):
        fit_calibration([1.0, 2.0], [0.0], [1.0], 0.1)
    with pytest.raises(ValueError, match="noise"):
        fit_calibration([1.0], [0.0], [1.0], float("nan"))


# ---------------------------------------------------------------------------- predictors
def test_every_predictor_applies_the_calibration(small_map, tmp_path):
    cal = MapCalibration(3.0, 0.25, 20.0)
    cmap = calibrated_copy(small_map, cal, {"note": "test"})
    assert cmap.calibration == cal and small_map.calibration is IDENTITY
    q = np.array([[10.0, 20.0], [55.0, 70.0], [99.0, 1.0], [300.0, 300.0]])  # last: outside the extent
    _, v_lat = small_map.predict(q)
    want = 3.0 * v_lat + 0.25
    m_ref, v_ref = cmap.predict(q)
    np.testing.assert_allclose(v_ref, want, rtol=1e-12)
    np.testing.assert_allclose(cmap.predict(q, calibrated=False)[1], v_lat, rtol=1e-12)
    np.testing.assert_allclose(cmap.predict(q, include_noise=True)[1], want + cmap.noise, rtol=1e-12)
    comp = cmap.compiled()
    assert comp.calibration == cal
    # The compiled predictor agrees with GPyTorch's predictive to 1e-9 relative (its own tests);
    # calibration multiplies both by the same s.
    np.testing.assert_allclose(comp.predict(q)[1], want, rtol=1e-7)
    np.testing.assert_allclose(comp.predict_latent(q)[1], v_lat, rtol=1e-7)
    # Raster: the grid stays latent, lookups are calibrated; to_arrays/from_arrays keep it.
    r = cmap.raster(resolution_m=1.0)
    assert r.calibration == cal
    grid_q = np.array([[r.x[3], r.y[5]]])  # on a node: bilinear lookup is exact there
    np.testing.assert_allclose(r.predict(grid_q)[1], 3.0 * r.var_grid[5, 3] + 0.25, rtol=1e-12)
    assert r.predict(np.array([[1e4, 1e4]]))[1][0] == pytest.approx(3.0 * r.prior_variance + 0.25)
    r2 = RasterPredictor.from_arrays(r.to_arrays())
    assert r2.calibration == cal
    np.testing.assert_array_equal(r2.predict(q)[1], r.predict(q)[1])
    white = RasterPredictor.from_arrays(calibrated_copy(small_map, MapCalibration(2.0, 0.1), {}).raster(5.0).to_arrays())
    assert white.calibration == MapCalibration(2.0, 0.1, None)
    old = {k: v for k, v in r.to_arrays().items() if not k.startswith("calibration_")}
    with pytest.raises(ValueError, match="lack"):  # an old cache entry is rebuilt, never read uncalibrated
        RasterPredictor.from_arrays(old)
    # auvgp predict's std
    _, std, std_n = predict_points(cmap, q)
    np.testing.assert_allclose(std ** 2, want, rtol=1e-7)
    np.testing.assert_allclose(std_n ** 2, want + cmap.noise, rtol=1e-7)
    # The file keeps it.
    cmap.save(tmp_path / "c.map")
    assert SVGPMap.load(tmp_path / "c.map").calibration == cal


def test_scaled_multiplies_the_whole_error():
    c = MapCalibration(3.0, 0.25, 20.0)
    k2 = c.scaled(2.0)
    assert k2 == MapCalibration(6.0, 0.5, 20.0)
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 50, size=(5, 2))
    A = rng.standard_normal((5, 5))
    cov = A @ A.T
    np.testing.assert_allclose(k2.covariance(cov, xy), 2.0 * c.covariance(cov, xy), rtol=1e-12)
    np.testing.assert_allclose(IDENTITY.scaled(4.0).variance([1.0, 2.0]), [4.0, 8.0])
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="scale"):
            c.scaled(bad)


def test_with_error_scale_on_raster_and_compiled(small_map):
    cmap = calibrated_copy(small_map, MapCalibration(3.0, 0.25, 20.0), {})
    q = np.array([[10.0, 20.0], [55.0, 70.0], [99.0, 1.0], [300.0, 300.0]])  # last: off the map (prior)
    for pred in (cmap.raster(resolution_m=2.0), cmap.compiled()):
        mu0, v0 = pred.predict(q)
        cov0 = pred.predict_covariance(q[:3])
        s = with_error_scale(pred, 2.5)
        assert s is not pred and with_error_scale(pred, 1.0) is pred
        mu, v = s.predict(q)
        np.testing.assert_array_equal(mu, mu0)  # the mean is the map's: only its error is scaled
        # Exactly 2.5 times: both terms of the calibration scale (up to one rounding of each product).
        np.testing.assert_allclose(v, 2.5 * v0, rtol=1e-12)
        np.testing.assert_allclose(s.predict_covariance(q[:3]), 2.5 * cov0, rtol=1e-12)
        np.testing.assert_array_equal(pred.predict(q)[1], v0)  # the original is untouched
        assert pred.calibration == MapCalibration(3.0, 0.25, 20.0)
    with pytest.raises(ValueError, match="compiled' or 'raster"):
        with_error_scale(cmap, 2.0)  # an SVGPMap's calibration is its file's metadata
    with pytest.raises(ValueError, match="carries a map calibration"):
        with_error_scale(object(), 2.0)  # e.g. a user's own predictor, or the true seabed


def test_a_bad_calibration_in_a_map_file_is_refused(small_map):
    with pytest.raises(ValueError, match="calibration"):
        SVGPMap(small_map.model, small_map.likelihood, {**small_map.metadata, "calibration": {"variance_scale": -2}})


# ---------------------------------------------------------------------------- survey lines
def test_segment_lines_on_a_square_track():
    # A 400 m square flown at 1 m/s with 20 s turns of 90°: four lines, turns excluded.
    t, xy, yaw = [], [], []
    pos, psi, tt = np.zeros(2), 0.0, 0.0
    for _ in range(4):
        for _ in range(400):
            pos = pos + np.array([math.cos(psi), math.sin(psi)])
            tt += 1.0
            t.append(tt), xy.append(pos.copy()), yaw.append(psi)
        for _ in range(20):
            psi += math.pi / 2 / 20
            tt += 1.0
            t.append(tt), xy.append(pos.copy()), yaw.append(psi)
    lines = segment_lines(np.array(t), np.array(xy), np.array(yaw))
    ids = np.unique(lines[lines >= 0])
    assert ids.tolist() == [0, 1, 2, 3]
    counts = np.bincount(lines[lines >= 0])
    assert (counts >= 395).all() and (counts <= 401).all()  # np.gradient blurs one ping at each end
    assert (lines == -1).sum() >= 4 * 18
    assert holdout_line_ids(lines, np.zeros(lines.size), 2).tolist() == [1, 3]
    with pytest.raises(ValueError, match=">= 2"):
        holdout_line_ids(lines, np.zeros(lines.size), 1)
    with pytest.raises(ValueError, match="fewer than K"):
        holdout_line_ids(lines, np.zeros(lines.size), 5)


@pytest.fixture(scope="module")
def survey(tmp_path_factory):
    from auvgp_env.sim.simulate import simulate_survey
    from auvgp_env.sim.sonar import SonarConfig
    from auvgp_env.sim.terrain_gen import make_terrain

    d = tmp_path_factory.mktemp("cal")
    ter = make_terrain("default", seed=0)
    m = simulate_survey(ter, seed=0, sonar=SonarConfig(n_beams=8), progress=False)
    p = d / "m.npz"
    m.save(p)
    return p, m


def test_holdout_split_and_calibrate_cli(survey, tmp_path, capsys):
    mpath, mission = survey
    from maps.points_io import load_points

    pts = load_points(mpath, prefer="dr")
    train, held, rec = split_holdout_lines(pts, 4)
    assert len(train) + held.sum() == len(pts) and 0 < held.sum() < 0.4 * len(pts)
    assert rec["every"] == 4 and rec["line_ids"] and rec["mission_n_pings"] == mission.n_pings
    assert all(i % 4 == 3 for i in rec["line_ids"])
    out = tmp_path / "h.map"
    assert cli(["train-map", str(mpath), "--mode", "di", "--holdout-lines", "4", "--inducing", "60", "--steps", "40",
                "--no-stopping", "--optimizer", "ngd", "--ngd-lr", "0.3", "--batch", "1000", "--quiet",
                "--out", str(out)]) == 0
    smap = SVGPMap.load(out)
    assert smap.metadata["holdout"]["line_ids"] == rec["line_ids"]
    assert smap.metadata["n_train"] == len(train)
    xy, z, lid, src = heldout_soundings(smap, pts)
    assert src == "held-out survey lines" and len(z) == held.sum() and set(np.unique(lid)) == set(rec["line_ids"])
    cal, report = calibrate_map(smap, xy, z, lid)
    assert report["after"]["n"] == report["before"]["n"] > 0
    # The fit moves the coverage towards the Gaussian's (whatever the short training left)
    assert abs(report["after"]["z_rms"] - 1) <= abs(report["before"]["z_rms"] - 1) + 1e-9
    # A given sounding noise instead of the map's: smaller noise, so a larger variance scale or model error.
    cal_n, rep_n = calibrate_map(smap, xy, z, lid, noise_var_m2=1e-4, model_error="none")
    assert rep_n["noise_var_m2"] == 1e-4 and rep_n["noise_source"] == "given"
    assert cal_n.variance_scale > calibrate_map(smap, xy, z, lid, model_error="none")[0].variance_scale
    with pytest.raises(ValueError, match="noise-var"):
        calibrate_map(smap, xy, z, lid, noise_var_m2=-1.0)
    cal_path = tmp_path / "h_cal.map"
    assert cli(["calibrate-map", str(out), str(mpath), "--out", str(cal_path)]) == 0
    text = capsys.readouterr().out
    assert "before (held-out survey lines)" in text and "after" in text
    cmap = SVGPMap.load(cal_path)
    assert cmap.calibration == cal  # the CLI ran the same calibrate_map on the same files (JSON keeps the floats)
    assert json.loads(json.dumps(cmap.metadata["calibration"]["report"]))["after"]["n"] == report["after"]["n"]
    # Never the input, report-only mode writes nothing, a map without held-out lines is refused.
    # (the CLI turns a ValueError into one line on stderr and exit code 2)
    assert cli(["calibrate-map", str(out), str(mpath), "--out", str(out), "--force"]) == 2
    assert "is the input file" in capsys.readouterr().err
    assert cli(["calibrate-map", str(out), str(mpath), "--no-fit"]) == 0
    assert cli(["calibrate-map", str(out), str(mpath)]) == 2
    assert "--out is required" in capsys.readouterr().err
    plain = tmp_path / "plain.map"
    smap2 = SVGPMap(smap.model, smap.likelihood, {k: v for k, v in smap.metadata.items() if k != "holdout"})
    smap2.save(plain)
    assert cli(["calibrate-map", str(plain), str(mpath), "--out", str(tmp_path / "x.map")]) == 2
    assert "no held-out survey lines" in capsys.readouterr().err and not (tmp_path / "x.map").exists()
    # A points file of soundings the map never saw (here: the held-out lines' own, as CSV) is one "line".
    csv = tmp_path / "held.csv"
    save_points_csv(csv, PointSet(xy=xy, z=z))
    assert cli(["calibrate-map", str(out), str(csv), "--no-fit"]) == 0
    # the same soundings inside the map extent as from the mission (a few lie outside the training box)
    assert f"before (points file): n={report['before']['n']} " in capsys.readouterr().out
    # A points file outside the map: empty overlap.
    far = PointSet(xy=np.array([[1e6, 1e6], [1e6 + 1, 1e6]]), z=np.array([-40.0, -41.0]))
    with pytest.raises(ValueError, match="empty overlap"):
        calibrate_map(smap, far.xy, far.z)
    # A mission of another length.
    short = tmp_path / "short.npz"
    mission.subset(np.arange(mission.n_pings - 10)).save(short)
    with pytest.raises(ValueError, match="pings"):
        heldout_soundings(smap, load_points(short, prefer="dr"))


def test_holdout_needs_a_mission():
    pts = PointSet(xy=np.random.default_rng(0).uniform(0, 10, (20, 2)), z=np.zeros(20), metadata={"kind": "points"})
    with pytest.raises(ValueError, match="need the mission"):
        split_holdout_lines(pts, 4)


def test_calibration_module_needs_no_torch():
    # The predictors import maps.calibration; it must stay numpy/scipy only (no cycle, no torch cost).
    import maps.calibration as mc

    assert "torch" not in vars(mc) and "gpytorch" not in vars(mc)
    assert isinstance(torch.__version__, str)
