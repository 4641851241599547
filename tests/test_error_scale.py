"""Tests of agents.error_scale: the sandwich ratio recovers a known misspecification (variance
factor, AR(1) correlation between pings) on a linear-Gaussian model where J and H are known in
closed form, the real correlated likelihood on the true seabed gives K̂ ≈ 1 when its noise is
right and ≈ 4 when the noise is twice its belief, and bad input is refused by name."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from _pf_fakes import bumpy_terrain, flat_terrain, ping, small_sonar
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.correlated_measurement_model import CorrelatedGPMeasurementModel
from agents.error_scale import SandwichScale, pool_sandwich, sandwich_error_scale
from maps.ground_truth import GroundTruthPredictor


class LinearModel:
    """A ping of B "beams" each observing ``y = g · (x, y) + e`` with belief ``e ~ N(0, s²)``:
    ``beams[:, :2]`` hold the gradients g, ``beams[:, 2]`` the observation y. The log-likelihood is
    quadratic, so the finite differences are exact, H = Σ g gᵀ / s² and J = Var(Σ g e) / s⁴."""

    def __init__(self, s: float) -> None:
        self.s = s
        self.resets = 0

    def reset_track(self) -> None:
        self.resets += 1

    def log_likelihood(self, particles, beams, valid=None, noise_inflation=1.0):
        p = np.asarray(particles)[:, :2]
        r = beams[None, :, 2] - p @ beams[:, :2].T
        return SimpleNamespace(loglik=-0.5 * np.sum(r * r, axis=1) / self.s ** 2)


def _linear_tracks(n_tracks: int, n_pings: int, c: float, rho: float, seed: int = 0):
    """Tracks at the true pose 0 whose beam errors have variance ``c`` and AR(1) coefficient ``rho``
    from ping to ping; the 4 beams' gradients are fixed along the track, so the score sums the
    correlated errors as a filter over one map error does."""
    g = np.random.default_rng(seed)
    grads = np.array([[1.0, 0.0], [0.0, 1.0], [0.7, 0.7], [0.6, -0.8]])
    e = np.empty((n_tracks, n_pings, 4))
    e[:, 0] = g.normal(0.0, np.sqrt(c), (n_tracks, 4))
    for t in range(1, n_pings):
        e[:, t] = rho * e[:, t - 1] + g.normal(0.0, np.sqrt(c * (1 - rho ** 2)), (n_tracks, 4))
    beams = np.concatenate([np.broadcast_to(grads, (n_tracks, n_pings, 4, 2)), e[..., None]], axis=-1)
    T = n_tracks * n_pings
    return np.zeros((T, 6)), beams.reshape(T, 4, 3), np.ones((T, 4), bool), np.repeat(np.arange(n_tracks), n_pings)


def test_independent_errors_give_their_variance_factor():
    # Errors with variance c = 2.5 against a belief of 1: K̂ = c in expectation. 600 tracks: tr J is a
    # mean of 600 squared Gaussian scores, relative std ~ 1/sqrt(600 · 2 dims) ≈ 0.03, so ±12 % is 4 SE.
    poses, beams, valid, track = _linear_tracks(600, 10, 2.5, 0.0)
    model = LinearModel(1.0)
    res = sandwich_error_scale(model, poses, beams, valid, track)
    assert res.scale == pytest.approx(2.5, rel=0.12)
    # H is known exactly: Σ g gᵀ / s² over 10 pings of the 4 gradients.
    grads = np.array([[1.0, 0.0], [0.0, 1.0], [0.7, 0.7], [0.6, -0.8]])
    np.testing.assert_allclose(res.sensitivity, 10 * grads.T @ grads, rtol=1e-9)
    assert (res.n_tracks, res.n_pings, res.n_skipped_pings) == (600, 6000, 0)
    assert model.resets == 600  # the model's track state is reset at every track
    assert res.direction_scales[0] <= res.scale <= res.direction_scales[1]
    # Independent pings: nothing is counted twice between them, the whole factor is within the ping.
    assert res.between_ping_scale == pytest.approx(1.0, rel=0.12)
    assert res.within_ping_scale == pytest.approx(2.5, rel=0.06)  # a mean over 6000 pings: ~4 SE
    assert res.scale == pytest.approx(res.between_ping_scale * res.within_ping_scale, rel=1e-12)


def test_correlation_between_pings_gives_the_ar1_factor():
    # AR(1) errors with ρ = 0.5 over T = 40 pings: Var(Σ e) / (T c) = 1 + 2 Σ_k (1 − k/T) ρ^k (≈ 2.9),
    # the evidence a filter counts again between pings. Tolerance as above, wider (±15 %) since
    # correlated tracks hold fewer independent errors per score.
    T, rho = 40, 0.5
    poses, beams, valid, track = _linear_tracks(800, T, 1.0, rho, seed=1)
    k = np.arange(1, T)
    expected = 1 + 2 * np.sum((1 - k / T) * rho ** k)
    res = sandwich_error_scale(LinearModel(1.0), poses, beams, valid, track)
    assert res.scale == pytest.approx(expected, rel=0.15)
    assert res.scale > 2.3  # not the independent answer 1
    # The ping likelihood itself is right (variance 1 believed 1): the factor is all between pings.
    assert res.within_ping_scale == pytest.approx(1.0, rel=0.06)
    assert res.between_ping_scale == pytest.approx(expected, rel=0.15)


def test_pooling_parts_equals_one_call_over_all_tracks():
    poses, beams, valid, track = _linear_tracks(30, 6, 1.7, 0.3, seed=2)
    whole = sandwich_error_scale(LinearModel(1.0), poses, beams, valid, track)
    cut = 6 * 10  # the first 10 tracks, then the other 20: unequal parts, weighted by their tracks
    a = sandwich_error_scale(LinearModel(1.0), poses[:cut], beams[:cut], valid[:cut], track[:cut])
    b = sandwich_error_scale(LinearModel(1.0), poses[cut:], beams[cut:], valid[cut:], track[cut:])
    pooled = pool_sandwich([a, b])
    for name in ("scale", "between_ping_scale", "within_ping_scale"):
        assert getattr(pooled, name) == pytest.approx(getattr(whole, name), rel=1e-12)
    np.testing.assert_allclose(pooled.variability, whole.variability, rtol=1e-12)
    assert (pooled.n_tracks, pooled.n_pings) == (30, 180)
    with pytest.raises(ValueError, match="at least one"):
        pool_sandwich([])
    other = sandwich_error_scale(LinearModel(1.0), poses[:cut], beams[:cut], valid[:cut], track[:cut], step_m=1.0)
    with pytest.raises(ValueError, match="different steps"):
        pool_sandwich([a, other])


def test_a_pose_off_the_peak_leaves_the_full_ratio_undefined_not_the_between_one():
    # Tracks scored a third of a period (4 m of 12 m) from the peaks of a periodic (sand-wave-like)
    # likelihood, where it curves upwards: tr H < 0, so tr J / tr H has no meaning (NaN, as the
    # docstring says), while the between-ping ratio, from the scores alone, is still a number.
    class Wave:
        def log_likelihood(self, particles, beams, valid=None, noise_inflation=1.0):
            x = np.asarray(particles)[:, 0] - beams[0, 0]
            return SimpleNamespace(loglik=np.cos(2 * np.pi * x / 12.0) + 0.0 * np.asarray(particles)[:, 1])

    g = np.random.default_rng(0)
    poses = np.zeros((40, 6))
    beams = np.zeros((40, 1, 3))
    beams[:, 0, 0] = -4.0 + g.normal(0.0, 0.2, 40)  # a peak 4 m behind every pose
    res = sandwich_error_scale(Wave(), poses, beams, np.ones((40, 1), bool), np.repeat(np.arange(4), 10))
    assert np.isnan(res.scale) and np.isnan(res.within_ping_scale)
    assert np.isfinite(res.between_ping_scale) and res.between_ping_scale > 0


@settings(max_examples=20, deadline=None)
@given(s=st.floats(0.2, 5.0), c=st.floats(0.3, 3.0))
def test_scale_is_the_ratio_of_true_to_believed_variance(s, c):
    # The ratio depends only on c / s²: the same errors scaled, the same belief scaled, the same K̂
    # to rounding. 1e-9: finite differences of a quadratic are exact up to round-off.
    poses, beams, valid, track = _linear_tracks(50, 5, 1.0, 0.0, seed=3)
    base = sandwich_error_scale(LinearModel(1.0), poses, beams, valid, track).scale
    scaled = beams.copy()
    scaled[..., 2] *= np.sqrt(c)
    res = sandwich_error_scale(LinearModel(s), poses, scaled, valid, track)
    assert res.scale == pytest.approx(base * c / s ** 2, rel=1e-9)


@pytest.fixture(scope="module")
def seabed_pings():
    """40 noise-free pings along a straight line over a bumpy seabed, with the true-seabed predictor."""
    ter = bumpy_terrain(4, size_m=200.0, res_m=1.0, n_bumps=40)
    n = 40
    poses = np.zeros((n, 6))
    poses[:, 0] = 60.0 + 1.5 * np.arange(n)
    poses[:, 1] = 100.0
    poses[:, 2] = -20.0
    beams, _, valid = ping(ter, poses, small_sonar(range_noise_std=0.0, n_beams=32), np.random.default_rng(0))
    return GroundTruthPredictor(ter), poses, beams, valid


@pytest.mark.parametrize("noise_std, expected", [(0.3, 1.0), (0.6, 4.0)])
def test_true_seabed_scale_is_one_when_the_noise_is_what_the_filter_believes(seabed_pings, noise_std, expected):
    # The correlated likelihood at the true poses on the true seabed, believing 0.3 m white noise, with
    # iid depth noise of 0.3 m (consistent: K̂ ≈ 1) or 0.6 m (K̂ ≈ 4) added to each beam. Level
    # vehicle and mount: the sensor frame's z is the map's depth axis. 120 independent noise draws of
    # the same 40 pings are the tracks: relative SE ≈ 1/sqrt(120) ≈ 0.09 per direction, so ±30 %
    # (about 3 SE of the mean over x and y) separates 1 from 4.
    pred, poses, beams, valid = seabed_pings
    n_tracks = 120
    g = np.random.default_rng(7)
    noisy = np.tile(beams, (n_tracks, 1, 1))
    noisy[..., 2] += g.normal(0.0, noise_std, noisy.shape[:2])
    model = CorrelatedGPMeasurementModel(pred, measurement_noise_std=0.3, beams_per_ping=None)
    res = sandwich_error_scale(model, np.tile(poses, (n_tracks, 1)), noisy, np.tile(valid, (n_tracks, 1)),
                               np.repeat(np.arange(n_tracks), len(poses)))
    assert res.scale == pytest.approx(expected, rel=0.3)
    assert res.n_tracks == n_tracks and res.n_skipped_pings == 0
    assert isinstance(res, SandwichScale) and res.to_dict()["scale"] == res.scale


def test_unscorable_pings_are_skipped_and_counted():
    # A ping with no valid beam, and pings whose log-likelihood is not finite (a NaN observation, as
    # off a map that predicts NaN), are left out and counted; the rest give the same sums as without them.
    poses, beams, valid, track = _linear_tracks(4, 10, 1.0, 0.0, seed=5)
    full = sandwich_error_scale(LinearModel(1.0), poses, beams, valid, track)
    b, v = np.concatenate([beams, beams[:3]]), np.concatenate([valid, valid[:3]])
    b[-2:, :, 2] = np.nan
    v[-3] = False
    res = sandwich_error_scale(LinearModel(1.0), np.zeros((43, 6)), b, v, np.concatenate([track, [3, 3, 3]]))
    assert (res.n_skipped_pings, res.n_pings) == (3, 40)
    assert res.scale == pytest.approx(full.scale, rel=1e-12)


def test_flat_seabed_has_no_position_information():
    ter = flat_terrain(size_m=200.0)
    pred = GroundTruthPredictor(ter)
    poses = np.zeros((20, 6))
    poses[:, :3] = (100.0, 100.0, -20.0)
    beams, _, valid = ping(ter, poses, small_sonar(), np.random.default_rng(0))
    model = CorrelatedGPMeasurementModel(pred, measurement_noise_std=0.3)
    with pytest.raises(ValueError, match="carry no position information"):
        sandwich_error_scale(model, poses, beams, valid, np.repeat([0, 1], 10))


def test_bad_input_is_refused_by_name():
    poses, beams, valid, track = _linear_tracks(3, 4, 1.0, 0.0)
    m = LinearModel(1.0)
    with pytest.raises(ValueError, match=r"poses must be \(T, 6\)"):
        sandwich_error_scale(m, poses[:, :3], beams, valid, track)
    bad = poses.copy()
    bad[2, 0] = np.nan
    with pytest.raises(ValueError, match="poses hold NaN"):
        sandwich_error_scale(m, bad, beams, valid, track)
    with pytest.raises(ValueError, match=r"beams must be \(T, B, 3\)"):
        sandwich_error_scale(m, poses, beams[:-1], valid, track)
    with pytest.raises(ValueError, match=r"valid must be \(T, B\)"):
        sandwich_error_scale(m, poses, beams, valid[:, :2], track)
    with pytest.raises(ValueError, match="integer track ids"):
        sandwich_error_scale(m, poses, beams, valid, track.astype(float))
    with pytest.raises(ValueError, match="step_m"):
        sandwich_error_scale(m, poses, beams, valid, track, step_m=0.0)
    with pytest.raises(ValueError, match=">= 2 tracks"):
        sandwich_error_scale(m, poses, beams, valid, np.zeros_like(track))
    # Every beam masked: nothing to score, said as such.
    with pytest.raises(ValueError, match="12 pings skipped"):
        sandwich_error_scale(m, poses, beams, np.zeros_like(valid), track)
