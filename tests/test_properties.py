"""Cross-module hypothesis property tests (issue 16, "Must show"): random poses, pings and covariances.

* uncertainty propagation (EKF then sigma points) never outputs NaN for finite input, and its
  covariances are symmetric PSD;
* the particle filter, fed random odometry and random (partly faulty) pings, keeps its weights
  finite and normalised and its estimate and covariance finite (covariance PSD);
* geometry round trips: georeference and its inverse, pose <-> matrix, odometry <-> poses.

The per-module properties live in the modules' own test files (test_geometry, test_propagate,
test_particle_filter, test_faults); these chain the modules the way a mission does. Budgets come
from the "ci" hypothesis profile (tests/conftest.py).
"""

from __future__ import annotations

import functools

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from agents.pf_agent import PFSettings, make_pf_agent
from auvgp_env.sim.dead_reckoning import integrate_odometry, odometry_from_poses
from auvgp_env.sim.faults import FaultConfig, inject_ping_faults
from auvgp_env.sim.geometry import georeference, matrix_to_pose, pose_to_matrix, rotation_matrix
from auvgp_env.sim.sonar import SonarConfig
from auvgp_env.sim.terrain_gen import make_terrain
from auvgp_env.uncertainty.ekf import ekf_dr_covariance, odometry_noise_covariance
from auvgp_env.uncertainty.sigma_points import propagate_beams
from maps.ground_truth import GroundTruthPredictor

seeds = st.integers(0, 2**31 - 1)
# Roll/pitch stay inside +-1.4 rad: the Euler chart is singular at +-pi/2 pitch (documented in geometry).
poses = st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4), st.floats(-200, 0), st.floats(-0.5, 0.5),
                  st.floats(-1.4, 1.4), st.floats(-np.pi, np.pi))


@functools.cache
def _predictor() -> GroundTruthPredictor:
    """The true seabed as the map (built once: hypothesis calls the test body many times)."""
    return GroundTruthPredictor(make_terrain("hills_and_ridges", 0))


def _psd(C: np.ndarray, tol: float) -> bool:
    sym = np.allclose(C, np.swapaxes(C, -1, -2), atol=tol)
    return bool(sym and np.linalg.eigvalsh(0.5 * (C + np.swapaxes(C, -1, -2))).min() >= -tol)


