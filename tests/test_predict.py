"""Tests for maps.compiled, maps.raster and maps.ground_truth: compiled and raster predictors against GPyTorch, the oracle, bad input."""

from __future__ import annotations

import gpytorch
import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from auvgp_env.sim.terrain import Terrain
from maps.compiled import CompiledPredictor
from maps.ground_truth import GroundTruthPredictor
from maps.predictor import MapPredictor, as_queries
from maps.raster import RasterPredictor
from maps.svgp_map import SVGPMap
from maps.svgp_model import init_hyperparameters, make_model

# Agreement with GPyTorch's own predictive in float64 (the requirement): 1e-5 m on the
# mean and 1e-5 relative on the variance. The compiled path uses the same jitter and Cholesky,
# so the observed gap is round-off (≈1e-12); the bound leaves room for BLAS/ill-conditioning.
MEAN_TOL_M = 1e-5
VAR_RTOL = 1e-5


def _train(nu: float, ard: bool = True, S: int = 60, steps: int = 40, seed: int = 0) -> SVGPMap:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    n = 1500
    xy = torch.tensor(rng.uniform(0.0, 150.0, (n, 2)))
    z = -40 + 4 * torch.sin(xy[:, 0] / 18) + 2 * torch.cos(xy[:, 1] / 23) + 0.05 * torch.randn(n, dtype=torch.float64)
    model, lik = make_model(xy[rng.choice(n, S, replace=False)], nu=nu, ard=ard)
    init_hyperparameters(model, lik, xy, z)
    opt = torch.optim.Adam(list(model.parameters()) + list(lik.parameters()), lr=0.05)
    elbo = gpytorch.mlls.VariationalELBO(lik, model, num_data=n)
    model.train()
    lik.train()
    for _ in range(steps):
        idx = torch.randint(0, n, (256,))
        opt.zero_grad()
        (-elbo(model(xy[idx]), z[idx])).backward()
        opt.step()
    return SVGPMap(model, lik, {"extent": [0.0, 150.0, 0.0, 150.0]})


@pytest.fixture(scope="module")
def maps_by_nu() -> dict[float, SVGPMap]:
    return {nu: _train(nu, seed=int(nu * 2)) for nu in (0.5, 1.5, 2.5)}


@pytest.fixture(scope="module")
def queries() -> np.ndarray:
    # Inside, near and well outside the extent (the GP reverts to the prior far away).
    return np.random.default_rng(3).uniform(-60.0, 210.0, (1500, 2))


# ----------------------------------------------------------------------------- compiled
@pytest.mark.parametrize("nu", [0.5, 1.5, 2.5])
@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_compiled_matches_gpytorch(maps_by_nu, queries, nu, backend) -> None:
    m = maps_by_nu[nu]
    ref_m, ref_v = m.predict(queries)
    comp = m.compiled(backend=backend, chunk_size=333)  # odd chunk: exercises the chunk seams
    assert isinstance(comp, MapPredictor)
    mean, var = comp.predict(queries)
    assert np.max(np.abs(mean - ref_m)) < MEAN_TOL_M
    assert np.max(np.abs(var / ref_v - 1.0)) < VAR_RTOL
    ref_mn, ref_vn = m.predict(queries, include_noise=True)
    mean_n, var_n = comp.predict(queries, include_noise=True)
    assert np.max(np.abs(var_n / ref_vn - 1.0)) < VAR_RTOL
    np.testing.assert_array_equal(mean_n, mean)  # the noise only enters the variance: same mean computation
    # Mean-only fast path gives the same mean.
    np.testing.assert_allclose(comp.predict_mean(queries), mean, rtol=0, atol=1e-12)


def test_compiled_isotropic_kernel() -> None:
    m = _train(1.5, ard=False, S=30, steps=20, seed=7)
    q = np.random.default_rng(0).uniform(0, 150, (300, 2))
    ref_m, ref_v = m.predict(q)
    mean, var = m.compiled().predict(q)
    assert np.max(np.abs(mean - ref_m)) < MEAN_TOL_M and np.max(np.abs(var / ref_v - 1)) < VAR_RTOL


