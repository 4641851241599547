"""Tests of agents.particle_filter: convergence, consistency, no false collapse, estimates, failures, knobs."""

import numpy as np
import pytest
from _pf_fakes import FakePredictor, bumpy_terrain, flat_terrain, transect
from hypothesis import given
from hypothesis import strategies as st

from agents.measurement_model import GPMeasurementModel, MeasurementModel, PingLikelihood
from agents.motion_model import MotionModel, OdometryMotionModel
from agents.particle_filter import (
    FilterConfig,
    ParticleFilter,
    _largest_fraction,
    weighted_covariance,
    weighted_mean_pose,
)

INIT_STD = np.array([12.0, 12.0, 0.1, 0.01, 0.01, 0.05])


@pytest.fixture(scope="module")
def bumpy():
    ter = bumpy_terrain(0)
    return ter, transect(ter, n_steps=150, seed=1)


@pytest.fixture(scope="module")
def flat():
    ter = flat_terrain()
    return ter, transect(ter, n_steps=120, seed=2)


def make_pf(ter, n=200, seed=0, q=0.3, var=0.05, **cfg):
    return ParticleFilter(
        OdometryMotionModel(), GPMeasurementModel(FakePredictor(ter, var), q, beams_per_ping=32),
        FilterConfig(n_particles=n, **cfg), seed=seed,
    )


def offset_start(m, seed, dist=20.0):
    a = np.random.default_rng(seed).uniform(0, 2 * np.pi)
    p = m.poses_gt[0].copy()
    p[:2] += dist * np.array([np.cos(a), np.sin(a)])
    return p


def run(pf, m, start=None, steps=None):
    est, cov = [], []
    T = len(m.t) if steps is None else steps
    for k in range(1, T):
        pf.step(m.odometry[k], m.t[k] - m.t[k - 1], m.beams[k], m.valid[k], m.depth_attitude[k])
        est.append(pf.estimate)
        cov.append(pf.covariance)
    return np.array(est), np.array(cov)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_converges_from_20_m_and_stays_consistent(bumpy, seed):
    ter, m = bumpy
    pf = make_pf(ter, seed=seed)
    pf.reset(offset_start(m, seed), INIT_STD)
    est, cov = run(pf, m)
    err = est[:, :2] - m.poses_gt[1:, :2]
    # 20 m off at the start; after the 150 m transect well under a metre (terrain relief ~6 m,
    # beam noise 0.1 m): a fixed 1 m bound leaves a wide margin over the ~0.2 m seen.
    assert np.linalg.norm(err[-1]) < 1.0
    assert np.sqrt(np.mean(np.sum(err[-50:] ** 2, axis=1))) < 1.0
    # Consistency: the true xy inside the 3-sigma ellipse (Mahalanobis^2 < 9; 98.9 % for a
    # Gaussian) for at least 80 % of the second half; a filter that collapses fails this.
    half = len(err) // 2
    d2 = np.einsum("ki,kij,kj->k", err, np.linalg.inv(cov[:, :2, :2]), err)[half:]
    assert np.mean(d2 < 9.0) >= 0.8, np.mean(d2 < 9.0)
    assert pf.diagnostics.n_failed_updates == 0 and pf.diagnostics.n_updates == len(m.t) - 1


def test_flat_terrain_does_not_collapse_falsely(flat):
    ter, m = flat
    pf = make_pf(ter, seed=3)
    pf.reset(offset_start(m, 3, dist=10.0), INIT_STD)
    est, cov = run(pf, m)
    sx, sy = np.sqrt(cov[:, 0, 0]), np.sqrt(cov[:, 1, 1])
    # No horizontal information: the 12 m spread must survive (sampling noise of a 200-particle
    # std is ~5 %, resampling genealogy shrinks it slowly; 8 m is a third below the start).
    assert sx.min() > 8.0 and sy.min() > 8.0
    err = est[:, :2] - m.poses_gt[1:, :2]
    d2 = np.einsum("ki,kij,kj->k", err, np.linalg.inv(cov[:, :2, :2]), err)
    assert np.all(d2 < 9.0)  # the 10 m error stays explained by the spread: no false confidence


