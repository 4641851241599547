"""Tests of agents.measurement_model: the GP ping likelihood against a loop reference, masks, subsampling."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from _pf_fakes import FakePredictor, bumpy_terrain, transect
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import norm, uniform
from scipy.stats import t as student_t

from agents.measurement_model import GPMeasurementModel, select_beams
from auvgp_env.sim.geometry import georeference


@pytest.fixture(scope="module")
def world():
    ter = bumpy_terrain(0, size_m=240.0)
    m = transect(ter, start_xy=(60.0, 60.0), n_steps=5, seed=3)
    return ter, m


def _loop_reference(pred, particles, beams, valid, q_var, mount=(0, 0, 0)):
    """One particle and one beam at a time, scipy densities (what the vectorised code must equal)."""
    out = []
    for p in particles:
        s = 0.0
        for b, v in zip(beams, valid):
            if not v:
                continue
            pt = georeference(p, b[None], mount)[0]
            mu, var = pred.predict(pt[:2])
            s += norm.logpdf(pt[2], loc=float(mu), scale=np.sqrt(float(var) + q_var))
        out.append(s)
    return np.array(out)


def test_matches_the_loop_reference(world):
    ter, m = world
    pred = FakePredictor(ter, variance=0.07)
    rng = np.random.default_rng(0)
    parts = m.poses_gt[2] + rng.normal(size=(6, 6)) * [3, 3, 0.1, 0.01, 0.01, 0.05]
    valid = m.valid[2].copy()
    valid[::3] = False
    mm = GPMeasurementModel(pred, measurement_noise_std=0.4, beams_per_ping=None)
    got = mm.log_likelihood(parts, m.beams[2], valid).loglik
    ref = _loop_reference(pred, parts, m.beams[2], valid, 0.16)
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-8)  # same formula, float64 summation order only


def test_mount_offset_is_applied(world):
    ter, m = world
    pred = FakePredictor(ter, 0.05)
    mount = (0.5, -0.2, -0.3)
    parts = m.poses_gt[1] + np.random.default_rng(1).normal(size=(4, 6)) * [2, 2, 0, 0, 0, 0.02]
    mm = GPMeasurementModel(pred, 0.3, mount_xyz=mount, beams_per_ping=None)
    got = mm.log_likelihood(parts, m.beams[1], m.valid[1]).loglik
    np.testing.assert_allclose(got, _loop_reference(pred, parts, m.beams[1], m.valid[1], 0.09, mount), rtol=1e-10)


def test_map_variance_enters_the_likelihood(world):
    ter, m = world
    parts = m.poses_gt[2] + np.array([[0, 0, 0, 0, 0, 0], [4.0, -3.0, 0, 0, 0, 0]])
    lo = GPMeasurementModel(FakePredictor(ter, 0.01), 0.2).log_likelihood(parts, m.beams[2], m.valid[2])
    hi = GPMeasurementModel(FakePredictor(ter, 4.0), 0.2).log_likelihood(parts, m.beams[2], m.valid[2])
    np.testing.assert_allclose(hi.total_var, 4.04, rtol=1e-12)
    np.testing.assert_allclose(lo.map_var, 0.01, rtol=1e-12)
    # A confident map separates the true and the offset pose far more than an uncertain one.
    assert (lo.loglik[0] - lo.loglik[1]) > 10 * (hi.loglik[0] - hi.loglik[1]) > 0


def test_truth_is_the_most_likely_pose(world):
    ter, m = world
    rng = np.random.default_rng(5)
    parts = m.poses_gt[3] + rng.normal(size=(200, 6)) * [8, 8, 0, 0, 0, 0.05]
    parts[0] = m.poses_gt[3]
    ll = GPMeasurementModel(FakePredictor(ter, 0.02), 0.2).log_likelihood(parts, m.beams[3], m.valid[3]).loglik
    assert int(np.argmax(ll)) == 0


def test_invalid_beams_do_not_matter(world):
    ter, m = world
    mm = GPMeasurementModel(FakePredictor(ter, 0.05), 0.3, beams_per_ping=None)
    parts = np.repeat(m.poses_gt[1][None], 3, axis=0)
    valid = m.valid[1].copy()
    valid[10:20] = False
    b = m.beams[1].copy()
    a = mm.log_likelihood(parts, b, valid)
    b[10:20] = np.nan  # garbage in masked beams, and NaN beams even if flagged valid
    valid2 = valid.copy()
    valid2[12] = True
    c = mm.log_likelihood(parts, b, valid2)
    np.testing.assert_array_equal(a.loglik, c.loglik)
    assert a.n_beams == int(valid.sum())


def test_select_beams_spreads_evenly_across_the_swath():
    valid = np.ones(256, bool)
    idx = select_beams(valid, 32)
    assert idx.size == 32 and idx[0] == 0 and idx[-1] == 255
    assert np.ptp(np.diff(idx)) <= 1  # gaps of 8 +- 1 beams
    valid[:100] = False
    idx = select_beams(valid, 32)
    assert idx[0] == 100 and idx[-1] == 255 and np.unique(idx).size == 32
    assert select_beams(valid[:120], 32).size == 20  # fewer valid beams than asked: all of them
    assert select_beams(valid, None).size == 156


def test_subsampled_update_costs_a_fixed_beam_count(world):
    ter, m = world
    pred = FakePredictor(ter, 0.05)
    mm = GPMeasurementModel(pred, 0.3, beams_per_ping=16)
    res = mm.log_likelihood(np.repeat(m.poses_gt[1][None], 5, 0), m.beams[1], m.valid[1])
    assert res.n_beams == 16 and res.residual.shape == (5, 16)
    assert pred.calls == 1  # one batched map query per update


def test_noise_inflation_scales_q(world):
    ter, m = world
    mm = GPMeasurementModel(FakePredictor(ter, 0.0), 0.5)
    res = mm.log_likelihood(m.poses_gt[1][None], m.beams[1], m.valid[1], noise_inflation=4.0)
    np.testing.assert_allclose(res.total_var, 1.0, rtol=1e-12)


def test_off_map_beams(world):
    ter, m = world
    far = m.poses_gt[1].copy()
    far[:2] += 5000.0
    parts = np.stack([m.poses_gt[1], far])
    res = GPMeasurementModel(FakePredictor(ter, 0.05), 0.3).log_likelihood(parts, m.beams[1], m.valid[1])
    assert np.isfinite(res.loglik[0]) and res.loglik[1] == -np.inf
    floor = GPMeasurementModel(FakePredictor(ter, 0.05), 0.3, offmap_beam_loglik=-50.0)
    res = floor.log_likelihood(parts, m.beams[1], m.valid[1])
    assert res.loglik[1] == pytest.approx(-50.0 * res.n_beams)


def test_empty_ping_has_no_beams(world):
    ter, m = world
    res = GPMeasurementModel(FakePredictor(ter)).log_likelihood(np.zeros((4, 6)), m.beams[1], np.zeros(64))
    assert res.n_beams == 0 and np.all(res.loglik == 0.0)


def test_validation(world):
    ter, m = world
    with pytest.raises(ValueError, match="predict"):
        GPMeasurementModel(object())
    with pytest.raises(ValueError, match="measurement_noise_std"):
        GPMeasurementModel(FakePredictor(ter), 0.0)
    with pytest.raises(ValueError, match="beams_per_ping"):
        GPMeasurementModel(FakePredictor(ter), beams_per_ping=0)
    mm = GPMeasurementModel(FakePredictor(ter))
    with pytest.raises(ValueError, match="beams"):
        mm.log_likelihood(np.zeros((2, 6)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="valid"):
        mm.log_likelihood(np.zeros((2, 6)), np.zeros((5, 3)), np.ones(4))


@pytest.mark.portability
def test_fast_georeference_equals_the_shared_helper():
    rng = np.random.default_rng(11)
    mm = GPMeasurementModel(FakePredictor(bumpy_terrain(0, size_m=50.0)), mount_xyz=(0.3, 0.1, -0.2),
                            mount_rpy=(0.01, 0.05, -0.02))
    parts = rng.normal(size=(40, 6)) * [50, 50, 10, 0.1, 0.1, 3]
    beams = rng.normal(size=(17, 3)) * 30
    ref = georeference(parts, beams[None], mm.mount_xyz, mm.mount_rpy)
    np.testing.assert_allclose(mm._georeference(parts, beams), ref, rtol=0, atol=1e-12)  # same maths, rounding only


class _BiasedPredictor:
    """The fake map shifted in depth by a constant (m): right shape, wrong absolute depth."""

    def __init__(self, base, bias):
        self.base, self.bias = base, bias

    def predict(self, xy, include_noise=False):
        mu, var = self.base.predict(xy, include_noise=include_noise)
        return np.asarray(mu) + self.bias, var


def test_depth_bias_marginal_equals_the_dense_multivariate_normal(world):
    from scipy.stats import multivariate_normal

    ter, m = world
    pred = FakePredictor(ter, variance=0.07)
    rng = np.random.default_rng(1)
    parts = m.poses_gt[2] + rng.normal(size=(5, 6)) * [3, 3, 0.1, 0.01, 0.01, 0.05]
    tau = 2.5
    mm = GPMeasurementModel(pred, measurement_noise_std=0.4, beams_per_ping=16, depth_bias_std=tau)
    res = mm.log_likelihood(parts, m.beams[2], m.valid[2])
    # Reference: the n beams jointly Gaussian with covariance diag(s²) + τ² 11ᵀ, built densely.
    ref = [multivariate_normal(mean=np.zeros(res.n_beams), cov=np.diag(res.total_var[j]) + tau**2).logpdf(res.residual[j])
           for j in range(parts.shape[0])]
    np.testing.assert_allclose(res.loglik, ref, rtol=1e-10, atol=1e-9)  # closed form vs dense: round-off only
    # τ = 0 is exactly the paper's independent-beam likelihood.
    plain = GPMeasurementModel(pred, measurement_noise_std=0.4, beams_per_ping=16).log_likelihood(parts, m.beams[2], m.valid[2])
    zero = GPMeasurementModel(pred, measurement_noise_std=0.4, beams_per_ping=16, depth_bias_std=0.0)
    np.testing.assert_array_equal(zero.log_likelihood(parts, m.beams[2], m.valid[2]).loglik, plain.loglik)
    with pytest.raises(ValueError, match="depth_bias_std"):
        GPMeasurementModel(pred, depth_bias_std=-1.0)


def test_depth_bias_marginal_keeps_the_truth_best_on_a_depth_biased_map(world):
    ter, m = world
    biased = _BiasedPredictor(FakePredictor(ter, variance=0.01), bias=4.0)  # map 4 m too shallow
    rng = np.random.default_rng(2)
    # The true pose and poses displaced horizontally by 3-15 m.
    off = rng.uniform(3.0, 15.0, 30) * np.exp(1j * rng.uniform(0, 2 * np.pi, 30))
    parts = np.repeat(m.poses_gt[3][None], 31, axis=0)
    parts[1:, 0] += off.real
    parts[1:, 1] += off.imag
    plain = GPMeasurementModel(biased, 0.3).log_likelihood(parts, m.beams[3], m.valid[3]).loglik
    marg = GPMeasurementModel(biased, 0.3, depth_bias_std=10.0).log_likelihood(parts, m.beams[3], m.valid[3]).loglik
    # The plain likelihood is fooled: poses where the seabed happens to lie ~4 m shallower beat
    # the truth (measured: 14 of the 30); 5 is a floor. With the bias integrated out, the true
    # pose beats every displaced one on this bumpy seabed.
    assert np.sum(plain[1:] > plain[0]) >= 5
    assert np.argmax(marg) == 0
    # Measured margin 3.7 nats (the truth ~40x likelier than the best displaced pose); 10x is a
    # floor that a likelihood still fooled by the bias fails.
    assert marg[0] - np.max(marg[1:]) > np.log(10.0)
    # The plain likelihood pays for the 4 m bias on every beam: ~n·4²/(2·0.3²) nats at the truth.
    assert plain[0] < marg[0] - 100.0


def test_depth_bias_marginal_with_off_map_beams_uses_the_predictable_ones(world):
    ter, m = world
    pred = FakePredictor(ter, 0.05)
    far = m.poses_gt[1].copy()
    far[:2] += 5000.0
    parts = np.stack([m.poses_gt[1], far])
    res = GPMeasurementModel(pred, 0.3, depth_bias_std=2.0).log_likelihood(parts, m.beams[1], m.valid[1])
    assert np.isfinite(res.loglik[0]) and res.loglik[1] == -np.inf
    floor = GPMeasurementModel(pred, 0.3, offmap_beam_loglik=-50.0, depth_bias_std=2.0)
    res = floor.log_likelihood(parts, m.beams[1], m.valid[1])
    assert res.loglik[1] == pytest.approx(-50.0 * res.n_beams)  # no predictable beam: no coupling


# ---------------------------------------------------------------------- robust likelihoods, off-map fraction
@pytest.mark.parametrize("kind", ["student_t", "outlier_mixture"])
def test_robust_beam_likelihoods_equal_scipy(world, kind):
    """The robust per-ping log-likelihoods equal scipy.stats summed over the beams (float64)."""
    ter, m = world
    pred = FakePredictor(ter, 0.05)
    mm = GPMeasurementModel(pred, 0.3, beams_per_ping=None, beam_likelihood=kind, student_t_nu=3.5,
                            outlier_weight=0.1, outlier_depth_range_m=80.0)
    rng = np.random.default_rng(0)
    parts = m.poses_gt[2] + rng.normal(0, 1, (7, 6)) * [3, 3, 0.05, 0.005, 0.005, 0.02]
    b = m.beams[2].copy()
    b[::9, 2] += 20.0  # some gross outliers, so the tails matter
    res = mm.log_likelihood(parts, b, m.valid[2])
    s = np.sqrt(res.total_var)
    if kind == "student_t":
        ref = student_t.logpdf(res.residual, df=3.5, scale=s).sum(axis=1)
    else:  # uniform over the 80 m depth range around the map mean; every residual here lies inside it
        assert np.all(np.abs(res.residual) < 40.0)
        dens = 0.9 * norm.pdf(res.residual, scale=s) + 0.1 * uniform.pdf(res.residual, loc=-40.0, scale=80.0)
        ref = np.log(dens).sum(axis=1)
    # Same float64 formulas in a different order: agreement to round-off of sums of ~64 terms.
    np.testing.assert_allclose(res.loglik, ref, rtol=1e-10, atol=1e-9)


def test_gaussian_is_the_default_and_unchanged(world):
    ter, m = world
    parts = np.stack([m.poses_gt[1], m.poses_gt[1] + [2, -1, 0, 0, 0, 0.01]])
    a = GPMeasurementModel(FakePredictor(ter, 0.05), 0.3).log_likelihood(parts, m.beams[1], m.valid[1])
    b = GPMeasurementModel(FakePredictor(ter, 0.05), 0.3, beam_likelihood="gaussian").log_likelihood(
        parts, m.beams[1], m.valid[1])
    np.testing.assert_array_equal(a.loglik, b.loglik)
    ref = norm.logpdf(a.residual, scale=np.sqrt(a.total_var)).sum(axis=1)
    np.testing.assert_allclose(a.loglik, ref, rtol=1e-12)


def test_robust_likelihood_tolerates_an_outlier_that_rules_out_the_truth(world):
    """One +20 m beam: the Gaussian prefers a wrong pose over the truth less than the robust ones do."""
    ter, m = world
    b = m.beams[1].copy()
    b[5, 2] += 20.0
    parts = np.stack([m.poses_gt[1], m.poses_gt[1] + [4, 4, 0, 0, 0, 0]])
    gaps = {}
    for kind in ("gaussian", "student_t", "outlier_mixture"):
        mm = GPMeasurementModel(FakePredictor(ter, 0.05), 0.3, beams_per_ping=None, beam_likelihood=kind)
        ll = mm.log_likelihood(parts, b, m.valid[1]).loglik
        gaps[kind] = ll[0] - ll[1]  # how strongly the truth is preferred (nats)
    assert gaps["student_t"] > 0 and gaps["outlier_mixture"] > 0
    # The outlier's Gaussian term (~20²/(2·0.14) ≈ 1400 nats) swamps the truth's lead; robust ones cap it.
    assert gaps["student_t"] > gaps["gaussian"] and gaps["outlier_mixture"] > gaps["gaussian"]


def test_robust_options_are_validated(world):
    ter, _ = world
    p = FakePredictor(ter)
    with pytest.raises(ValueError, match="beam_likelihood must be one of"):
        GPMeasurementModel(p, beam_likelihood="laplace")
    with pytest.raises(ValueError, match="depth_bias_std > 0 .* only with beam_likelihood='gaussian'"):
        GPMeasurementModel(p, depth_bias_std=1.0, beam_likelihood="student_t")
    for kw, msg in ((dict(student_t_nu=0.0), "student_t_nu"), (dict(outlier_weight=1.0), "outlier_weight"),
                    (dict(outlier_depth_range_m=-1.0), "outlier_depth_range_m")):
        with pytest.raises(ValueError, match=msg):
            GPMeasurementModel(p, beam_likelihood="outlier_mixture", **kw)
    GPMeasurementModel(p, depth_bias_std=1.0)  # the supported combination


def test_offmap_fraction_counts_beams_outside_the_extent(world):
    """Issue 16 defect 5: the likelihood reports, per particle, the beams the map answers only with its prior."""

    class PriorOutside(FakePredictor):
        """Answers a constant prior outside the grid (like the compiled SVGP), never NaN."""

        def predict(self, xy, include_noise=False):
            mu, var = super().predict(xy, include_noise)
            return np.where(np.isfinite(mu), mu, -40.0), np.where(np.isfinite(var), var, 4.0)

    ter, m = world
    inside = m.poses_gt[1].copy()
    far = inside.copy()
    far[:2] += 5000.0
    edge = inside.copy()
    edge[0] = ter.extent[1]  # on the east edge, heading roughly along x: part of the swath is off
    mm = GPMeasurementModel(PriorOutside(ter, 0.05), 0.3, beams_per_ping=None)
    assert mm.extent == tuple(float(v) for v in ter.extent)
    res = mm.log_likelihood(np.stack([inside, far, edge]), m.beams[1], m.valid[1])
    assert np.all(np.isfinite(res.loglik))  # the prior answer is finite: only the fraction shows it
    assert res.offmap_fraction[0] == 0.0 and res.offmap_fraction[1] == 1.0
    assert 0.0 < res.offmap_fraction[2] < 1.0


def test_robust_gate_statistic_is_the_scaled_median(world):
    """With a robust likelihood norm_sq is median(r²/s²)/median(χ²₁): a few outliers barely move it."""
    ter, m = world
    b = m.beams[1].copy()
    b[::10, 2] += 20.0
    parts = m.poses_gt[1][None]
    for kind in ("student_t", "outlier_mixture"):
        res = GPMeasurementModel(FakePredictor(ter, 0.05), 0.3, beams_per_ping=None, beam_likelihood=kind
                                 ).log_likelihood(parts, b, m.valid[1])
        q = res.residual ** 2 / res.total_var
        assert res.norm_sq[0] == pytest.approx(np.median(q) / 0.454936423119572, rel=1e-12)
        assert res.norm_sq[0] < 3.0  # ~1 for the true pose despite the 10 % outlier beams
    # With a NaN-answering map for part of the swath the median runs over the answered beams only.
    far = m.poses_gt[1].copy()
    far[0] = ter.extent[1]
    res = GPMeasurementModel(FakePredictor(ter, 0.05), 0.3, beams_per_ping=None, beam_likelihood="student_t"
                             ).log_likelihood(np.stack([far, far + [5000, 0, 0, 0, 0, 0]]), b, m.valid[1])
    q = res.residual ** 2 / res.total_var
    assert res.norm_sq[0] == pytest.approx(np.nanmedian(q[0]) / 0.454936423119572, rel=1e-12)
    assert res.norm_sq[1] == np.inf


@settings(max_examples=60, deadline=None)
@given(r=st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=20), log_s2=st.floats(-8.0, 8.0),
       nu=st.floats(0.5, 50.0), eps=st.floats(1e-4, 0.5), depth_range=st.floats(1.0, 1e3))
def test_beam_log_density_matches_scipy_everywhere(r, log_s2, nu, eps, depth_range):
    """Property: each per-beam density equals scipy's and is finite for any finite residual and variance."""
    ter = bumpy_terrain(0, size_m=40.0, n_bumps=2)
    r = np.asarray(r)
    s2 = np.full(r.shape, np.exp(log_s2))
    t = GPMeasurementModel(FakePredictor(ter), beam_likelihood="student_t", student_t_nu=nu)
    np.testing.assert_allclose(t.beam_log_density(r, s2), student_t.logpdf(r, df=nu, scale=np.sqrt(s2)),
                               rtol=1e-9, atol=1e-9)
    mix = GPMeasurementModel(FakePredictor(ter), beam_likelihood="outlier_mixture", outlier_weight=eps,
                             outlier_depth_range_m=depth_range)
    lm = mix.beam_log_density(r, s2)
    ref = np.logaddexp(np.log1p(-eps) + norm.logpdf(r, scale=np.sqrt(s2)), np.log(eps / depth_range))
    assert np.all(np.isfinite(lm))  # the uniform floor: never -inf, however far the outlier
    np.testing.assert_allclose(lm, ref, rtol=1e-9, atol=1e-9)


