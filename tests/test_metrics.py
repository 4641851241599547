"""Tests for maps.metrics on synthetic cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from auvgp_env.sim.terrain import Terrain
from maps.ground_truth import GroundTruthPredictor
from maps.metrics import (
    consistency_error,
    evaluate_on_grid,
    grid_points,
    matched_consistency_error,
    mean_ci95,
    posterior_point_cloud,
    posterior_point_cloud_at,
    rmse,
    trace_kss,
)
from maps.svgp_map import SVGPMap
from maps.svgp_model import make_model


def _cloud(n: int = 20000, seed: int = 0, extent: float = 100.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, extent, (n, 2))
    return np.c_[xy, -30 + np.sin(xy[:, 0] / 10)]


# ----------------------------------------------------------------------------- consistency error
def test_consistency_identical_sets_is_zero() -> None:
    a = _cloud()
    r = consistency_error([a, a.copy()], extent=(0, 100, 0, 100), shape=(50, 50))
    # Every drawn point has itself in the other set: nearest-neighbour distance exactly 0.
    assert r.rms == 0.0 and r.n_valid > 2400 and r.error_map.shape == (50, 50)


def test_consistency_constant_offset_same_xy() -> None:
    a = _cloud()
    b = a.copy()
    b[:, 2] += 0.5
    r = consistency_error([a, b], extent=(0, 100, 0, 100), shape=(50, 50))
    # The twin point is 0.5 m away; a horizontally close neighbour on the gently sloping
    # surface can be nearer by at most a few mm at this density.
    assert 0.49 < r.rms <= 0.5
    assert np.nanmax(r.error_map) <= 0.5 + 1e-12


def test_consistency_grid_vs_plane_known_answer() -> None:
    """Two horizontal planes 2 m apart sampled densely: NN distance → the vertical gap."""
    g = grid_points((0, 50, 0, 50), (200, 200)).reshape(-1, 2)
    a = np.c_[g, np.full(len(g), -20.0)]
    h = grid_points((0, 50, 0, 50), (25, 25)).reshape(-1, 2)
    b = np.c_[h, np.full(len(h), -22.0)]
    r = consistency_error([a, b], extent=(0, 50, 0, 50), shape=(25, 25), rng=1)
    # From an a-point, the nearest b-point is ≤ one b-spacing·√2/2 = 1.41 m away horizontally:
    # distance in [2, √(4 + 2)]. From the b-point, the a-point right above is 2.0 m away (the
    # fine grid has a point within 0.18 m horizontally). The max over the two is ≥ 2.
    assert np.all(r.error_map >= 2.0 - 1e-12)
    assert r.rms <= np.sqrt(4 + 2.0) + 1e-9


def test_consistency_error_map_localises_a_bump() -> None:
    a = _cloud(seed=1)
    b = a.copy()
    bump = (np.abs(b[:, 0] - 75) < 5) & (np.abs(b[:, 1] - 25) < 5)
    b[bump, 2] += 3.0
    r = consistency_error([a, b], extent=(0, 100, 0, 100), shape=(20, 20))
    # 5 m cells: the bump fills cell (row 4, col 14) and half-fills its neighbours; far cells agree.
    assert r.error_map[4, 14] > 2.5
    assert np.nanmax(np.abs(r.error_map[12:, :8])) == 0.0
    assert np.unravel_index(np.nanargmax(r.error_map), r.error_map.shape) in {(4, 14), (4, 15), (5, 14), (5, 15)}


def test_consistency_undefined_cells_and_fallback() -> None:
    a = np.array([[1.0, 1.0, -10.0], [9.0, 9.0, -10.0], [9.5, 1.0, -10.0]])
    b = np.array([[1.2, 1.1, -10.0], [5.5, 9.0, -40.0]])
    r = consistency_error([a, b], extent=(0, 10, 0, 10), shape=(10, 10), n_samples=3)
    # Cell (1,1): a-point vs b at 0.22 m; cell (9, 5) has b far below with a's point 3.5 m
    # away horizontally — outside the 3×3 neighbourhood, so that cell cannot be compared.
    assert r.error_map[1, 1] == pytest.approx(np.hypot(0.2, 0.1))
    assert np.isnan(r.error_map[9, 5]) and np.isnan(r.error_map[5, 5])
    # a's point at (9.5, 1) has b's nearest point (1.2, 1.1) far away and outside its
    # neighbourhood; b is absent there, so no comparison and no fallback for it.
    assert np.isnan(r.error_map[1, 9])
    # Fallback: b has a near point outside the neighbourhood and a far one inside it.
    a = np.array([[5.0, 5.0, 0.0]])
    b = np.array([[6.5, 5.0, -30.0], [8.0, 5.0, 0.0]])
    r = consistency_error([a, b], extent=(0, 10, 0, 10), shape=(10, 10), n_samples=1)
    # Global NN of a is (8,5,0) at 3 m, outside the 3×3 cells of a's cell → redo inside: 30.04 m.
    assert r.n_fallback >= 1
    assert r.error_map[5, 5] == pytest.approx(np.hypot(1.5, 30.0))


def test_consistency_deterministic_and_validation() -> None:
    a = _cloud(3000, seed=2)
    b = a + np.random.default_rng(0).normal(0, 0.2, a.shape)
    r1 = consistency_error([a, b], shape=(30, 30), rng=5)
    r2 = consistency_error([a, b], shape=(30, 30), rng=np.random.default_rng(5))
    assert r1.rms == r2.rms
    np.testing.assert_array_equal(r1.error_map, r2.error_map)
    with pytest.raises(ValueError, match="at least 2"):
        consistency_error([a])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        consistency_error([a[:, :2], b])
    with pytest.raises(ValueError, match="extent"):
        consistency_error([a, b], extent=(1, 0, 0, 1))


# ----------------------------------------------------------------------------- rmse / CI
def test_rmse_known() -> None:
    assert rmse([1, 2, 3], [1, 2, 5]) == pytest.approx(np.sqrt(4 / 3))
    assert rmse([1, 2, np.nan], [2, 2, 0]) == pytest.approx(np.sqrt(0.5))
    assert rmse([1, 2, 3], [0, 0, 0], mask=[True, False, False]) == 1.0
    assert np.isnan(rmse([np.nan], [1.0]))
    with pytest.raises(ValueError, match="same shape"):
        rmse([1, 2], [1, 2, 3])


def test_mean_ci95_known() -> None:
    m, h = mean_ci95([1.0, 2.0, 3.0, 4.0])
    # t_{0.975,3} = 3.182446; s = 1.290994; h = t s / 2.
    assert m == 2.5 and h == pytest.approx(3.182446305 * 1.290994449 / 2, rel=1e-8)
    assert mean_ci95([5.0])[0] == 5.0 and np.isnan(mean_ci95([5.0])[1])
    assert np.isnan(mean_ci95([])[0])


@given(st.lists(st.floats(-1e3, 1e3), min_size=2, max_size=40))
def test_mean_ci95_matches_scipy(vals) -> None:
    m, h = mean_ci95(vals)
    v = np.asarray(vals)
    lo, hi = stats.t.interval(0.95, len(v) - 1, loc=v.mean(), scale=stats.sem(v)) if v.std() > 0 else (m, m)
    assert m == pytest.approx(v.mean(), abs=1e-9)
    assert h == pytest.approx((hi - lo) / 2, rel=1e-6, abs=1e-9)


def test_ci_coverage() -> None:
    """Student-t 95 % intervals cover the true mean ≈ 95 % of the time (n = 5 samples)."""
    rng = np.random.default_rng(0)
    hits = 0
    for _ in range(2000):
        m, h = mean_ci95(rng.normal(1.0, 2.0, 5))
        hits += abs(m - 1.0) <= h
    # Binomial(2000, 0.95) has sd ≈ 0.5 %: accept 93.5–96.5 %.
    assert 0.935 < hits / 2000 < 0.965


# ----------------------------------------------------------------------------- Tr(K_ss) and grids
def test_trace_kss() -> None:
    Z = torch.tensor(np.random.default_rng(0).uniform(0, 10, (25, 2)))
    model, lik = make_model(Z, nu=0.5)
    model.cov.outputscale = 3.0
    model.variational_strategy.variational_params_initialized.fill_(1)
    with torch.no_grad():
        model.variational_strategy._variational_distribution.chol_variational_covar.copy_(
            torch.eye(25, dtype=torch.float64)
        )
    m = SVGPMap(model, lik, {})
    # Stationary kernel: k(z, z) = σ² for each of the S inducing points.
    assert trace_kss(m) == pytest.approx(25 * 3.0, rel=1e-12)
    # q(u) = prior (whitened S_q = I): the posterior trace is Tr(K_ZZ + jitter I) = S(σ² + j).
    assert trace_kss(m, posterior=True) == pytest.approx(25 * (3.0 + 1e-6), rel=1e-9)


def test_grid_points_and_evaluate() -> None:
    g = grid_points((0, 10, 0, 20), (2, 5))
    assert g.shape == (2, 5, 2)
    np.testing.assert_allclose(g[0, :, 0], [1, 3, 5, 7, 9])
    np.testing.assert_allclose(g[:, 0, 1], [5, 15])
    x = np.arange(0.0, 51.0)
    X, Y = np.meshgrid(x, x)
    t = Terrain(-20 + 0.1 * X + 0.2 * Y, x, x)
    gt = GroundTruthPredictor(t, variance=0.5)
    xy, mean, var = evaluate_on_grid(gt, shape=(10, 10))
    np.testing.assert_allclose(mean, -20 + 0.1 * xy[..., 0] + 0.2 * xy[..., 1], atol=1e-12)
    assert np.all(var == 0.5)
    pc = posterior_point_cloud(gt, shape=(100, 100))
    assert pc.shape == (10000, 3)
    # The oracle's own point cloud is consistent with the terrain sampled at the same points.
    r = consistency_error([pc, pc.copy()], extent=gt.extent)
    assert r.rms == 0.0
    with pytest.raises(ValueError, match="extent"):
        grid_points((0, 0, 0, 1))


# ----------------------------------------------------------------------------- matched sampling
def _seabed(slope_x: float = 0.0, bumps: bool = True) -> Terrain:
    """A 200 m × 200 m seabed on a 1 m grid: tilted plane (+ smooth bumps)."""
    x = np.arange(0.0, 201.0)
    X, Y = np.meshgrid(x, x)
    z = -40.0 + slope_x * X + (3.0 * np.sin(X / 25.0) * np.cos(Y / 30.0) if bumps else 0.0)
    return Terrain(z, x, x)


def _soundings(t: Terrain, n: int = 40000, seed: int = 0) -> np.ndarray:
    """Dense GT soundings lying exactly on the seabed ``t`` (no range noise)."""
    xy = np.random.default_rng(seed).uniform(0.0, 200.0, (n, 2))
    return np.c_[xy, t.height(xy[:, 0], xy[:, 1])]


def test_matched_true_seabed_scores_zero_while_grid_sampling_has_a_floor() -> None:
    t = _seabed()
    gt = _soundings(t)
    oracle = GroundTruthPredictor(t)
    pc = posterior_point_cloud_at(oracle, gt)
    assert pc.shape == gt.shape
    np.testing.assert_array_equal(pc[:, :2], gt[:, :2])  # co-located with the soundings, row by row
    m = matched_consistency_error(oracle, gt, extent=(0, 200, 0, 200), shape=(20, 20))
    # Every sounding has its own twin in the map cloud: each nearest-neighbour distance is 0 exactly.
    assert m.rms == 0.0 and m.n_valid == 400
    # The paper's grid sampling of the *same* perfect map: one point per 10 m cell, so the
    # distances carry the horizontal spacing (≈ half a cell and more on the bumps): a floor > 1 m.
    grid = consistency_error([gt, posterior_point_cloud(oracle, (0, 200, 0, 200), (20, 20))],
                             extent=(0, 200, 0, 200), shape=(20, 20))
    assert grid.rms > 1.0


@pytest.mark.parametrize("c", [0.05, -0.2, 0.5])
def test_matched_constant_offset_scores_about_c(c: float) -> None:
    slope = 0.1
    t = _seabed(slope_x=slope, bumps=False)
    gt = _soundings(t, seed=1)
    x = np.arange(0.0, 201.0)
    shifted = GroundTruthPredictor(Terrain(t.z + c, x, x))
    r = matched_consistency_error(shifted, gt, extent=(0, 200, 0, 200), shape=(20, 20))
    # Upper bound: each sounding's twin is |c| away. Lower bound: on a plane of slope s every point
    # of the shifted plane is at least |c| cos(atan s) = |c| / √(1 + s²) away (0.995 |c| here).
    lo = abs(c) / np.sqrt(1 + slope**2)
    assert lo - 1e-9 <= r.rms <= abs(c) + 1e-9
    assert np.nanmin(r.error_map) >= lo - 1e-9 and np.nanmax(r.error_map) <= abs(c) + 1e-9


@pytest.mark.portability
def test_matched_uses_an_svgp_maps_compiled_predictor() -> None:
    Z = torch.tensor(np.random.default_rng(0).uniform(0, 10, (9, 2)))
    model, lik = make_model(Z, nu=0.5)
    m = SVGPMap(model, lik, {"extent": [0.0, 10.0, 0.0, 10.0]})
    pts = np.random.default_rng(1).uniform(0, 10, (50, 3))
    pc = posterior_point_cloud_at(m, pts, chunk_size=7)  # several chunks
    want = m.compiled().predict(pts[:, :2])[0]
    # Same exact predictor, but chunks of 7 vs one call of 50 (and predict vs predict_mean) may round the
    # k @ alpha products differently per CPU's BLAS kernel: 1e-12 m is far below any map effect.
    np.testing.assert_allclose(pc[:, 2], want, rtol=0, atol=1e-12)
    one = posterior_point_cloud_at(m, pts[:, :2])  # (N, 2) input too, default chunk
    np.testing.assert_array_equal(one[:, :2], pc[:, :2])  # x, y are copied through
    # The default chunk vs chunks of 7: two blockings of one BLAS product can differ in the last bits per CPU
    # kernel (seen on AMD), so not bitwise; 1e-12 m is far below any map effect.
    np.testing.assert_allclose(one[:, 2], pc[:, 2], rtol=0, atol=1e-12)


def test_matched_bad_input_is_a_clear_error() -> None:
    gt = _soundings(_seabed(), n=100)
    oracle = GroundTruthPredictor(_seabed())
    with pytest.raises(ValueError, match=r"\(N, 2\).*\(N, 3\)"):
        posterior_point_cloud_at(oracle, gt[:, :1])
    with pytest.raises(ValueError, match="shape"):
        posterior_point_cloud_at(oracle, gt.reshape(-1))
    with pytest.raises(ValueError, match="dtype"):
        posterior_point_cloud_at(oracle, gt.astype(str))
    with pytest.raises(ValueError, match="chunk_size"):
        posterior_point_cloud_at(oracle, gt, chunk_size=0)
    with pytest.raises(ValueError, match="predictor"):
        posterior_point_cloud_at(object(), gt)
    with pytest.raises(ValueError, match=r"gt_points.*\(N, 3\)"):
        matched_consistency_error(oracle, gt[:, :2])
    # Non-finite soundings keep their row (z = NaN) and are ignored by the metric.
    bad = gt.copy()
    bad[3, 0] = np.nan
    pc = posterior_point_cloud_at(oracle, bad)
    assert pc.shape == bad.shape and np.isnan(pc[3, 2]) and np.isfinite(np.delete(pc, 3, axis=0)).all()
    assert matched_consistency_error(oracle, bad, extent=(0, 200, 0, 200), shape=(5, 5)).rms == 0.0