@pytest.mark.portability
def test_same_seed_same_trajectory(bumpy):
    ter, m = bumpy
    runs = []
    for seed in (7, 7, 8):
        pf = make_pf(ter, n=50, seed=seed)
        pf.reset(offset_start(m, 0), INIT_STD)
        runs.append(run(pf, m, steps=40)[0])
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.allclose(runs[0], runs[2])


def test_circular_mean_and_covariance_across_the_yaw_wrap():
    rng = np.random.default_rng(0)
    p = np.zeros((4000, 6))
    p[:, 5] = np.pi + rng.normal(0.0, 0.1, 4000)
    p[:, 5] = (p[:, 5] + np.pi) % (2 * np.pi) - np.pi  # half near +pi, half near -pi
    w = np.ones(4000)
    m = weighted_mean_pose(p, w)
    assert abs(abs(m[5]) - np.pi) < 0.01  # std of the mean 0.1/63 = 1.6e-3 rad
    c = weighted_covariance(p, w)
    assert c[5, 5] == pytest.approx(0.01, rel=0.1)  # a naive covariance would give ~pi^2


@given(st.floats(-10, 10), st.floats(0.0, 0.3), st.integers(0, 1000))
def test_circular_mean_recovers_the_centre(centre, spread, seed):
    rng = np.random.default_rng(seed)
    yaw = centre + rng.uniform(-spread, spread, 101)
    yaw = np.concatenate([yaw, 2 * centre - yaw])  # symmetric about the centre
    p = np.zeros((yaw.size, 6))
    p[:, 5] = (yaw + np.pi) % (2 * np.pi) - np.pi
    m = weighted_mean_pose(p, np.ones(yaw.size))[5]
    d = (m - centre + np.pi) % (2 * np.pi) - np.pi
    assert abs(d) < 1e-9


def test_weighted_moments_match_numpy_for_linear_states():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(300, 6)) * [5, 3, 1, 0.01, 0.01, 0.1]
    w = rng.uniform(0.1, 1.0, 300)
    c = weighted_covariance(p, w)
    np.testing.assert_allclose(weighted_mean_pose(p, w)[:3], np.average(p[:, :3], axis=0, weights=w), rtol=1e-12)
    np.testing.assert_allclose(c[:3, :3], np.cov(p[:, :3].T, aweights=w, bias=True), rtol=1e-9)


def test_log_marginal_likelihood_and_ess(bumpy):
    ter, m = bumpy
    pf = make_pf(ter, n=80, seed=0)
    pf.reset(m.poses_gt[0], INIT_STD * 0.2)
    pf.predict(m.odometry[1], 1.0, m.depth_attitude[1])
    prior = pf.log_weights
    ll = pf.measurement_model.log_likelihood(pf.particles, m.beams[1], m.valid[1]).loglik
    lw = prior + ll
    lse = np.log(np.sum(np.exp(lw - lw.max()))) + lw.max()
    w = np.exp(lw - lse)
    ok = pf.update(m.beams[1], m.valid[1])
    assert ok
    assert pf.diagnostics.last_log_likelihood == pytest.approx(lse, rel=1e-12)
    assert pf.diagnostics.last_ess == pytest.approx(1.0 / np.sum(w ** 2), rel=1e-9)
    assert pf.diagnostics.innovation_std > 0 and pf.diagnostics.mean_map_variance == pytest.approx(0.05)


