"""Tests of auvgp_env.sim.vehicle_batch: each row equals the single-vehicle function bit for bit.

Exact equality (``np.array_equal``, NaN = NaN) is the contract, not a tolerance: the vector
environment's episodes must be the single environment's, and a particle filter fed beams that
differ in the last bit can resample differently and diverge.
"""

import numpy as np
import pytest

from auvgp_env.sim import raycast
from auvgp_env.sim.dead_reckoning import DRNoise, corrupt_step
from auvgp_env.sim.geometry import rotation_matrix
from auvgp_env.sim.sonar import SonarConfig, _beam_geometry, simulate_pings
from auvgp_env.sim.terrain_gen import make_terrain
from auvgp_env.sim.vehicle import kinematic_step
from auvgp_env.sim.vehicle_batch import corrupt_step_batch, kinematic_step_batch, simulate_pings_batch

# Two arithmetic paths compared (make test-portable reruns these, tests/conftest.py).
pytestmark = pytest.mark.portability


@pytest.fixture(scope="module")
def terrain():
    return make_terrain("hills_and_ridges", 0)  # the envs' default seabed, 1 km², 2 m cells


def _poses(terrain, n, rng, altitude=20.0, margin=60.0, tilt=0.0):
    """Poses over and around the terrain (some off it), at ``altitude`` above the seabed where over it."""
    x0, x1, y0, y1 = terrain.extent
    P = np.zeros((n, 6))
    P[:, 0] = rng.uniform(x0 - margin, x1 + margin, n)
    P[:, 1] = rng.uniform(y0 - margin, y1 + margin, n)
    h = terrain.height(P[:, 0], P[:, 1])
    P[:, 2] = np.where(np.isfinite(h), h + altitude * rng.uniform(0.3, 1.5, n), -30.0)
    P[:, 3:5] = rng.normal(0.0, tilt, (n, 2))
    P[:, 5] = rng.uniform(-np.pi, np.pi, n)
    return P


def _same(a, b):
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)


def test_kinematic_step_rows_equal_single(terrain):
    rng = np.random.default_rng(1)
    E = 200
    P = _poses(terrain, E, rng)
    P[:3, 2] = [-1.0, -2.0, -2.5]  # at / above the shallowest depth: the min_depth cap
    speed, rate = rng.uniform(0.5, 2.5, E), rng.uniform(-0.2, 0.2, E)
    for dt, alt in ((1.0, 20.0), (0.37, 7.5)):
        new, odo = kinematic_step_batch(P, speed, rate, dt, terrain, alt)
        for k in range(E):
            p1, o1 = kinematic_step(P[k], float(speed[k]), float(rate[k]), dt, terrain, alt)
            assert _same(new[k], p1) and _same(odo[k], o1), k
    # Scalars broadcast; off the terrain the depth is held (w = 0).
    new, odo = kinematic_step_batch(P, 1.5, 0.0, 1.0, terrain, 20.0)
    off = ~terrain.contains(new[:, 0], new[:, 1])
    assert off.any() and np.all(odo[off, 2] == 0.0) and np.all(new[off, 2] == P[off, 2])


def test_corrupt_step_rows_equal_single_and_draw_from_own_stream():
    rng = np.random.default_rng(2)
    E = 50
    odo, pose = rng.normal(size=(E, 6)), rng.normal(size=(E, 6))
    noise = DRNoise(yaw_rate_std=2e-3, other_std=(0.01, 0.02, 0.03, 1e-3, 2e-3))
    seeds = rng.integers(0, 2**32, E)
    gens = [np.random.default_rng(s) for s in seeds]
    o_b, da_b = corrupt_step_batch(odo, pose, noise, gens)
    for k in range(E):
        g = np.random.default_rng(seeds[k])
        o1, da1 = corrupt_step(odo[k], pose[k], noise, g)
        assert _same(o_b[k], o1) and _same(da_b[k], da1)
        # Each stream advanced by exactly the single call's 9 normals.
        assert gens[k].standard_normal() == g.standard_normal()