# ------------------------------------------------------------------------- uncertainty propagation
@given(seeds, st.integers(2, 40), st.floats(1e-4, 0.2), st.floats(0.1, 5.0), st.floats(1e-3, 3.0))
def test_propagation_chain_is_finite_and_psd(seed, T, yaw_std, speed, dt_scale):
    """Random odometry, stamps and noise levels: W_t and every beam covariance finite, symmetric PSD."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(np.concatenate([[0.0], rng.uniform(0.05, 1.0, T - 1) * dt_scale]))
    odo = np.zeros((T, 6))
    odo[1:, 0] = speed * rng.uniform(0.5, 1.5, T - 1)
    odo[1:, 1:3] = rng.normal(0, 0.1, (T - 1, 2))
    odo[1:, 3:] = rng.normal(0, 0.05, (T - 1, 3))
    pose0 = np.array([*rng.uniform(-500, 500, 2), -20.0, *rng.normal(0, 0.05, 2), rng.uniform(-np.pi, np.pi)])
    dr = integrate_odometry(pose0, odo, t)
    Q = odometry_noise_covariance(yaw_std, 1.0, np.full(3, 0.01), np.full(2, 1e-3))
    W = ekf_dr_covariance(dr, odo, t, Q, np.full(6, 1e-4))
    assert np.all(np.isfinite(W)) and _psd(W, 1e-9 * max(1.0, float(np.abs(W).max())))
    B = 12
    ang = np.linspace(-1.0, 1.0, B)
    rng_m = rng.uniform(5, 150, (T, B))
    beams = np.stack([np.zeros((T, B)), rng_m * np.sin(ang), -rng_m * np.cos(ang)], axis=-1)
    valid = rng.random((T, B)) > 0.2
    beams[~valid] = np.nan
    ui = propagate_beams(dr, W, beams, valid, range_std=float(rng.uniform(0, 0.5)))
    assert len(ui) == int(valid.sum())
    assert np.all(np.isfinite(ui.mean)) and np.all(np.isfinite(ui.cov))
    # Tolerance: sigma-point sums of metre-scale terms round at ~1e-12 relative to the largest entry.
    assert _psd(ui.cov, 1e-9 * max(1.0, float(np.abs(ui.cov).max())))


@given(poses, st.lists(st.floats(-0.5, 0.5), min_size=21, max_size=21), seeds)
def test_propagation_of_any_psd_covariance(pose, entries, seed):
    """Any PSD pose covariance (random factor, possibly rank-deficient) gives finite PSD beam covariances."""
    rng = np.random.default_rng(seed)
    L = np.zeros((6, 6))
    L[np.tril_indices(6)] = entries  # a random Cholesky-like factor; zeros on the diagonal = rank loss
    W = (L @ L.T)[None]
    beams = np.stack([np.zeros(8), rng.uniform(-40, 40, 8), -rng.uniform(5, 80, 8)], axis=-1)[None]
    ui = propagate_beams(np.asarray(pose)[None], W, beams)
    assert np.all(np.isfinite(ui.mean)) and np.all(np.isfinite(ui.cov))
    assert _psd(ui.cov, 1e-9 * max(1.0, float(np.abs(ui.cov).max())))


# ------------------------------------------------------------------------- particle filter
@given(seeds, st.floats(0, 0.3), st.floats(0, 0.3), st.floats(0, 0.5), st.floats(0.0, 3.0))
def test_filter_weights_stay_normalised_under_random_faulty_pings(seed, nan_rate, outlier_rate, drop, spread):
    """Random start, odometry and pings with NaN/inf/outlier beams and dropped pings: after every
    step the weights are finite, >= 0 and sum to 1; estimate finite; covariance PSD."""
    pred = _predictor()
    rng = np.random.default_rng(seed)
    sonar = SonarConfig(n_beams=16)
    agent = make_pf_agent(pred, PFSettings(particles=64, beams_per_ping=16), sonar)
    pose = np.array([*rng.uniform(100, 900, 2), -20.0, 0.0, 0.0, rng.uniform(-np.pi, np.pi)])
    agent.reset(pose, seed=seed, initial_std=np.array([15 * spread + 0.1, 15 * spread + 0.1, 0.1, 0.01, 0.01, 0.05]))
    f = agent.filter
    cfg = FaultConfig(nan_beam_rate=nan_rate, inf_beam_rate=nan_rate / 2, outlier_beam_rate=outlier_rate,
                      drop_ping_rate=drop)
    ang = np.linspace(-1.0, 1.0, 16)
    for _ in range(6):
        odo = np.array([rng.uniform(0, 3), rng.normal(0, 0.2), 0.0, 0.0, 0.0, rng.normal(0, 0.1)])
        f.predict(odo, float(rng.uniform(0.1, 2.0)), np.array([-20.0, 0.0, 0.0]))
        r = rng.uniform(5, 60, 16)
        beams = np.stack([np.zeros(16), r * np.sin(ang), -r * np.cos(ang)], axis=-1)
        b, v, _ = inject_ping_faults(beams, np.ones(16, bool), cfg, rng)
        f.update(b, v)
        w = f.weights
        assert np.all(np.isfinite(w)) and np.all(w >= 0)
        assert abs(w.sum() - 1.0) < 1e-9  # normalised up to float64 summation rounding over 64 weights
        assert np.all(np.isfinite(f.estimate)) and np.all(np.isfinite(f.particles))
        C = f.covariance
        assert np.all(np.isfinite(C)) and _psd(C, 1e-9 * max(1.0, float(np.abs(C).max())))
        assert 1.0 - 1e-9 <= f.ess <= f.n_particles + 1e-9


# ------------------------------------------------------------------------- geometry round trips
@given(poses, seeds)
def test_georeference_inverts(pose, seed):
    """Sensor -> map by georeference, back by the inverse transform: the beams come back (1e-9 m at 1e4 m)."""
    rng = np.random.default_rng(seed)
    beams = rng.uniform(-100, 100, (10, 3))
    mount_xyz, mount_rpy = rng.uniform(-1, 1, 3), rng.uniform(-0.3, 0.3, 3)
    p = np.asarray(pose)
    pts = georeference(p, beams, mount_xyz, mount_rpy)
    R = rotation_matrix(p[3], p[4], p[5])
    Rm = rotation_matrix(*mount_rpy)
    back = ((pts - p[:3]) @ R - mount_xyz) @ Rm
    np.testing.assert_allclose(back, beams, atol=1e-9)


@given(poses)
def test_pose_matrix_round_trip(pose):
    p = np.asarray(pose)
    q = matrix_to_pose(pose_to_matrix(p))
    np.testing.assert_allclose(q[:3], p[:3], atol=1e-9)
    np.testing.assert_allclose(rotation_matrix(*q[3:]), rotation_matrix(*p[3:]), atol=1e-12)


@given(seeds, st.integers(2, 30))
def test_odometry_poses_round_trip(seed, T):
    """Random smooth trajectories: odometry_from_poses then integrate_odometry recovers the poses."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(np.concatenate([[0.0], rng.uniform(0.1, 2.0, T - 1)]))
    odo = np.zeros((T, 6))
    odo[1:, :3] = rng.normal(0, 1.0, (T - 1, 3))
    odo[1:, 3:] = rng.normal(0, 0.2, (T - 1, 3))
    P = integrate_odometry(np.array([*rng.uniform(-1e3, 1e3, 3), 0.1, -0.2, 1.0]), odo, t)
    np.testing.assert_allclose(odometry_from_poses(P, t)[1:], odo[1:], atol=1e-8)
    np.testing.assert_allclose(integrate_odometry(P[0], odometry_from_poses(P, t), t), P, atol=1e-8)