def test_all_nan_ping_is_a_predict_only_step(bumpy):
    ter, m = bumpy
    pf = make_pf(ter, n=50)
    pf.reset(m.poses_gt[0], INIT_STD)
    w0 = pf.weights
    used = pf.step(m.odometry[1], 1.0, np.full((64, 3), np.nan), np.ones(64), m.depth_attitude[1])
    assert not used and pf.diagnostics.n_predict_only == 1 and pf.diagnostics.n_updates == 0
    np.testing.assert_array_equal(pf.weights, w0)
    assert np.all(np.isfinite(pf.estimate)) and np.all(np.isfinite(pf.covariance))
    pf.step(m.odometry[2], 1.0)  # no ping at all
    assert pf.diagnostics.n_predict_only == 2


def test_garbage_ping_fails_safely_and_respreads(bumpy):
    ter, m = bumpy
    pf = make_pf(ter, n=60, respread_after=3)
    pf.reset(m.poses_gt[0], INIT_STD * 0.1)
    garbage = m.beams[1].copy()
    garbage[:, 2] -= 1000.0  # 1 km deeper than any map: every likelihood underflows (exp < 1e-300)
    w0 = pf.weights
    for k in range(1, 3):
        assert not pf.step(m.odometry[k], 1.0, garbage, m.valid[1], m.depth_attitude[k])
    d = pf.diagnostics
    assert d.n_failed_updates == 2 and d.last_failure == 2 and d.n_respreads == 0
    np.testing.assert_array_equal(pf.weights, w0)
    spread0 = np.sqrt(pf.covariance[0, 0])
    pf.step(m.odometry[3], 1.0, garbage, m.valid[1], m.depth_attitude[3])
    assert d.n_failed_updates == 3 and d.n_respreads == 1 and d.consecutive_failures == 0
    assert np.sqrt(pf.covariance[0, 0]) > 3 * spread0  # re-spread with an inflated covariance
    assert np.all(np.isfinite(pf.particles)) and np.all(np.isfinite(d.as_array()))


def test_vehicle_off_the_map_gives_no_nan(bumpy):
    ter, m = bumpy
    pf = make_pf(ter, n=40)
    start = m.poses_gt[0].copy()
    start[:2] = [-5000.0, -5000.0]
    pf.reset(start, INIT_STD)
    for k in range(1, 12):
        pf.step(m.odometry[k], 1.0, m.beams[k], m.valid[k], m.depth_attitude[k])
        assert np.all(np.isfinite(pf.estimate)) and np.all(np.isfinite(pf.covariance))
    d = pf.diagnostics
    # Issue 16 defect 5 changed this: an off-map ping is now a failure of kind 3 (off the map),
    # counted in n_offmap_updates, and off-map failures never re-spread (before: kind 1, 2 re-spreads).
    assert d.n_failed_updates == 11 and d.last_failure == 3 and d.n_respreads == 0 and d.n_updates == 0
    assert d.n_offmap_updates == 11 and d.last_offmap_fraction == pytest.approx(1.0)


def test_randomly_broken_stream_never_produces_nan(bumpy):
    ter, m = bumpy
    pf = make_pf(ter, n=30, seed=4, roughening_scale=0.2)
    pf.reset(offset_start(m, 4), INIT_STD)
    rng = np.random.default_rng(0)
    for k in range(1, 149):
        b, v = m.beams[k].copy(), m.valid[k].copy()
        kind = rng.integers(4)
        if kind == 1:
            b[:] = np.nan
        elif kind == 2:
            b[:, 2] += rng.normal(0, 500)
        elif kind == 3:
            v[rng.random(v.size) < 0.9] = False
        pf.step(m.odometry[k], 1.0, b, v, m.depth_attitude[k])
        assert np.all(np.isfinite(pf.particles)) and np.all(np.isfinite(pf.log_weights))
    d = pf.diagnostics
    assert d.n_updates + d.n_predict_only + d.n_failed_updates == d.n_steps == 148
    assert d.n_predict_only > 0 and d.n_failed_updates > 0