@pytest.mark.parametrize("n_beams, swath, tilt", [(32, 120.0, 0.0), (33, 150.0, 0.08), (1, 120.0, 0.05)])
def test_pings_rows_equal_single(terrain, n_beams, swath, tilt):
    """The env's sonar (32 beams) and odd ones; poses over, near and off the map, level and tilted."""
    rng = np.random.default_rng(3 + n_beams)
    E = 300
    P = _poses(terrain, E, rng, tilt=tilt)
    P[0, :3] = [-500.0, -500.0, -30.0]  # far off the terrain: every beam misses
    sonar = SonarConfig(n_beams=n_beams, swath_deg=swath, mount_xyz=(0.3, -0.1, 0.2), mount_rpy=(0.0, 0.02, 0.01))
    seeds = rng.integers(0, 2**32, E)
    gens = [np.random.default_rng(s) for s in seeds]
    pb = simulate_pings_batch(terrain, P, sonar, gens)
    assert pb.beams.shape == (E, n_beams, 3) and pb.valid.shape == (E, n_beams)
    assert not pb.valid[0].any() and 0.3 < pb.valid.mean() < 1.0  # misses and returns both exercised
    for k in range(E):
        g = np.random.default_rng(seeds[k])
        p1 = simulate_pings(terrain, P[k:k + 1], sonar, g)
        assert _same(pb.beams[k], p1.beams[0]) and _same(pb.ranges[k], p1.ranges[0])
        assert _same(pb.valid[k], p1.valid[0])
        assert gens[k].random() == g.random()  # the same draws consumed


def test_pings_marcher_pings_equal_single(terrain):
    """Pings of many wide beams take the ray caster's marcher, alone and batched; mixed with dense ones."""
    rng = np.random.default_rng(4)
    E = 12
    P = _poses(terrain, E, rng, margin=-100.0, tilt=0.3)
    sonar = SonarConfig(n_beams=400, swath_deg=170.0)
    seeds = rng.integers(0, 2**32, E)
    B = sonar.n_beams
    # Which pings the single cast sends to the marcher (B * (kmax + 1) > the dense budget).
    _, d_body, _ = _beam_geometry(sonar)
    R = rotation_matrix(P[:, 3], P[:, 4], P[:, 5])
    d = np.einsum("tij,bj->tbi", R, d_body).reshape(-1, 3)
    o = np.repeat(P[:, :3], B, axis=0)
    t0, t1 = terrain._clip_interval(o, d, sonar.max_range)
    span = np.maximum(t1 - t0, 0.0)
    kmax = np.ceil(span / terrain._march_step(d, span)).reshape(E, B).max(axis=1)
    marcher = B * (kmax + 1) > raycast._DENSE_BUDGET
    assert marcher.any() and not marcher.all()
    pb = simulate_pings_batch(terrain, P, sonar, [np.random.default_rng(s) for s in seeds])
    for k in range(E):
        p1 = simulate_pings(terrain, P[k:k + 1], sonar, np.random.default_rng(seeds[k]))
        assert _same(pb.beams[k], p1.beams[0]) and _same(pb.valid[k], p1.valid[0]), k


def test_dense_grouping_keeps_rows_exact(terrain, monkeypatch):
    """Groups of one ray each and one group of every ray give the single casts' bits too."""
    rng = np.random.default_rng(5)
    E = 40
    P = _poses(terrain, E, rng, altitude=35.0, tilt=0.1)  # varied sample counts per ping
    sonar = SonarConfig(n_beams=32)
    seeds = rng.integers(0, 2**32, E)
    ref = [simulate_pings(terrain, P[k:k + 1], sonar, np.random.default_rng(seeds[k])) for k in range(E)]
    for budget in (1, 1 << 30):
        monkeypatch.setattr(raycast, "_DENSE_BATCH_BUDGET", budget)
        pb = simulate_pings_batch(terrain, P, sonar, [np.random.default_rng(s) for s in seeds])
        assert all(_same(pb.beams[k], ref[k].beams[0]) for k in range(E))


def test_bad_inputs_are_clear_errors(terrain):
    sonar = SonarConfig(n_beams=4)
    g = [np.random.default_rng(0)]
    with pytest.raises(ValueError, match=r"poses must have shape \(E, 6\)"):
        simulate_pings_batch(terrain, np.zeros(6), sonar, g)
    with pytest.raises(ValueError, match="finite"):
        simulate_pings_batch(terrain, np.full((1, 6), np.nan), sonar, g)
    with pytest.raises(ValueError, match="rngs must be 2 numpy.random.Generator"):
        simulate_pings_batch(terrain, np.zeros((2, 6)), sonar, g)
    with pytest.raises(ValueError, match=r"speed must be a scalar or have shape \(3,\)"):
        kinematic_step_batch(np.zeros((3, 6)), [1.0, 2.0], 0.0, 1.0, terrain, 20.0)
    with pytest.raises(ValueError, match="same number of rows"):
        corrupt_step_batch(np.zeros((2, 6)), np.zeros((3, 6)), DRNoise(), g * 3)
    # No vehicles: empty outputs, nothing drawn.
    pb = simulate_pings_batch(terrain, np.zeros((0, 6)), sonar, [])
    assert pb.beams.shape == (0, 4, 3) and pb.valid.shape == (0, 4)
    o, da = corrupt_step_batch(np.zeros((0, 6)), np.zeros((0, 6)), DRNoise(), [])
    assert o.shape == (0, 6) and da.shape == (0, 3)
