"""Tests of agents.correlated_measurement_model: the joint-Gaussian ping likelihood against scipy,
the paper's likelihood as its white-noise limit, shared vs per-particle covariance, off-map beams,
the along-track tempering, the fallback for predictors without covariances, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from _pf_fakes import FakePredictor, bumpy_terrain, ping, quick_svgp_map, small_sonar
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import multivariate_normal

from agents.correlated_measurement_model import CorrelatedGPMeasurementModel, default_error_correlation_m
from agents.measurement_model import GPMeasurementModel, select_beams
from auvgp_env.sim.geometry import georeference
from maps.ground_truth import GroundTruthPredictor

Q_STD = 0.5  # sqrt(Q_z) (m): the filter's default beam noise
TRUTH = np.array([80.0, 80.0, -20.0, 0.0, 0.0, 0.7])  # the vehicle, mid-map, heading 0.7 rad


@pytest.fixture(scope="module")
def world():
    """A small bumpy seabed, a briefly trained SVGP map of it (S = 40) and one ping at TRUTH."""
    ter = bumpy_terrain(3, size_m=160.0, res_m=2.0, n_bumps=15)
    svgp = quick_svgp_map(ter, n_points=800, n_inducing=40, steps=25)
    beams, _, valid = ping(ter, TRUTH[None], small_sonar(), np.random.default_rng(0))
    return ter, svgp.compiled(), beams[0], valid[0]


def _cloud(spread_m: float, n: int = 60, seed: int = 0, yaw_std: float = 0.02) -> np.ndarray:
    """``(n, 6)`` particles around TRUTH: x, y with std ``spread_m`` (m), yaw ``yaw_std`` (rad)."""
    g = np.random.default_rng(seed)
    p = np.repeat(TRUTH[None], n, axis=0)
    p[:, :2] += g.normal(0.0, spread_m, (n, 2))
    p[:, 5] += g.normal(0.0, yaw_std, n)
    return p


def _footprints(pose: np.ndarray, beams: np.ndarray, valid: np.ndarray, n: int = 32):
    """Independent georeferencing of the beams the model uses: ``(xy (n, 2), z (n,))`` at ``pose``."""
    idx = select_beams(valid & np.all(np.isfinite(beams), axis=1), n)
    pts = georeference(pose, beams[idx])
    return pts[:, :2], pts[:, 2]


def _sigma(pred, xy: np.ndarray, tau2: float, ell: float, q2: float = Q_STD ** 2) -> np.ndarray:
    """Σ = Σ_map(X) + τ² exp(−d / ℓ) + Q_z I, built here from the predictor (module docstring's model)."""
    d = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
    return pred.predict_covariance(xy) + tau2 * np.exp(-d / ell) + q2 * np.eye(xy.shape[0])


def _normalised(ll: np.ndarray) -> np.ndarray:
    w = np.exp(ll - ll.max())
    return w / w.sum()


# ------------------------------------------------------------------- white-noise limit: the paper's
def test_zero_covariance_equals_the_paper_likelihood(world):
    ter, _, beams, valid = world
    P = _cloud(8.0, n=40)
    for pred in (GroundTruthPredictor(ter, variance=0.0, noise=0.0), FakePredictor(ter, variance=1e-14)):
        cor = CorrelatedGPMeasurementModel(pred, Q_STD, model_error_std=0.0, track_tempering=False)
        ref = GPMeasurementModel(pred, Q_STD)
        a = cor.log_likelihood(P, beams, valid).loglik
        b = ref.log_likelihood(P, beams, valid).loglik
        # Σ = Q_z I exactly (ground truth) or up to 1e-14 m² off-diagonal terms (the fake map, exponential
        # fallback): the two Gaussians agree to round-off on log-likelihoods of O(100) nats.
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    assert cor.covariance_form == "exponential"  # the fake map has no predict_covariance


# ------------------------------------------------------------------- against scipy
@pytest.mark.portability
def test_shared_form_equals_scipy_at_the_reference(world):
    _, comp, beams, valid = world
    tau, ell = 0.3, 15.0
    m = CorrelatedGPMeasurementModel(comp, Q_STD, model_error_std=tau, error_correlation_m=ell)
    assert m.covariance_form == "map"
    m.set_reference_pose(TRUTH)
    P = np.concatenate([TRUTH[None], _cloud(3.0, n=7, seed=1)])
    lik = m.log_likelihood(P, beams, valid)
    assert m.last_temper == 1.0  # the first ping of a track is not tempered
    xy, _ = _footprints(TRUTH, beams, valid)
    S = _sigma(comp, xy, tau * tau, ell)
    # Every particle is scored with the reference's Σ, on its own residuals (module docstring).
    for j, p in enumerate(P):
        pxy, z = _footprints(p, beams, valid)
        r = z - comp.predict(pxy)[0]
        want = multivariate_normal(mean=np.zeros(r.size), cov=S).logpdf(r)
        # Cholesky of the correlation matrix vs scipy's eigen-decomposition, n = 32, κ(Σ) ≲ 1e2: ≤ 1e-9 nats.
        assert lik.loglik[j] == pytest.approx(want, abs=1e-8)
        np.testing.assert_allclose(lik.residual[j], r, rtol=0, atol=1e-9)


@pytest.mark.portability
def test_per_particle_form_equals_scipy_with_own_footprints(world):
    _, comp, beams, valid = world
    tau, ell = 0.2, 25.0
    m = CorrelatedGPMeasurementModel(comp, Q_STD, model_error_std=tau, error_correlation_m=ell, form="per_particle")
    m.set_reference_pose(TRUTH)
    P = _cloud(10.0, n=6, seed=2)
    ll = m.log_likelihood(P, beams, valid).loglik
    for j, p in enumerate(P):
        pxy, z = _footprints(p, beams, valid)
        r = z - comp.predict(pxy)[0]
        want = multivariate_normal(mean=np.zeros(r.size), cov=_sigma(comp, pxy, tau * tau, ell)).logpdf(r)
        assert ll[j] == pytest.approx(want, abs=1e-8)  # as above: round-off of two factorisations


def test_exponential_fallback_equals_scipy(world):
    """A predictor without predict_covariance: Σ = (σσᵀ + τ²) ∘ exp(−d / ℓ) + Q_z I."""
    ter, _, beams, valid = world
    pred = FakePredictor(ter, variance=0.3)
    tau, ell = 0.4, 12.0
    m = CorrelatedGPMeasurementModel(pred, Q_STD, model_error_std=tau, error_correlation_m=ell)
    assert m.covariance_form == "exponential"
    m.set_reference_pose(TRUTH)
    P = _cloud(4.0, n=5, seed=3)
    ll = m.log_likelihood(P, beams, valid).loglik
    assert np.isfinite(ll).all()
    xy, _ = _footprints(TRUTH, beams, valid)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    S = (0.3 + tau * tau) * np.exp(-d / ell) + Q_STD ** 2 * np.eye(xy.shape[0])
    for j, p in enumerate(P):
        pxy, z = _footprints(p, beams, valid)
        r = z - ter.height(pxy[:, 0], pxy[:, 1])
        assert ll[j] == pytest.approx(multivariate_normal(np.zeros(r.size), S).logpdf(r), abs=1e-8)


def test_model_error_defaults_from_the_map(world):
    ter, comp, _, _ = world
    m = CorrelatedGPMeasurementModel(comp, 0.1)
    # τ² = learned noise − Q_z (the SVGP learned ~0.01 m² of noise on 0.1 m std soundings), ≥ 0.
    assert m.model_error_var == pytest.approx(max(comp.noise - 0.01, 0.0), rel=1e-12)
    assert CorrelatedGPMeasurementModel(comp, 5.0).model_error_var == 0.0
    # ℓ_e: the inducing-point spacing sqrt(area / S) of a map without a calibrated one.
    x0, x1, y0, y1 = comp.extent
    assert default_error_correlation_m(comp) == pytest.approx(np.sqrt((x1 - x0) * (y1 - y0) / 40), rel=1e-12)
    assert default_error_correlation_m(GroundTruthPredictor(ter)) == 50.0


# ------------------------------------------------------------------- shared vs per particle
# Measured on this fixture (60 particles, 5 seeds each; also on a 200 m, S = 100 map: 0.09-0.11 and
# 0.11-0.13 total variation, weighted-mean shift 0.6-0.9 m and 1.4-2.1 m): the shared covariance
# moves the weights by a total-variation distance of about 0.1, i.e. the weighted mean by a small
# fraction of the cloud's spread. The bounds are twice the largest value measured on either map
# (TV 0.105 / 0.134; shift 0.17 / 0.14 × the cloud std), rounded.
SHARED_TV_BOUND = {5.0: 0.2, 15.0: 0.27}


@pytest.mark.parametrize("spread", [5.0, 15.0])
def test_shared_versus_per_particle_weights(world, spread):
    _, comp, beams, valid = world
    tv, shift = [], []
    for seed in range(3):
        P = _cloud(spread, n=60, seed=10 + seed)
        w = {}
        for form in ("shared", "per_particle"):
            m = CorrelatedGPMeasurementModel(comp, Q_STD, model_error_std=0.2, form=form, track_tempering=False)
            m.set_reference_pose(TRUTH)
            w[form] = _normalised(m.log_likelihood(P, beams, valid).loglik)
        tv.append(0.5 * np.abs(w["shared"] - w["per_particle"]).sum())
        shift.append(np.linalg.norm((w["shared"] - w["per_particle"]) @ P[:, :2]))
    print(f"spread {spread} m: TV {np.round(tv, 3)}, weighted-mean shift {np.round(shift, 2)} m")
    assert max(tv) < SHARED_TV_BOUND[spread]
    assert max(shift) < 0.3 * spread  # the approximation moves the estimate by well under the cloud's std


# ------------------------------------------------------------------- off-map beams
class _CutMap:
    """The compiled map, but NaN (off the map) east of ``x_cut``; covariances from the whole map."""

    def __init__(self, comp, x_cut: float) -> None:
        self.comp, self.x_cut = comp, x_cut
        self.extent, self.noise = comp.extent, comp.noise

    def predict(self, xy, include_noise=False):
        mu, var = self.comp.predict(xy, include_noise=include_noise)
        off = np.asarray(xy)[..., 0] > self.x_cut
        return np.where(off, np.nan, mu), np.where(off, np.nan, var)

    def predict_covariance(self, xy):
        return self.comp.predict_covariance(xy)


@pytest.mark.parametrize("form", ["shared", "per_particle"])
def test_offmap_beams_leave_the_joint_gaussian(world, form):
    _, comp, beams, valid = world
    xy_ref, _ = _footprints(TRUTH, beams, valid)
    cut = float(xy_ref[:, 0].max()) + 2.0  # the reference swath is all on the map
    pred = _CutMap(comp, cut)
    tau, ell, floor = 0.25, 20.0, -4.0
    m = CorrelatedGPMeasurementModel(pred, Q_STD, model_error_std=tau, error_correlation_m=ell,
                                     offmap_beam_loglik=floor, form=form)
    m.set_reference_pose(TRUTH)
    east = TRUTH.copy()
    east[0] += 8.0  # part of its swath crosses the cut
    P = np.stack([TRUTH, east])
    lik = m.log_likelihood(P, beams, valid)
    assert not lik.all_finite
    pxy, z = _footprints(east, beams, valid)
    ok = pxy[:, 0] <= cut
    assert 0 < np.count_nonzero(~ok) < ok.size
    r = (z - comp.predict(pxy)[0])[ok]
    S = _sigma(comp, xy_ref if form == "shared" else pxy, tau * tau, ell)[np.ix_(ok, ok)]
    want = multivariate_normal(np.zeros(r.size), S).logpdf(r) + floor * np.count_nonzero(~ok)
    assert lik.loglik[1] == pytest.approx(want, abs=1e-8)  # marginal of the rest + the floor per missing beam
    xy0, z0 = _footprints(TRUTH, beams, valid)
    r0 = z0 - comp.predict(xy0)[0]
    assert lik.loglik[0] == pytest.approx(multivariate_normal(np.zeros(r0.size), _sigma(comp, xy0, tau * tau, ell))
                                          .logpdf(r0), abs=1e-8)
    assert lik.offmap_fraction[1] == pytest.approx(np.mean(~ok))
    # The default floor −inf rules the particle out, without NaN.
    m2 = CorrelatedGPMeasurementModel(pred, Q_STD, model_error_std=tau, error_correlation_m=ell, form=form)
    m2.set_reference_pose(TRUTH)
    ll2 = m2.log_likelihood(P, beams, valid).loglik
    assert ll2[1] == -np.inf and np.isfinite(ll2[0])


# ------------------------------------------------------------------- along-track tempering
def _along(ds: float) -> np.ndarray:
    p = TRUTH.copy()
    p[:2] += ds * np.array([np.cos(TRUTH[5]), np.sin(TRUTH[5])])
    return p


def _ping_at(m: CorrelatedGPMeasurementModel, pose: np.ndarray, beams, valid) -> float:
    m.set_reference_pose(pose)
    m.log_likelihood(pose[None], beams, valid)
    return m.last_temper


def _rho_between(pred, a: np.ndarray, b: np.ndarray, beams, valid, tau2: float, ell: float, every: int = 1) -> float:
    """Mean per-beam correlation of the total residual error between the swaths at poses a and b
    (over every ``every``-th beam: the filter probes every 4th)."""
    xa, _ = _footprints(a, beams, valid)
    xb, _ = _footprints(b, beams, valid)
    n = xa.shape[0]
    big = _sigma(pred, np.concatenate([xa, xb]), tau2, ell, q2=0.0)
    va, vb = np.diag(big)[:n] + Q_STD ** 2, np.diag(big)[n:] + Q_STD ** 2
    return float(np.mean((np.diag(big[:n, n:]) / np.sqrt(va * vb))[::every]))


def test_tempering_is_one_on_the_first_ping_and_on_a_white_map(world):
    ter, comp, beams, valid = world
    m = CorrelatedGPMeasurementModel(comp, Q_STD, model_error_std=0.3)
    assert _ping_at(m, TRUTH, beams, valid) == 1.0
    # The true seabed: no error covariance between footprints, ρ = 0, every ping counts fully.
    g = CorrelatedGPMeasurementModel(GroundTruthPredictor(ter, variance=0.04), Q_STD)
    assert [_ping_at(g, _along(1.5 * k), beams, valid) for k in range(5)] == [1.0] * 5


def test_tempering_follows_the_exact_consecutive_ping_correlation(world):
    """Steady state (constant spacing, covariance rebuilt every ping): α = (1 − ρ) / (1 + ρ), ρ the
    mean per-beam correlation between the last two swaths, in (0, 1) and decreasing with the spacing."""
    _, comp, beams, valid = world
    tau, ell = 0.3, 20.0
    alphas = {}
    for ds in (0.5, 2.0, 8.0):
        m = CorrelatedGPMeasurementModel(comp, Q_STD, model_error_std=tau, error_correlation_m=ell, refresh_m=0.0)
        for k in range(4):
            a = _ping_at(m, _along(k * ds), beams, valid)
        rho = _rho_between(comp, _along(2 * ds), _along(ds), beams, valid, tau * tau, ell, every=4)  # as it probes
        # The filter's ρ is the same mean correlation, at the previous reference and one spacing back.
        assert a == pytest.approx((1 - rho) / (1 + rho), rel=1e-9)
        alphas[ds] = a
    assert 0.0 < alphas[0.5] < alphas[2.0] < alphas[8.0] < 1.0
    m.reset_track()
    assert _ping_at(m, _along(100.0), beams, valid) == 1.0  # a new track starts untempered


def test_tempering_of_the_second_ping_depends_on_its_spacing(world):
    _, comp, beams, valid = world
    tau, ell = 0.3, 20.0
    alphas = []
    for ds in (0.5, 2.0):
        m = CorrelatedGPMeasurementModel(comp, Q_STD, model_error_std=tau, error_correlation_m=ell)
        _ping_at(m, TRUTH, beams, valid)
        alphas.append(_ping_at(m, _along(ds), beams, valid))
    # ρ(0.5 m) > ρ(2 m) (the errors decorrelate with distance), so α must be smaller at 0.5 m.
    assert alphas[0] < alphas[1] - 0.01


def test_tempering_after_a_long_gap_is_close_to_one(world):
    _, comp, beams, valid = world
    tau, ell = 0.3, 20.0
    m = CorrelatedGPMeasurementModel(comp, Q_STD, model_error_std=tau, error_correlation_m=ell)
    for k in range(5):
        _ping_at(m, _along(1.5 * k), beams, valid)
    a = _ping_at(m, _along(1.5 * 4 + 5 * ell), beams, valid)  # 100 m later: new map
    rho = _rho_between(comp, _along(6.0), _along(6.0 + 5 * ell), beams, valid, tau * tau, ell)
    assert rho < 0.1
    assert a > 0.8  # (1 − ρ) / (1 + ρ) ≥ 0.82 for ρ < 0.1


def test_a_ping_from_the_same_place_still_counts_its_white_noise(world):
    _, comp, beams, valid = world
    tau, ell = 0.3, 20.0
    m = CorrelatedGPMeasurementModel(comp, Q_STD, model_error_std=tau, error_correlation_m=ell, refresh_m=0.0)
    for k in range(3):
        _ping_at(m, _along(1.5 * k), beams, valid)
    a = _ping_at(m, _along(3.0), beams, valid)  # the vehicle did not move (ds = 0)
    rho = _rho_between(comp, _along(3.0), _along(3.0), beams, valid, tau * tau, ell)  # = the correlated share
    assert rho < 0.95
    assert a == pytest.approx((1 - rho) / (1 + rho), rel=0.05)


# ------------------------------------------------------------------- bad input
def test_bad_settings_raise(world):
    ter, comp, _, _ = world
    with pytest.raises(ValueError, match="likelihood='paper'"):
        CorrelatedGPMeasurementModel(comp, Q_STD, beam_likelihood="student_t")
    for kw, match in (({"model_error_std": -0.1}, "model_error_std"), ({"model_error_std": np.nan}, "model_error_std"),
                      ({"error_correlation_m": 0.0}, "error_correlation_m"),
                      ({"error_correlation_m": np.inf}, "error_correlation_m"),
                      ({"form": "exact"}, "form"), ({"refresh_m": -1.0}, "refresh_m")):
        with pytest.raises(ValueError, match=match):
            CorrelatedGPMeasurementModel(comp, Q_STD, **kw)
    m = CorrelatedGPMeasurementModel(comp, Q_STD)
    with pytest.raises(ValueError, match="particles"):
        m.log_likelihood(np.zeros((3, 5)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="beams"):
        m.log_likelihood(np.zeros((3, 6)), np.zeros((4, 2)))
    empty = m.log_likelihood(_cloud(1.0, n=3), np.full((4, 3), np.nan))
    assert empty.n_beams == 0 and np.array_equal(empty.loglik, np.zeros(3))


# ------------------------------------------------------------------- vectorised: order invariance
@settings(max_examples=25, deadline=None)
@given(n=st.integers(2, 40), spread=st.floats(0.0, 20.0), seed=st.integers(0, 2**16),
       form=st.sampled_from(["shared", "per_particle"]))
def test_loglik_finite_and_invariant_to_particle_order(world, n, spread, seed, form):
    _, comp, beams, valid = world
    P = _cloud(spread, n=n, seed=seed, yaw_std=0.05)
    perm = np.random.default_rng(seed + 1).permutation(n)
    m = CorrelatedGPMeasurementModel(comp, Q_STD, model_error_std=0.2, form=form, track_tempering=False)
    m.set_reference_pose(TRUTH)
    a = m.log_likelihood(P, beams, valid).loglik
    b = m.log_likelihood(P[perm], beams, valid).loglik
    assert np.isfinite(a).all()
    # Row-wise batched maths: a particle's value does not depend on its neighbours (BLAS blocking may
    # change the last bits of a row product: 1e-9 nats on O(100) nats).
    np.testing.assert_allclose(b, a[perm], rtol=0, atol=1e-9)