def test_knobs_are_validated_and_act(bumpy):
    ter, m = bumpy
    pf = make_pf(ter, n=100)
    for name, bad in [("process_noise_scale", -1.0), ("measurement_noise_inflation", 0.0),
                      ("ess_threshold", 1.5), ("ess_threshold", 0.0), ("roughening_scale", np.nan)]:
        with pytest.raises(ValueError, match=name):
            setattr(pf, name, bad)
    pf.reset(m.poses_gt[0], INIT_STD)
    pf.process_noise_scale = 0.0
    pf.motion_model.attitude_noise_std[:] = 0.0
    before = pf.particles.copy()
    pf.predict(np.zeros(6), 1.0)
    np.testing.assert_allclose(pf.particles, before, atol=1e-12)  # no motion, no noise
    pf.ess_threshold = 1.0  # resample on every informative update
    pf.update(m.beams[1], m.valid[1])
    assert pf.diagnostics.n_resamples == 1 and np.allclose(pf.weights, 1 / 100)
    pf.measurement_noise_inflation = 4.0
    res = pf.measurement_model.log_likelihood(pf.particles, m.beams[1], m.valid[1], pf.measurement_noise_inflation)
    np.testing.assert_allclose(res.total_var, 0.05 + 4 * 0.09, rtol=1e-12)


def test_roughening_adds_spread_after_resampling(bumpy):
    ter, m = bumpy
    spreads = []
    for k in (0.0, 0.5):
        pf = make_pf(ter, n=100, seed=1, roughening_scale=k, ess_threshold=1e-6)
        pf.reset(m.poses_gt[0], INIT_STD)
        pf.update(m.beams[0], m.valid[0])  # informative weights, no automatic resampling
        assert pf.diagnostics.n_resamples == 0
        pf.resample()
        spreads.append(np.unique(pf.particles[:, 0]).size)
    assert spreads[0] < 100 and spreads[1] == 100  # duplicates are jittered apart


def test_must_reset_first_and_config_validation(bumpy):
    ter, _ = bumpy
    with pytest.raises(ValueError, match="reset"):
        make_pf(ter).predict(np.zeros(6), 1.0)
    for kw in [dict(n_particles=0), dict(resampler="nope"), dict(gate_sigma=0.0), dict(respread_after=-1),
               dict(respread_min_std=(1.0, 1.0))]:
        with pytest.raises(ValueError):
            FilterConfig(**kw)
    pf = make_pf(ter)
    with pytest.raises(ValueError, match="spread"):
        pf.reset(np.zeros(6), np.ones(4))
    pf.reset(np.zeros(6), np.diag(np.ones(6)))  # a full covariance works too
    assert pf.particles.shape == (200, 6)


_WORLD = {}


def _small_world():
    if not _WORLD:
        ter = bumpy_terrain(5, size_m=120.0)
        _WORLD["ter"], _WORLD["m"] = ter, transect(ter, start_xy=(40.0, 40.0), n_steps=4, seed=0)
    return _WORLD["ter"], _WORLD["m"]


@given(st.lists(st.sampled_from([0.0, 1.0, -1e6, 1e300, np.nan, np.inf, -np.inf]), min_size=24, max_size=24),
       st.lists(st.booleans(), min_size=64, max_size=64), st.floats(1e-3, 1e3), st.integers(0, 3))
def test_any_ping_leaves_a_valid_weighted_cloud(corrupt, mask, inflation, seed):
    ter, m = _small_world()
    pf = make_pf(ter, n=20, seed=seed, respread_after=2)
    pf.reset(m.poses_gt[1], INIT_STD)
    pf.measurement_noise_inflation = inflation
    beams = m.beams[1].copy()
    beams[:24, 2] += np.asarray(corrupt)  # NaN, inf, absurd depths in part of the swath
    for _ in range(3):
        pf.update(beams, np.asarray(mask))
    w = pf.weights
    assert np.all(np.isfinite(pf.particles)) and np.all(np.isfinite(w)) and abs(w.sum() - 1.0) < 1e-9
    assert np.all(np.isfinite(pf.diagnostics.as_array()))
    d = pf.diagnostics
    assert d.n_updates + d.n_failed_updates + d.n_predict_only == 3