def test_compiled_ill_conditioned_inducing_points() -> None:
    """Near-duplicate inducing points: only GPyTorch's jitter keeps K_ZZ factorable; we must match it."""
    rng = np.random.default_rng(1)
    Z = rng.uniform(0, 50, (40, 2))
    Z[20:] = Z[:20] + 1e-4  # pairs 0.1 mm apart
    model, lik = make_model(torch.tensor(Z), nu=2.5)
    init_hyperparameters(model, lik, torch.tensor(Z), torch.tensor(-20.0 + rng.normal(0, 1, 40)))
    with torch.no_grad():
        vd = model.variational_strategy._variational_distribution
        vd.variational_mean.copy_(torch.tensor(rng.normal(0, 1, 40)))
        vd.chol_variational_covar.copy_(torch.eye(40, dtype=torch.float64) * 0.3)
    model.variational_strategy.variational_params_initialized.fill_(1)
    m = SVGPMap(model, lik, {})
    q = rng.uniform(-5, 55, (500, 2))
    ref_m, ref_v = m.predict(q)
    mean, var = m.compiled().predict(q)
    # K_ZZ has condition number ~1/jitter here, so round-off is amplified; still far inside 1e-5.
    assert np.max(np.abs(mean - ref_m)) < MEAN_TOL_M
    assert np.max(np.abs(var / ref_v - 1.0)) < VAR_RTOL


