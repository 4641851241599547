"""The compiled kernels equal the numpy functions they replace (agents.batched_kernels)."""

from __future__ import annotations

import numpy as np
import pytest

from agents import batched_kernels as K
from agents.particle_filter import weighted_covariance, weighted_mean_pose
from auvgp_env.sim.dead_reckoning import propagate_poses
from auvgp_env.sim.geometry import rotation_matrix
from auvgp_env.sim.se3 import so3_exp
from maps.calibration import MapCalibration
from maps.raster import RasterPredictor

pytestmark = [pytest.mark.portability, pytest.mark.skipif(not K.HAVE_NUMBA, reason="numba (the 'fast' extra) is not installed")]

# The kernels evaluate the same formulas in the same order as numpy; what differs is how a
# compiler contracts or orders a few sums (and a 32-term dot product), so values agree to a few
# ulps: 1e-12 relative on quantities of order 1-1000 leaves a margin of ~1000 ulps.
REL = 1e-12


def _raster(calibrated: bool, res: float = 2.0) -> RasterPredictor:
    rng = np.random.default_rng(0)
    r = RasterPredictor.__new__(RasterPredictor)
    r.extent = (0.0, 100.0, -50.0, 60.0)
    r.resolution_m, r.margin_m = res, 10.0
    r.x = -10.0 + res * np.arange(61)
    r.y = -60.0 + res * np.arange(66)
    r.mean_grid = -40.0 + rng.normal(size=(66, 61))
    r.var_grid = rng.random((66, 61))
    r.noise, r.prior_mean, r.prior_variance = 0.3, -42.0, 9.0
    r.calibration = MapCalibration(1.7, 0.2, None) if calibrated else MapCalibration(1.0, 0.0, None)
    r._m, r._v = r.mean_grid.reshape(-1).copy(), r.var_grid.reshape(-1).copy()
    r.covariance_source = None
    r.reset_counters()
    return r


def _poses(R, J, rng):
    P = np.zeros((R, J, 6))
    P[..., 0] = rng.uniform(-40, 140, (R, J))  # some particles off the grid and off the extent
    P[..., 1] = rng.uniform(-80, 90, (R, J))
    P[..., 2] = -20.0
    P[..., 3:5] = rng.normal(0, 0.05, (R, J, 2))
    P[..., 5] = rng.uniform(-np.pi, np.pi, (R, J))
    return P


@pytest.mark.parametrize("calibrated", [False, True])
@pytest.mark.parametrize("correlated", [False, True])
@pytest.mark.parametrize("include_noise", [False, True])
@pytest.mark.parametrize("res", [2.0, 1.7])  # 1.7 m: its reciprocal is inexact (kernel and predict both multiply)
def test_raster_ping_equals_numpy(calibrated, correlated, include_noise, res):
    rng = np.random.default_rng(1)
    pred = _raster(calibrated, res)
    R, J, n = 3, 17, 9
    P = _poses(R, J, rng)
    P[0, 0, 0] = np.nan  # a NaN particle: NaN map answer, counted off the map
    body = rng.normal(size=(R, n, 3)) * [0, 15, 2] + [0, 0, -20]
    sd = rng.uniform(0.5, 2.0, (R, n))
    Linv = np.tril(rng.normal(size=(R, n, n))) + 3 * np.eye(n)
    add = rng.uniform(0.1, 1.0, R)
    ext = np.array(pred.extent)
    out = K.raster_ping(P, body, pred, ext, sd, Linv.transpose(0, 2, 1), add, correlated, include_noise)
    Rm = rotation_matrix(P[..., 3], P[..., 4], P[..., 5])
    pts = np.matmul(body[:, None], Rm.transpose(0, 1, 3, 2)) + P[..., None, :3]
    mu, var = pred.predict(pts[..., :2], include_noise=include_noise)
    var = np.maximum(var, 0.0)
    r = pts[..., 2] - mu
    s2 = var + add[:, None, None]
    x = np.einsum("rjb,rab->rja", r / sd[:, None, :], Linv)
    quad = (x * x).sum(-1) if correlated else (r * r / s2).sum(-1) + np.log(s2).sum(-1)
    off = (~np.isfinite(mu) | (pts[..., 0] < ext[0]) | (pts[..., 0] > ext[1]) | (pts[..., 1] < ext[2])
           | (pts[..., 1] > ext[3])).mean(-1)
    ok = np.isfinite(r).all(-1)
    want = [quad, (r * r / s2).sum(-1), r.sum(-1), (r * r).sum(-1), var.sum(-1)]
    for i, w in enumerate(want):
        np.testing.assert_allclose(out[..., i][ok], w[ok], rtol=REL, atol=1e-9)
    # A count over n in both (exact); only a point within an ulp of the extent's edge could flip it.
    np.testing.assert_array_equal(out[..., 5], off)
    np.testing.assert_array_equal(out[..., 6] > 0, ~ok)
    assert not ok[0, 0] and ok[1:].all() and 0 < off.mean() < 1  # both branches were exercised


def test_propagate_equals_propagate_poses_including_gimbal_lock():
    rng = np.random.default_rng(2)
    R, J = 4, 50
    P = _poses(R, J, rng)
    P[0, :5, 4] = np.pi / 2  # pitch at the singularity
    odo = rng.normal(size=(R, 6)) * [1.5, 0.1, 0.05, 0.02, 0.02, 0.1]
    dt = rng.uniform(0.5, 2.0, R)
    got = K.propagate(P, so3_exp(odo[:, 3:] * dt[:, None]), odo[:, :3] * dt[:, None])
    want = propagate_poses(P, odo[:, None, :], dt[:, None])
    np.testing.assert_allclose(got, want, rtol=REL, atol=1e-12)


def test_weighted_moments_equal_the_single_filter_formulas():
    rng = np.random.default_rng(3)
    P = _poses(3, 40, rng)
    P[1, :, 5] = np.pi - np.abs(rng.normal(0, 0.01, 40))  # headings around the ±π wrap
    LW = rng.normal(size=(3, 40))
    m, C = K.weighted_moments(P, LW)
    for k in range(3):
        w = np.exp(LW[k])
        mk = weighted_mean_pose(P[k], w)
        np.testing.assert_allclose(m[k], mk, rtol=REL, atol=1e-12)
        np.testing.assert_allclose(C[k], weighted_covariance(P[k], w, mk), rtol=1e-10, atol=1e-12)