def test_a_swapped_in_updater_without_norm_sq_is_gated_too(bumpy):
    ter, m = bumpy

    class Plain:
        """A third-party updater that reports only the basic PingLikelihood fields."""

        def __init__(self, inner):
            self.inner = inner

        def log_likelihood(self, particles, beams, valid=None, noise_inflation=1.0):
            res = self.inner.log_likelihood(particles, beams, valid, noise_inflation)
            res.norm_sq = None
            return res

    pf = make_pf(ter, n=30)
    pf.measurement_model = Plain(pf.measurement_model)
    pf.reset(m.poses_gt[0], INIT_STD * 0.1)
    assert pf.update(m.beams[0], m.valid[0])
    garbage = m.beams[1].copy()
    garbage[:, 2] -= 1000.0
    assert not pf.update(garbage, m.valid[1]) and pf.diagnostics.last_failure == 2


def test_models_satisfy_the_protocols_and_a_custom_motion_model_can_be_swapped_in():
    ter, _ = _small_world()
    assert isinstance(OdometryMotionModel(), MotionModel)
    assert isinstance(GPMeasurementModel(FakePredictor(ter)), MeasurementModel)

    class StandStill:
        """A user motion model: particles do not move (structural typing, no subclassing)."""

        def propagate(self, particles, odometry, dt, rng, noise_scale=1.0, depth_attitude=None):
            return np.array(particles, dtype=np.float64)

    pf = ParticleFilter(StandStill(), GPMeasurementModel(FakePredictor(ter)), FilterConfig(n_particles=10), seed=0)
    pf.reset(np.zeros(6), np.ones(6))
    before = pf.particles.copy()
    pf.predict(np.ones(6), 1.0)
    np.testing.assert_array_equal(pf.particles, before)


# ---------------------------------------------------------------------- issue 16: a bounded, honest filter
def _garbage(m, k):
    b = m.beams[k].copy()
    b[:, 2] -= 1000.0  # 1 km deeper than any map: no particle can explain it (gate)
    return b


def test_unexplainable_pings_for_1000_steps_stay_bounded(bumpy):
    """Issue 16 defect 5: repeated re-spreads compounded (x3 each; estimates reached 1.9e153 m).

    A ping stream no particle can explain, for 1,000 steps, with re-spreading never stopped
    (lost_after=0): every re-spread std stays within respread_max_std and every particle inside
    the map extent ± extent_margin_m.
    """
    ter, m = bumpy
    pf = make_pf(ter, n=100, lost_after=0)
    pf.reset(m.poses_gt[0], INIT_STD)
    x0, x1, y0, y1 = ter.extent
    mg = pf.config.extent_margin_m
    for k in range(1000):
        pf.step(np.zeros(6), 1.0, _garbage(m, 1 + k % 100), m.valid[1], m.depth_attitude[0])
        if pf.diagnostics.consecutive_failures == 0:  # just re-spread
            sd = np.sqrt(np.diag(pf.covariance)[[0, 1, 5]])
            # The sample std of 100 draws exceeds the cap by < 25 % with overwhelming probability.
            assert np.all(sd <= 1.25 * np.array(pf.config.respread_max_std)), sd
            p = pf.particles
            assert p[:, 0].min() >= x0 - mg and p[:, 0].max() <= x1 + mg
            assert p[:, 1].min() >= y0 - mg and p[:, 1].max() <= y1 + mg
    d = pf.diagnostics
    assert d.n_failed_updates == 1000 and d.n_respreads == 200 and d.n_updates == 0 and not pf.lost
    e = pf.estimate
    # Between re-spreads the cloud only diffuses (0.1 m/√s for ≤ 5 s): a metre beyond the box at most.
    assert x0 - mg - 1.0 <= e[0] <= x1 + mg + 1.0 and y0 - mg - 1.0 <= e[1] <= y1 + mg + 1.0
    assert np.all(np.isfinite(pf.covariance)) and np.all(np.isfinite(d.as_array()))