def _near_duplicate_map(S: int, nu: float, sep_m: float, seed: int = 1) -> SVGPMap:
    """Pairs of inducing points ``sep_m`` apart: K_ZZ (and so M) has condition number ~1/jitter."""
    rng = np.random.default_rng(seed)
    Z = rng.uniform(0, 50, (S, 2))
    Z[S // 2 :] = Z[: S // 2] + sep_m
    model, lik = make_model(torch.tensor(Z), nu=nu)
    init_hyperparameters(model, lik, torch.tensor(Z), torch.tensor(-20.0 + rng.normal(0, 1, S)))
    with torch.no_grad():
        vd = model.variational_strategy._variational_distribution
        vd.variational_mean.copy_(torch.tensor(rng.normal(0, 1, S)))
        vd.chol_variational_covar.copy_(torch.eye(S, dtype=torch.float64) * 0.3)
    model.variational_strategy.variational_params_initialized.fill_(1)
    return SVGPMap(model, lik, {"extent": [0.0, 50.0, 0.0, 50.0]})


def test_ldl_factor_reconstructs_middle_term(maps_by_nu) -> None:
    """P T diag(λ) Tᵀ Pᵀ = σ⁴ M, T is lower triangular but for one entry above each 2 × 2 pivot."""
    from maps.compiled import _factorise_middle

    comp = maps_by_nu[1.5].compiled()
    Ms = comp.outputscale**2 * comp.M
    perm, T, lam = _factorise_middle(Ms)
    assert sorted(perm.tolist()) == list(range(Ms.shape[0]))
    # Backward-stable factorisation: reconstruction error is round-off relative to ‖M‖.
    assert np.max(np.abs((T * lam) @ T.T - Ms[np.ix_(perm, perm)])) < 1e-10 * np.max(np.abs(Ms))
    assert np.all(np.triu(T, 2) == 0.0)
    above = np.diag(T, 1)
    # Rotated pairs never overlap: a nonzero above the diagonal at (c − 1, c) leaves (c, c + 1) empty.
    nz = np.flatnonzero(above != 0)
    assert np.all(np.diff(nz) >= 2)


@pytest.mark.portability
@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_ldl_form_equals_dense_form(maps_by_nu, queries, backend) -> None:
    """The factorised variance term (n·S² flops) equals the dense one (2·n·S²) to round-off."""
    m = maps_by_nu[2.5]
    comp = m.compiled(backend=backend, chunk_size=257)
    assert comp.variance_form == "ldl" and comp.ldl_check_rel < 1e-10
    mean, var = comp.predict(queries)
    dense = m.compiled(backend=backend, chunk_size=1000)
    dense._use_dense_form()
    dmean, dvar = dense.predict(queries)
    # Both are float64 round-off of the same quantity (≈1e-13 observed); 1e-9 leaves margin.
    assert np.max(np.abs(mean - dmean)) < 1e-9
    assert np.max(np.abs(var / dvar - 1.0)) < 1e-9
    # predict_mean takes the O(S) path (a matrix-vector product instead of the GEMM's extra column).
    assert np.max(np.abs(comp.predict_mean(queries) - mean)) < 1e-9


@pytest.mark.parametrize("nu,sep", [(0.5, 1e-4), (1.5, 1e-5), (2.5, 1e-3)])
def test_ldl_on_ill_conditioned_maps_matches_gpytorch(nu, sep) -> None:
    """Near-duplicate inducing points (‖M‖ ~ 1/jitter): the factorised form (or its dense
    fallback, chosen by the build-time self-check) still agrees with GPyTorch within 1e-5."""
    m = _near_duplicate_map(120, nu, sep)
    q = np.random.default_rng(7).uniform(-5.0, 55.0, (600, 2))
    ref_m, ref_v = m.predict(q)
    comp = m.compiled(chunk_size=100)
    assert comp.variance_form in ("ldl", "dense")
    assert (comp.variance_form == "ldl") == (comp.ldl_check_rel <= 1e-7)
    mean, var = comp.predict(q)
    assert np.max(np.abs(mean - ref_m)) < MEAN_TOL_M
    assert np.max(np.abs(var / ref_v - 1.0)) < VAR_RTOL
    # Either form regardless of the check (factorised: measured ≤ 4e-8 on such maps; a zero
    # tolerance forces the dense fallback).
    import maps.compiled as mp

    old = mp._LDL_CHECK_RTOL
    try:
        for tol, form in ((np.inf, "ldl"), (0.0, "dense")):
            mp._LDL_CHECK_RTOL = tol
            forced = m.compiled(chunk_size=100)
            assert forced.variance_form == form
            fm, fv = forced.predict(q)
            assert np.max(np.abs(fm - ref_m)) < MEAN_TOL_M
            assert np.max(np.abs(fv / ref_v - 1.0)) < VAR_RTOL
    finally:
        mp._LDL_CHECK_RTOL = old


@pytest.mark.parametrize("nu", [0.5, 1.5, 2.5])
def test_kernel_rows_match_reference_matern(nu) -> None:
    """The buffered in-place kernels (numpy and torch) equal the plain Matérn formula."""
    from maps.compiled import _kernel_rows_numpy, _kernel_rows_torch, _matern

    rng = np.random.default_rng(11)
    q = rng.normal(0, 3, (37, 2))
    z = rng.normal(0, 3, (53, 2))
    z[0] = q[0]  # r = 0 exactly
    r = np.sqrt(((q[:, None, :] - z[None, :, :]) ** 2).sum(-1))
    ref = _matern(r, nu)
    k, w = np.empty((37, 53)), np.empty((37, 53))
    out = _kernel_rows_numpy(q, z[None, :, 0], z[None, :, 1], nu, k, w)
    assert np.max(np.abs(out - ref)) < 1e-15  # same operations up to reassociation
    kt, wt = torch.empty(37, 53, dtype=torch.float64), torch.empty(37, 53, dtype=torch.float64)
    zt = torch.from_numpy(z)
    out_t = _kernel_rows_torch(torch.from_numpy(q), zt[None, :, 0], zt[None, :, 1], nu, kt, wt)
    assert np.max(np.abs(out_t.numpy() - ref)) < 1e-15
    assert out[0, 0] == 1.0


def test_compiled_untrained_model_matches_gpytorch() -> None:
    """A fresh model: GPyTorch initialises q(u) on its first call; the compiled path must agree."""
    Z = torch.tensor(np.random.default_rng(4).uniform(0, 80, (30, 2)))
    model, lik = make_model(Z, nu=1.5)
    init_hyperparameters(model, lik, Z, torch.linspace(-30, -20, 30))
    m = SVGPMap(model, lik, {})
    comp = m.compiled()  # first: triggers GPyTorch's initialisation
    q = np.random.default_rng(5).uniform(0, 80, (200, 2))
    ref_m, ref_v = m.predict(q)
    mean, var = comp.predict(q)
    assert np.max(np.abs(mean - ref_m)) < MEAN_TOL_M and np.max(np.abs(var / ref_v - 1)) < VAR_RTOL


def test_compiled_float32_error_is_measured(maps_by_nu, queries) -> None:
    m = maps_by_nu[0.5]
    ref_m, ref_v = m.predict(queries)
    comp = m.compiled(dtype=np.float32)
    mean, var = comp.predict(queries)
    assert mean.dtype == np.float64
    # Measured on the paper's kernel (ν = 0.5): float32 stays within 1e-4 m / 1e-3 relative.
    assert np.max(np.abs(mean - ref_m)) < 1e-4
    assert np.max(np.abs(var / ref_v - 1)) < 1e-3
    err = comp.float32_error
    assert err is not None and err["mean_abs_m"] < 1e-4 and err["var_rel"] < 1e-3
    assert m.compiled().float32_error is None


def test_compiled_counts_and_nan(maps_by_nu) -> None:
    comp = maps_by_nu[0.5].compiled()
    q = np.array([[10.0, 10.0], [np.nan, 1.0], [500.0, 10.0], [1.0, np.inf]])
    mean, var = comp.predict(q)
    assert np.isfinite(mean[[0, 2]]).all() and np.isnan(mean[[1, 3]]).all() and np.isnan(var[[1, 3]]).all()
    assert (comp.n_queries, comp.n_nan, comp.n_outside) == (4, 2, 1)
    # Far from every inducing point the posterior is the prior: constant mean, σ² (+ jitter).
    far_m, far_v = comp.predict([[1e6, 1e6]])
    assert abs(far_m[0] - comp.constant_mean) < 1e-9
    assert abs(far_v[0] - (comp.outputscale + comp.jitter)) < 1e-9
    comp.reset_counters()
    assert comp.n_queries == 0


def test_compiled_empty_and_validation(maps_by_nu) -> None:
    comp = maps_by_nu[0.5].compiled()
    mean, var = comp.predict(np.zeros((0, 2)))
    assert mean.shape == (0,) and var.shape == (0,)
    mean, var = comp.predict([3.0, 4.0])  # a single point (2,) → scalar-shaped output
    assert mean.shape == () and np.isfinite(mean)
    with pytest.raises(ValueError, match="float64 or float32"):
        maps_by_nu[0.5].compiled(dtype=np.int32)
    with pytest.raises(ValueError, match="backend"):
        maps_by_nu[0.5].compiled(backend="cuda")


@pytest.mark.parametrize(
    "bad, msg",
    [
        (np.zeros((3, 3)), r"\(\.\.\., 2\)"),
        (np.zeros(()), r"\(\.\.\., 2\)"),
        (np.zeros((3, 2), dtype=np.complex128), "complex"),
        (np.array([["a", "b"]]), "numeric"),
        (np.array([[1, 2]], dtype=object), "numeric"),
        ([[1.0, 2.0], [3.0]], "numeric"),
        (np.zeros((2, 2), dtype=bool), "numeric"),
    ],
)
def test_bad_queries_raise(maps_by_nu, bad, msg) -> None:
    with pytest.raises(ValueError, match=msg):
        as_queries(bad)
    with pytest.raises(ValueError, match=msg):
        maps_by_nu[0.5].compiled().predict(bad)


@given(
    shape=st.lists(st.integers(0, 4), min_size=0, max_size=3),
    scale=st.floats(1.0, 1e5),
)
def test_compiled_any_leading_shape(maps_by_nu, shape, scale) -> None:
    comp = maps_by_nu[1.5].compiled()
    q = np.random.default_rng(len(shape)).uniform(-scale, scale, tuple(shape) + (2,))
    mean, var = comp.predict(q)
    assert mean.shape == tuple(shape) and var.shape == tuple(shape)
    assert np.all(np.isfinite(mean)) and np.all(var > 0)
    # Never above the prior variance (+ jitter): conditioning on data only removes variance.
    assert np.all(var <= comp.outputscale + comp.jitter + 1e-9)


# ----------------------------------------------------------------------------- raster
def test_raster_nodes_exact_and_between_close(maps_by_nu) -> None:
    m = maps_by_nu[0.5]
    comp = m.compiled()
    ras = m.raster(resolution_m=2.0, margin_m=10.0)
    assert isinstance(ras, MapPredictor)
    gx, gy = np.meshgrid(ras.x[::7], ras.y[::5])
    nodes = np.stack([gx, gy], -1)
    rm, rv = ras.predict(nodes)
    cm, cv = comp.predict(nodes)
    # At the grid nodes bilinear interpolation returns the node values: round-off only.
    np.testing.assert_allclose(rm, cm, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rv, cv, rtol=1e-9)
    q = np.random.default_rng(0).uniform(0, 150, (2000, 2))
    rm, rv = ras.predict(q)
    cm, cv = comp.predict(q)
    # ν = 0.5: the posterior mean has cusps at the inducing points (the exponential kernel is not
    # differentiable at r = 0), where bilinear 2 m cells err by decimetres; elsewhere it is smooth,
    # so the RMS error over the area stays at centimetres.
    d = rm - cm
    assert np.max(np.abs(d)) < 0.5 and np.sqrt(np.mean(d * d)) < 0.03
    rel = rv / cv - 1  # the variance has the same cusps (sharp dips at the inducing points)
    assert np.sqrt(np.mean(rel * rel)) < 0.05
    assert ras.n_outside == 0 and ras.n_queries == nodes[..., 0].size + 2000


def test_raster_converges_with_resolution(maps_by_nu) -> None:
    m = maps_by_nu[2.5]
    comp = m.compiled()
    q = np.random.default_rng(1).uniform(0, 150, (3000, 2))
    cm, _ = comp.predict(q)
    errs = [np.max(np.abs(RasterPredictor(comp, resolution_m=r).predict(q)[0] - cm)) for r in (8.0, 4.0, 2.0)]
    # Bilinear interpolation of a smooth (ν = 2.5) field: error falls ~4× per halving; ask for 2×.
    assert errs[1] < errs[0] / 2 and errs[2] < errs[1] / 2


def test_raster_outside_prior_and_counts(maps_by_nu) -> None:
    m = maps_by_nu[0.5]
    ras = m.raster(resolution_m=5.0, margin_m=5.0)
    q = np.array([[50.0, 50.0], [-20.0, 50.0], [50.0, 400.0], [np.nan, 0.0]])
    mean, var = ras.predict(q)
    assert mean[1] == ras.prior_mean == m.constant_mean and var[1] == ras.prior_variance == m.outputscale
    assert mean[2] == m.constant_mean and np.isnan(mean[3]) and np.isnan(var[3])
    assert (ras.n_queries, ras.n_outside, ras.n_nan) == (4, 2, 1)
    _, var_n = ras.predict(q, include_noise=True)
    np.testing.assert_allclose(var_n[:3] - var[:3], m.noise, rtol=0, atol=1e-12)
    # The margin is covered: a query 4 m outside the extent is answered from data.
    ras.reset_counters()
    ras.predict([[-4.0, 60.0]])
    assert ras.n_outside == 0


@given(res=st.floats(3.0, 40.0), margin=st.floats(0.0, 30.0))
def test_raster_grid_covers_extent_plus_margin(maps_by_nu, res, margin) -> None:
    ras = RasterPredictor(_compiled_05(maps_by_nu), resolution_m=res, margin_m=margin)
    x0, x1, y0, y1 = ras.extent
    assert ras.x[0] == x0 - margin and ras.x[-1] >= x1 + margin - 1e-9 and ras.x[-2] < x1 + margin
    assert ras.y[0] == y0 - margin and ras.y[-1] >= y1 + margin - 1e-9
    q = np.random.default_rng(0).uniform(-100, 250, (500, 2))
    ras.predict(q)
    outside = (q[:, 0] < ras.x[0]) | (q[:, 0] > ras.x[-1]) | (q[:, 1] < ras.y[0]) | (q[:, 1] > ras.y[-1])
    assert ras.n_outside == int(outside.sum())


_COMPILED: dict[int, CompiledPredictor] = {}


def _compiled_05(maps_by_nu) -> CompiledPredictor:
    """One compiled ν = 0.5 predictor shared by the property examples (built once)."""
    key = id(maps_by_nu[0.5])
    if key not in _COMPILED:
        _COMPILED[key] = maps_by_nu[0.5].compiled()
    return _COMPILED[key]


def test_raster_validation(maps_by_nu) -> None:
    m = maps_by_nu[0.5]
    with pytest.raises(ValueError, match="resolution_m"):
        m.raster(resolution_m=0.0)
    with pytest.raises(ValueError, match="margin_m"):
        m.raster(margin_m=-1.0)
    with pytest.raises(ValueError, match="too large"):
        m.raster(resolution_m=0.01)
    with pytest.raises(ValueError, match="SVGPMap or a CompiledPredictor"):
        RasterPredictor(object())


# ----------------------------------------------------------------------------- ground truth
def _terrain() -> Terrain:
    x = np.arange(0.0, 101.0, 1.0)
    X, Y = np.meshgrid(x, x)
    return Terrain(-30.0 + 0.1 * X - 0.05 * Y, x, x, name="plane")


def test_ground_truth_predictor() -> None:
    t = _terrain()
    gt = GroundTruthPredictor(t, variance=0.04, noise=0.01)
    assert isinstance(gt, MapPredictor) and gt.extent == t.extent
    q = np.array([[10.5, 20.25], [200.0, 5.0], [np.nan, 1.0]])
    mean, var = gt.predict(q)
    # A plane is reproduced exactly by bilinear interpolation.
    assert abs(mean[0] - (-30 + 1.05 - 1.0125)) < 1e-12 and var[0] == 0.04
    assert mean[1] == gt.prior_mean and var[1] == gt.prior_variance
    assert np.isnan(mean[2]) and np.isnan(var[2])
    assert (gt.n_queries, gt.n_outside, gt.n_nan) == (3, 1, 1)
    _, vn = gt.predict(q[:1], include_noise=True)
    assert abs(vn[0] - 0.05) < 1e-15
    with pytest.raises(ValueError, match="variance"):
        GroundTruthPredictor(t, variance=-1.0)
    assert isinstance(CompiledPredictor, type)


def test_ground_truth_predictor_over_surveyed_discs_only() -> None:
    """``surveyed``: the truth inside the discs, the prior (as outside the terrain) elsewhere."""
    t = _terrain()
    full = GroundTruthPredictor(t, variance=0.04)
    gt = GroundTruthPredictor(t, variance=0.04, surveyed=[[20.0, 20.0, 10.0], [70.0, 60.0, 5.0]])
    q = np.array([[20.0, 29.9], [26.0, 26.0], [70.0, 64.0], [50.0, 50.0], [200.0, 5.0]])
    inside = np.array([True, True, True, False, False])  # |(6, 6)| = 8.49 < 10; (50, 50) in neither disc
    np.testing.assert_array_equal(gt.in_surveyed(q), inside)
    mean, var = gt.predict(q)
    m_full, _ = full.predict(q)
    np.testing.assert_array_equal(mean[inside], m_full[inside])  # the same bilinear truth
    assert (mean[~inside] == gt.prior_mean).all() and (var[~inside] == gt.prior_variance).all()
    assert (var[inside] == 0.04).all() and (gt.n_queries, gt.n_outside) == (5, 2)
    cov = gt.predict_covariance(q[None, :4])
    np.testing.assert_array_equal(cov[0], np.diag(var[:4]))  # independent errors, diagonal
    for bad in ([], [[1.0, 2.0]], [[1.0, 2.0, 0.0]], [[np.nan, 1.0, 2.0]]):
        with pytest.raises(ValueError, match="surveyed"):
            GroundTruthPredictor(t, surveyed=bad)


def test_ground_truth_prior_correlation_outside_the_discs() -> None:
    """With ``prior_correlation_m`` the prior's errors outside the discs are one field:
    ``prior_variance · exp(-d / ℓ)`` between outside points, nothing across to a disc point."""
    t = _terrain()
    gt = GroundTruthPredictor(t, variance=0.04, surveyed=[[20.0, 20.0, 10.0]], prior_correlation_m=30.0)
    q = np.array([[20.0, 20.0], [60.0, 60.0], [60.0, 90.0], [90.0, 60.0]])  # one in the disc, three out
    cov = gt.predict_covariance(q)
    pv = gt.prior_variance
    want = np.diag([0.04, pv, pv, pv])
    for i, j in ((1, 2), (1, 3), (2, 3)):
        want[i, j] = want[j, i] = pv * np.exp(-np.hypot(*(q[i] - q[j])) / 30.0)
    np.testing.assert_allclose(cov, want, rtol=1e-14, atol=0)
    assert np.linalg.eigvalsh(cov).min() > 0  # an exponential kernel block and a diagonal: PSD
    with pytest.raises(ValueError, match="prior_correlation_m"):
        GroundTruthPredictor(t, surveyed=[[20.0, 20.0, 10.0]], prior_correlation_m=0.0)


def test_ground_truth_correlation_length_of_a_known_field() -> None:
    """cos(2πx/λ) + cos(2πy/λ): the autocorrelation along either axis is (1 + cos(2πL/λ)) / 2, below
    1/e from L = λ · acos(2/e - 1) / 2π = 29.3 m for λ = 100 m (1 m cells, 1.5 m for the finite
    grid's edge terms and the linear interpolation between lags)."""
    x = np.arange(0.0, 401.0, 1.0)
    X, Y = np.meshgrid(x, x)
    t = Terrain(-30.0 + np.cos(2 * np.pi * X / 100.0) + np.cos(2 * np.pi * Y / 100.0), x, x, name="cosines")
    want = 100.0 * np.arccos(2.0 / np.e - 1.0) / (2 * np.pi)
    assert abs(GroundTruthPredictor.correlation_length_m(t) - want) < 1.5


def test_raster_arrays_round_trip_and_checks(maps_by_nu, queries) -> None:
    """RasterPredictor.to_arrays / from_arrays (the raster cache's format, issue 16 defect 1): exact
    round trip, and every damaged field is a ValueError naming it."""
    r = RasterPredictor(maps_by_nu[2.5], resolution_m=7.0, margin_m=3.0)
    a = r.to_arrays()
    back = RasterPredictor.from_arrays(a)
    for inc in (False, True):
        m0, v0 = r.predict(queries, include_noise=inc)
        m1, v1 = back.predict(queries, include_noise=inc)
        assert np.array_equal(m0, m1) and np.array_equal(v0, v1)  # same arrays, same arithmetic: bit-identical
    assert back.shape == r.shape and back.extent == r.extent and back.n_queries == 2 * np.asarray(queries)[..., 0].size
    bad = {
        "mean_grid": (dict(a, mean_grid=np.full_like(a["mean_grid"], np.nan)), "mean_grid"),
        "complex": (dict(a, var_grid=a["var_grid"].astype(complex)), "var_grid"),
        "shape": (dict(a, var_grid=a["var_grid"][:, :-1]), "var_grid"),
        "spacing": (dict(a, x=a["x"] * 1.01), "'x'"),
        "extent": (dict(a, extent=a["extent"][[1, 0, 2, 3]]), "extent"),
        "negative": (dict(a, noise=np.array(-1.0)), "variances"),
        "missing": ({k: v for k, v in a.items() if k != "y"}, "lack"),
    }
    for name, (arrays, match) in bad.items():
        with pytest.raises(ValueError, match=match):
            RasterPredictor.from_arrays(arrays)


def test_device_cpu_is_bit_for_bit_and_cuda_absent_is_clear(maps_by_nu, monkeypatch):
    """device="cpu"/"auto" (no GPU) runs the same code as before: identical numbers; the raster is
    one batched predict_latent over its nodes (same grid, bit for bit); CUDA absent: ValueError."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    m = maps_by_nu[2.5]
    q = np.random.default_rng(5).uniform(-10, 160, (700, 2))
    ref = CompiledPredictor(m).predict_latent(q)
    for dev in ("cpu", "auto", torch.device("cpu")):
        got = CompiledPredictor(m, device=dev).predict_latent(q)
        assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
    r = RasterPredictor(m, resolution_m=5.0, device="auto")
    gx, gy = np.meshgrid(r.x, r.y)
    mu, var = CompiledPredictor(m).predict_latent(np.stack([gx, gy], axis=-1))
    assert np.array_equal(r.mean_grid, mu) and np.array_equal(r.var_grid, var)
    for make in (lambda: CompiledPredictor(m, device="cuda"), lambda: RasterPredictor(m, 5.0, device="cuda")):
        with pytest.raises(ValueError, match="CUDA is not available"):
            make()


@pytest.mark.portability
def test_raster_cache_two_processes_build_the_same_raster(tmp_path, maps_by_nu, monkeypatch):
    """Two processes building the same cached raster at once: both get a verified raster, the cache
    file is complete (the atomic write: the last one wins) and no temporary file is left behind."""
    import subprocess
    import sys

    from auvgp_env.envs.assets import _read_cached_raster, raster_cache_path

    path = tmp_path / "m.map"
    maps_by_nu[1.5].save(path)
    cache = tmp_path / "cache"
    monkeypatch.setenv("AUVGP_CACHE_DIR", str(cache))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    code = ("import sys, numpy as np; from auvgp_env.envs.assets import _cached_raster; "
            "from maps.svgp_map import SVGPMap; p = sys.argv[1]; r = _cached_raster(p, SVGPMap.load(p), 2.0); "
            "print(repr(float(np.sum(r.mean_grid))), repr(float(np.sum(r.var_grid))))")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-2000:] for o in outs]
    assert outs[0][0] == outs[1][0]  # same code and env (OMP_NUM_THREADS=1) in both, or one read the other's file
    files = sorted(f.name for f in cache.iterdir())
    assert len(files) == 1 and files[0].endswith(".npz"), files  # one entry, no .tmp left
    cpath, digest = raster_cache_path(str(path), 2.0)
    r = _read_cached_raster(cpath, digest, 2.0, maps_by_nu[1.5].extent)
    assert r is not None
    fresh = RasterPredictor(maps_by_nu[1.5], 2.0)
    # The cache was built in a child process (OMP_NUM_THREADS=1, the library's default chunks), the fresh
    # grid here with this process's torch/BLAS threads and chunk sizes (2 threads and odd chunks under
    # AUVGP_TEST_PORTABILITY): GEMM/LDL rounding may differ in the last bits per thread count, blocking or
    # CPU kernel; 1e-12 relative (1e-10 m² on cancelling variances) is far below any map effect.
    np.testing.assert_allclose(r.mean_grid, fresh.mean_grid, rtol=1e-12, atol=0)
    np.testing.assert_allclose(r.var_grid, fresh.var_grid, rtol=1e-12, atol=1e-10)


# ----------------------------------------------------------------------------- joint covariance (issue 12)
def _cov_points(seed: int = 5, n: int = 24) -> np.ndarray:
    """A swath-like set of points inside the ν = 0.5 map (0..150 m): close pairs and far ones."""
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.uniform(20.0, 130.0, (n - 4, 2)), [[70.0, 70.0], [70.5, 70.0], [71.0, 70.2], [5.0, 140.0]]])


@pytest.mark.parametrize("nu", [0.5, 2.5])
def test_compiled_covariance_diagonal_symmetry_psd(maps_by_nu, nu) -> None:
    comp = maps_by_nu[nu].compiled()
    xy = _cov_points()
    C = comp.predict_covariance(xy)
    assert C.shape == (xy.shape[0], xy.shape[0])
    # The diagonal is predict_latent's variance: the same formula, dense middle term instead of the
    # LDL form; the two forms agree to ldl_check_rel (≈1e-12 relative) on variances of O(1) m².
    np.testing.assert_allclose(np.diag(C), comp.predict_latent(xy)[1], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(C, C.T)  # symmetrised explicitly for the Cholesky downstream
    # A covariance: PSD up to round-off (the diagonal is O(1) m², so -1e-9 is ~1e9 x eps below).
    assert np.linalg.eigvalsh(C).min() >= -1e-9
    # Any leading shape: a (2, n, 2) batch gives (2, n, n), each the set's own covariance.
    batch = comp.predict_covariance(np.stack([xy, xy[::-1]]))
    np.testing.assert_allclose(batch[0], C, rtol=0, atol=1e-12)
    np.testing.assert_allclose(batch[1], C[::-1, ::-1], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match=r"\(\.\.\., n, 2\)"):
        comp.predict_covariance(np.zeros((4, 3)))


@pytest.mark.parametrize("nu", [0.5, 1.5])
def test_compiled_covariance_matches_gpytorch_posterior(maps_by_nu, nu) -> None:
    """The joint covariance equals GPyTorch's own posterior covariance of the latent f (eval mode)."""
    m = maps_by_nu[nu]
    xy = _cov_points(seed=7)
    m.model.eval()
    try:
        with torch.no_grad(), gpytorch.settings.fast_pred_var(False):
            ref = m.model(torch.as_tensor(xy, dtype=torch.float64)).covariance_matrix.double().numpy()
    finally:
        m.model.train()
    C = m.compiled().predict_covariance(xy)
    # Same jitter and Cholesky as GPyTorch (module docstring of maps.compiled), float64: the gap is
    # round-off (observed ≲1e-12); 1e-8 m² absolute leaves room for BLAS order on O(1) m² entries.
    np.testing.assert_allclose(C, ref, rtol=0, atol=1e-8)


def test_compiled_covariance_applies_the_calibration(maps_by_nu) -> None:
    """s = 2, τ² = 0.3 m², ℓ = 20 m: C_cal = 2 C + 0.3 exp(−d / 20) (maps.calibration), diagonal = predict's."""
    m = maps_by_nu[0.5]
    cal = {"variance_scale": 2.0, "model_error_var_m2": 0.3, "error_correlation_m": 20.0}
    mc = SVGPMap(m.model, m.likelihood, {**m.metadata, "calibration": cal})
    xy = _cov_points()
    C0 = m.compiled().predict_covariance(xy)
    comp = mc.compiled()
    C1 = comp.predict_covariance(xy)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    np.testing.assert_allclose(C1, 2.0 * C0 + 0.3 * np.exp(-d / 20.0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.diag(C1), comp.predict(xy)[1], rtol=0, atol=1e-9)
    # Scale only (no model error): exactly twice the latent covariance.
    m2 = SVGPMap(m.model, m.likelihood, {**m.metadata, "calibration": {"variance_scale": 2.0}})
    np.testing.assert_allclose(m2.compiled().predict_covariance(xy), 2.0 * C0, rtol=1e-14, atol=0)


def test_raster_covariance_delegates_and_attach(maps_by_nu) -> None:
    m = maps_by_nu[0.5]
    xy = _cov_points()
    r = RasterPredictor(m, resolution_m=5.0)
    want = m.compiled().predict_covariance(xy)
    np.testing.assert_allclose(r.predict_covariance(xy), want, rtol=0, atol=1e-12)  # the same float64 maths
    back = RasterPredictor.from_arrays(r.to_arrays())
    assert back.covariance_source is None
    with pytest.raises(ValueError, match="attach_covariance"):
        back.predict_covariance(xy)
    back.attach_covariance(m)  # an SVGPMap: compiled here
    np.testing.assert_allclose(back.predict_covariance(xy), want, rtol=0, atol=1e-12)
    comp = m.compiled()
    back.attach_covariance(comp)  # a CompiledPredictor: used as is
    assert back.covariance_source is comp
    with pytest.raises(ValueError, match="SVGPMap or a CompiledPredictor"):
        back.attach_covariance(object())  # type: ignore[arg-type]


def test_ground_truth_covariance_is_diagonal() -> None:
    gt = GroundTruthPredictor(_terrain(), variance=0.04, noise=0.01)
    xy = np.array([[10.0, 10.0], [10.5, 10.0], [500.0, 5.0]])  # the last outside the terrain
    C = gt.predict_covariance(xy)
    np.testing.assert_array_equal(C, np.diag([0.04, 0.04, gt.prior_variance]))
    assert gt.predict_covariance(np.stack([xy, xy])).shape == (2, 3, 3)
    assert gt.n_queries == 0  # covariance queries are not counted as depth queries
    np.testing.assert_array_equal(GroundTruthPredictor(_terrain()).predict_covariance(xy[:2]), np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"\(\.\.\., n, 2\)"):
        gt.predict_covariance(np.zeros(2))