def _bench_robust():
    """benchmarks/bench_robust_likelihood.py as a module: the test and the benchmark run one experiment."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_robust_likelihood.py"
    spec = importlib.util.spec_from_file_location("bench_robust_likelihood", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_robust_likelihood_keeps_rmse_under_5_percent_outlier_beams():
    """Issue 16 Must-show: with 5 % gross range outliers (±20 m) the robust likelihoods keep the
    position RMSE within 1.5x of their fault-free value, the Gaussian one does not.

    Paired (same transects, faults, offsets and seeds), 3 oracle-map transects of 300 m. Measured
    here: Gaussian 0.54 -> 9.7 m (x17.9), Student-t 0.56 -> 0.57 m (x1.01), mixture 0.53 -> 0.53 m
    (x1.00); the benchmark's 8 transects: x3.94, x0.94, x0.95 (docs/particle-filter.md).
    """
    r = _bench_robust().experiment(n_transects=3, length_m=300.0)
    assert r["student_t"]["ratio"] < 1.5 and r["outlier_mixture"]["ratio"] < 1.5
    assert r["gaussian"]["ratio"] > 1.5
    # Fault-free, the robust likelihoods localize as well as the paper's (within 25 % RMSE).
    g = r["gaussian"]["rmse_clean_m"]
    assert r["student_t"]["rmse_clean_m"] < 1.25 * g and r["outlier_mixture"]["rmse_clean_m"] < 1.25 * g