def test_lost_after_consecutive_failures_then_recovers(bumpy):
    """Issue 16 defect 5: after lost_after failures the filter is lost, stops re-spreading, and a
    successful update brings it back."""
    ter, m = bumpy
    pf = make_pf(ter, n=200, seed=1, respread_after=5, lost_after=12)
    pf.reset(m.poses_gt[0], INIT_STD * 0.2)
    for k in range(1, 31):
        pf.step(m.odometry[k], 1.0, _garbage(m, k), m.valid[k], m.depth_attitude[k])
    d = pf.diagnostics
    # Re-spreads at failures 5 and 10; lost at 12; none after that.
    assert pf.lost and d.lost == 1 and d.n_lost == 1 and d.n_respreads == 2
    assert d.failures_since_success == 30 and d.n_lost_steps == 30 - 12
    ok = False
    for k in range(31, 80):
        ok = pf.step(m.odometry[k], 1.0, m.beams[k], m.valid[k], m.depth_attitude[k]) or ok
        if ok:
            break
    assert ok and not pf.lost and d.failures_since_success == 0 and d.n_lost == 1


def test_lost_filter_follows_dead_reckoning_off_the_map(bumpy):
    """Issue 16 defect 5: a vehicle off the map fails every update as off-map, the filter reports
    lost and its estimate follows the odometry (it does not wander or get dragged to the map)."""
    ter, m = bumpy
    pf = make_pf(ter, n=60, lost_after=10)
    start = m.poses_gt[0].copy()
    start[:2] = [-3000.0, -3000.0]
    pf.reset(start, INIT_STD * 0.1)
    for k in range(1, 60):
        pf.step(m.odometry[k], m.t[k] - m.t[k - 1], m.beams[k], m.valid[k], m.depth_attitude[k])
    d = pf.diagnostics
    assert pf.lost and d.n_offmap_updates == 59 and d.n_respreads == 0 and d.last_failure == 3
    moved_gt = m.poses_gt[59, :2] - m.poses_gt[0, :2]
    moved_est = pf.estimate[:2] - start[:2]
    # Same odometry, noise-free mission: only the process noise (0.1 m/√s over 59 s, averaged
    # over 60 particles) and the initial-cloud mean separate the two displacements.
    np.testing.assert_allclose(moved_est, moved_gt, atol=3.0)


def test_respread_is_capped_and_kept_inside_the_map(bumpy):
    """Issue 16 defect 5: one re-spread of a huge cloud far off the map is pulled into the extent
    ± margin with at most respread_max_std."""
    ter, _ = bumpy
    pf = make_pf(ter, n=500, respread_max_std=(30.0, 30.0, 0.3), extent_margin_m=20.0)
    pf.reset([1e7, -1e7, -20.0, 0.0, 0.0, 0.0], [1e6, 1e6, 0.1, 0.0, 0.0, 0.5])
    pf.respread()
    x0, x1, y0, y1 = ter.extent
    p = pf.particles
    assert p[:, 0].min() >= x0 - 20.0 and p[:, 0].max() <= x1 + 20.0
    assert p[:, 1].min() >= y0 - 20.0 and p[:, 1].max() <= y1 + 20.0
    # Drawn around the clamped corner (x1 + 20, y0 - 20) then clipped: the std is at most the cap.
    sd = np.sqrt(np.diag(pf.covariance)[[0, 1, 5]])
    assert np.all(sd <= np.array([30.0, 30.0, 0.3]) * 1.1), sd


def test_failure_handling_config_is_validated():
    for kw, msg in ((dict(respread_max_std=(1.0, 1.0, 0.01)), "respread_max_std .* must be >= respread_min_std"),
                    (dict(respread_max_std=(np.inf, 1.0, 1.0)), "respread_max_std needs 3 finite"),
                    (dict(extent_margin_m=-1.0), "extent_margin_m"), (dict(offmap_threshold=1.0), "offmap_threshold"),
                    (dict(lost_after=-1), "lost_after")):
        with pytest.raises(ValueError, match=msg):
            FilterConfig(**kw)


# ----------------------------------------------------------------------------- progressive updates (issue 12)
def test_progressive_config_is_validated():
    for kw, msg in ((dict(progressive_ess=-0.1), "progressive_ess"), (dict(progressive_ess=1.0), "progressive_ess"),
                    (dict(progressive_ess=np.nan), "progressive_ess"),
                    (dict(progressive_max_stages=0), "progressive_max_stages")):
        with pytest.raises(ValueError, match=msg):
            FilterConfig(**kw)
    assert FilterConfig().progressive_ess == 0.0  # off by default: the paper's single update
    assert FilterConfig(progressive_ess=0.3, progressive_max_stages=3.0).progressive_max_stages == 3


def _ess(logw):
    w = np.exp(logw - np.max(logw))
    w = w / w.sum()
    return 1.0 / np.sum(w * w)


def test_largest_fraction_hits_the_ess_target():
    rng = np.random.default_rng(0)
    J = 200
    logw = np.full(J, -np.log(J))
    ll = -0.5 * rng.uniform(0.0, 40.0, J) ** 2  # a likelihood far narrower than the cloud
    target = 0.3 * J
    assert _ess(logw + ll) < target
    beta = _largest_fraction(logw, ll, 1.0, target)
    assert 0.0 < beta < 1.0
    # 30 bisections of (0, 1]: β is within 2^-30 of the crossing, on its feasible side.
    assert _ess(logw + beta * ll) >= target
    assert _ess(logw + (beta + 2.0 ** -29) * ll) < target
    assert _ess(logw + beta * ll) == pytest.approx(target, rel=1e-4)
    # Enough ESS for everything that is left: all of it.
    assert _largest_fraction(logw, 1e-3 * ll / np.abs(ll).max(), 0.7, target) == 0.7
    # A target no fraction can reach (the prior weights are already below it): the minimal step,
    # so that the stages still progress.
    skewed = np.log(np.r_[1.0, np.full(J - 1, 1e-9)])
    assert _largest_fraction(skewed, ll, 0.5, target) == pytest.approx(0.5e-3)


class _GaussianField:
    """A ping likelihood ``N(xy; c, sd² I)`` of the particles' position (a conjugate test updater)."""

    def __init__(self, centre, sd):
        self.c, self.sd, self.calls = np.asarray(centre, dtype=np.float64), float(sd), 0

    def log_likelihood(self, particles, beams, valid=None, noise_inflation=1.0):
        self.calls += 1
        p = np.asarray(particles, dtype=np.float64)
        r = (p[:, :2] - self.c) / self.sd
        J = p.shape[0]
        return PingLikelihood(-0.5 * np.einsum("ij,ij->i", r, r), r[:, :1], np.zeros((J, 1)), np.ones((J, 1)),
                              np.arange(1), True, np.zeros(J))


@pytest.mark.parametrize("seed", [0, 1])
def test_progressive_update_applies_the_whole_ping_once(seed):
    """Prior N(0, 15² I), likelihood N(c, 1² I): the stages' fractions must add up to one whole ping, so
    the cloud ends at the conjugate posterior N(c · 225/226, 225/226 I), not at a half or a double update."""
    J, pe = 2000, 0.3
    field = _GaussianField([3.0, -2.0], 1.0)
    pf = ParticleFilter(OdometryMotionModel(), field,
                        FilterConfig(n_particles=J, progressive_ess=pe, progressive_max_stages=20, gate_sigma=np.inf,
                                     ess_threshold=0.01), seed=seed)
    pf.reset(np.zeros(6), np.array([15.0, 15.0, 0.1, 0.01, 0.01, 0.05]))
    assert pf.update(np.zeros((1, 3)))
    d = pf.diagnostics
    stages = d.n_progressive_stages
    assert 1 <= stages < 19 and field.calls == stages + 1 and d.n_resamples == stages  # one evaluation per stage
    post_var = 1.0 / (1.0 / 225.0 + 1.0)
    # The mean: MC error ≈ sqrt(post_var / ESS) ≈ 0.02 m with ESS ≳ 0.3 J; 0.2 m leaves room for the
    # resampling noise of the stages.
    np.testing.assert_allclose(pf.estimate[:2], np.array([3.0, -2.0]) * 225.0 / 226.0, atol=0.2)
    # The variance: each stage's regularised jitter (h² ≈ 0.11 of the cloud's covariance at J = 2000)
    # inflates it by ~10 % (measured 1.07-1.16 m² against 0.996); half the ping would give ≈ 2 m²,
    # a double one ≈ 0.5 m², so [0.9, 1.35] × the posterior separates them.
    v = np.diag(pf.covariance)[:2]
    assert np.all((v > 0.9 * post_var) & (v < 1.35 * post_var)), v
    # The last stage kept the ESS at or above the target (it was not forced by the stage cap).
    assert d.last_ess >= pe * J


def _first_pings(pe, seed, ter, m, n_pings):
    pf = ParticleFilter(OdometryMotionModel(), GPMeasurementModel(FakePredictor(ter, 1e-6), 0.3),
                        FilterConfig(n_particles=60, progressive_ess=pe), seed=seed)
    pf.reset(m.poses_gt[0], np.array([15.0, 15.0, 0.1, 0.01, 0.01, 0.05]))
    pf.update(m.beams[0], m.valid[0])
    ess0, stages0 = pf.diagnostics.last_ess, pf.diagnostics.n_progressive_stages
    for k in range(1, n_pings):
        pf.step(m.odometry[k], m.t[k] - m.t[k - 1], m.beams[k], m.valid[k], m.depth_attitude[k])
    return float(np.linalg.norm(pf.estimate[:2] - m.poses_gt[n_pings - 1, :2])), ess0, stages0


def test_progressive_updates_do_not_collapse_on_the_nearest_particle():
    """An exact map (variance 1e-6 m²), 60 particles in a 15 m cloud: one update collapses the cloud on
    the particle nearest the truth (ESS 2-5 of 60 after the first ping) and, with nothing near the
    truth left, often stays on a wrong pose; progressive stages keep ESS ≥ 0.3 J and move the cloud.

    Measured (8 filter seeds, error after 40 pings, missions of seeds 1/2/3): single update mean
    5.1/1.7/2.1 m (2/1/1 of 8 runs > 2 m away), progressive 0.33/0.37/0.42 m (all < 2 m). After the
    first ping alone the two are alike (mean 5.6-7.4 m against 7.3-7.8 m): one swath leaves the
    along-track position ambiguous, so the gain is in not collapsing, which shows over the next pings.
    The bound, half the single update's mean error, holds with a factor 2.5-8 to spare.
    """
    ter = bumpy_terrain(0)
    m = transect(ter, n_steps=41, seed=1)
    single = [_first_pings(0.0, s, ter, m, 40) for s in range(8)]
    prog = [_first_pings(0.3, s, ter, m, 40) for s in range(8)]
    e1, e2 = np.array([r[0] for r in single]), np.array([r[0] for r in prog])
    print(f"error after 40 pings: single {np.round(e1, 2)}, progressive {np.round(e2, 2)}")
    assert max(r[1] for r in single) < 0.3 * 60  # the single update collapses
    assert all(r[2] >= 1 for r in prog) and all(r[2] == 0 for r in single)  # stages counted, none when off
    assert min(r[1] for r in prog) >= 0.3 * 60 * (1 - 1e-9)  # ESS target kept (the 6-stage cap not hit)
    assert e2.mean() < 0.5 * e1.mean() and e2.max() < 2.0
