"""Tests for auvgp_env.sim.terrain.Terrain: validation, bilinear queries and ray casting (auvgp_env.sim.raycast)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from auvgp_env.sim import raycast as raycast_mod
from auvgp_env.sim.terrain import Terrain

# Both ray-casting paths: 0 forces the marcher, 1 << 40 the dense small-batch path.
_BOTH_PATHS = pytest.mark.parametrize("budget", [0, 1 << 40], ids=["march", "dense"])


def _plane(a: float = 0.05, b: float = -0.03, c: float = -40.0, n: int = 101, cell: float = 2.0) -> Terrain:
    """Plane z = c + a x + b y on [0, (n-1) cell]^2; bilinear interpolation reproduces it exactly."""
    x = np.arange(n) * cell
    y = np.arange(n) * cell
    X, Y = np.meshgrid(x, y)
    return Terrain(c + a * X + b * Y, x, y, name="plane")


def _plane_hit(o, d, a, b, c):
    """Analytic range along unit direction d to the plane z = c + a x + b y."""
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    return (c + a * o[:, 0] + b * o[:, 1] - o[:, 2]) / (d[:, 2] - a * d[:, 0] - b * d[:, 1])


def _rough(seed: int = 0, n: int = 201, cell: float = 2.0) -> Terrain:
    rng = np.random.default_rng(seed)
    x = np.arange(n) * cell
    X, Y = np.meshgrid(x, x)
    z = -45 + 6 * np.sin(X / 31.0) * np.cos(Y / 19.0) + 3 * np.sin((X - 2 * Y) / 9.0)
    z += rng.normal(0, 0.3, z.shape)
    return Terrain(z, x, x, name="rough")


# ----------------------------------------------------------------------------- construction
def test_properties_and_readonly():
    t = _plane(n=11, cell=2.0)
    assert t.shape == (11, 11)
    assert t.extent == (0.0, 20.0, 0.0, 20.0)
    assert t.resolution == (2.0, 2.0)
    assert t.name == "plane"
    assert t.metadata == {}
    zmin, zmax = t.depth_range
    assert zmin == pytest.approx(t.z.min()) and zmax == pytest.approx(t.z.max())
    for arr in (t.x, t.y, t.z):
        assert arr.dtype == np.float64
        with pytest.raises(ValueError):
            arr[0] = 1.0
    assert "plane" in repr(t)


def test_input_is_copied():
    z = np.full((3, 3), -20.0)
    t = Terrain(z, [0, 1, 2], [0, 1, 2])
    z[0, 0] = 0.0
    assert t.z[0, 0] == -20.0


@pytest.mark.parametrize(
    "z,x,y,match",
    [
        (np.zeros((0, 0)), [], [], "at least a 2x2"),
        (np.zeros((1, 1)), [0.0], [0.0], "at least a 2x2"),
        (np.zeros((1, 5)), np.arange(5.0), [0.0], "at least a 2x2"),
        (np.zeros(5), np.arange(5.0), [0.0], "2-D"),
        (np.zeros((3, 4)), np.arange(3.0), np.arange(4.0), "shape"),
        (np.zeros((3, 3)), [0.0, 2.0, 1.0], [0.0, 1.0, 2.0], "x coordinates must be strictly increasing"),
        (np.zeros((3, 3)), [0.0, 1.0, 2.0], [2.0, 1.0, 0.0], "y coordinates must be strictly increasing"),
        (np.zeros((3, 3)), [0.0, 1.0, 1.0], [0.0, 1.0, 2.0], "x coordinates must be strictly increasing"),
        (np.zeros((3, 3)), [0.0, 1.0, 3.0], [0.0, 1.0, 2.0], "uniformly spaced"),
        (np.zeros((3, 3)), [0.0, np.nan, 2.0], [0.0, 1.0, 2.0], "NaN"),
    ],
)
def test_bad_grids_rejected(z, x, y, match):
    with pytest.raises(ValueError, match=match):
        Terrain(z, x, y)


def test_nan_holes_point_at_fill_option():
    z = np.full((4, 4), -30.0)
    z[1, 2] = np.nan
    z[3, 3] = np.nan
    with pytest.raises(ValueError, match=r"2 NaN.*fill_holes"):
        Terrain(z, np.arange(4.0), np.arange(4.0))


def test_metadata_must_be_json():
    with pytest.raises(ValueError, match="JSON"):
        Terrain(np.zeros((2, 2)), [0, 1], [0, 1], metadata={"a": object()})
    t = Terrain(np.zeros((2, 2)), [0, 1], [0, 1], metadata={"seed": 3, "src": "x"})
    assert t.metadata == {"seed": 3, "src": "x"}


# ----------------------------------------------------------------------------- height / gradient
def _bilinear_terrain():
    # z = c + a x + b y + e x y is reproduced exactly by bilinear interpolation on any grid.
    x = np.linspace(-10.0, 30.0, 21)
    y = np.linspace(5.0, 35.0, 16)
    X, Y = np.meshgrid(x, y)
    f = lambda X, Y: -30 + 0.1 * X - 0.2 * Y + 0.003 * X * Y  # noqa: E731
    return Terrain(f(X, Y), x, y), f


@given(
    st.floats(-10.0, 30.0, allow_nan=False), st.floats(5.0, 35.0, allow_nan=False)
)
def test_height_and_gradient_exact_on_bilinear_function(px, py):
    t, f = _bilinear_terrain()
    # Exact up to float rounding of ~40 m magnitudes: 1e-9 m.
    assert t.height(px, py) == pytest.approx(f(px, py), abs=1e-9)
    gx, gy = t.gradient(px, py)
    assert gx == pytest.approx(0.1 + 0.003 * py, abs=1e-9)
    assert gy == pytest.approx(-0.2 + 0.003 * px, abs=1e-9)


def test_height_at_nodes_and_broadcasting():
    t = _rough(n=21)
    X, Y = np.meshgrid(t.x, t.y)
    np.testing.assert_allclose(t.height(X, Y), t.z, atol=1e-12)
    h = t.height(t.x[:, None], t.y[None, :3])
    assert h.shape == (t.x.size, 3)
    assert np.ndim(t.height(1.0, 1.0)) == 0


def test_outside_is_nan_and_contains():
    t = _plane(n=11)
    xs = np.array([-0.1, 0.0, 10.0, 20.0, 20.1, np.nan, 5.0])
    ys = np.array([5.0, 5.0, 10.0, 20.0, 5.0, 5.0, -1.0])
    inside = np.array([False, True, True, True, False, False, False])
    np.testing.assert_array_equal(t.contains(xs, ys), inside)
    h = t.height(xs, ys)
    np.testing.assert_array_equal(np.isfinite(h), inside)
    gx, gy = t.gradient(xs, ys)
    np.testing.assert_array_equal(np.isfinite(gx), inside)
    np.testing.assert_array_equal(np.isfinite(gy), inside)


def test_gradient_matches_finite_difference_of_height():
    t = _rough()
    rng = np.random.default_rng(1)
    # Keep points away from cell edges so the central difference stays inside one cell.
    i = rng.integers(0, t.shape[1] - 1, 500)
    j = rng.integers(0, t.shape[0] - 1, 500)
    px = t.x[i] + rng.uniform(0.2, 0.8, 500) * 2.0
    py = t.y[j] + rng.uniform(0.2, 0.8, 500) * 2.0
    h = 1e-4
    fdx = (t.height(px + h, py) - t.height(px - h, py)) / (2 * h)
    fdy = (t.height(px, py + h) - t.height(px, py - h)) / (2 * h)
    gx, gy = t.gradient(px, py)
    # The interpolant is quadratic within a cell, so the central difference is exact up to
    # rounding (~1e-12 m / 1e-4 m = 1e-8).
    np.testing.assert_allclose(gx, fdx, atol=1e-6)
    np.testing.assert_allclose(gy, fdy, atol=1e-6)


def test_sample_grid():
    t = _plane(n=11)
    X, Y, Z = t.sample_grid(7)
    assert X.shape == Y.shape == Z.shape == (7, 7)
    assert X[0, 0] == 0.0 and X[0, -1] == 20.0 and Y[-1, 0] == 20.0
    np.testing.assert_allclose(Z, -40 + 0.05 * X - 0.03 * Y, atol=1e-12)
    with pytest.raises(ValueError):
        t.sample_grid(1)


# ----------------------------------------------------------------------------- ray casting
def test_raycast_flat_bottom_many_angles():
    x = np.arange(0.0, 401.0, 2.0)
    t = Terrain(np.full((x.size, x.size), -50.0), x, x)
    ang = np.radians(np.linspace(-75, 75, 301))
    o = np.tile([200.0, 200.0, -10.0], (ang.size, 1))
    d = np.column_stack([np.zeros_like(ang), np.sin(ang), -np.cos(ang)])
    p, r = t.raycast(o, d, 500.0)
    # Analytic slant range 40 m / cos(theta); 1 cm requirement, we ask for 1 mm.
    np.testing.assert_allclose(r, 40.0 / np.cos(ang), atol=1e-3)
    np.testing.assert_allclose(p[:, 2], -50.0, atol=1e-3)
    np.testing.assert_allclose(p[:, 1], 200.0 + 40.0 * np.tan(ang), atol=1e-3)


@given(
    theta=st.floats(0.0, np.radians(80.0)),
    phi=st.floats(0.0, 2 * np.pi),
    ox=st.floats(60.0, 140.0),
    oy=st.floats(60.0, 140.0),
    oz=st.floats(-30.0, 5.0),
    scale=st.floats(0.01, 100.0),
)
def test_raycast_tilted_plane_from_above(theta, phi, ox, oy, oz, scale):
    a, b, c = 0.08, -0.05, -40.0
    t = _plane(a, b, c)
    d = scale * np.array([[np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), -np.cos(theta)]])
    o = np.array([[ox, oy, oz]])
    p, r = t.raycast(o, d, 1000.0)
    expected = _plane_hit(o, d, a, b, c)[0]
    hit_xy = o[0, :2] + expected * d[0, :2] / np.linalg.norm(d[0])
    if t.contains(*hit_xy):
        assert r[0] == pytest.approx(expected, abs=1e-2)  # 1 cm spec
        assert p[0, 2] == pytest.approx(c + a * p[0, 0] + b * p[0, 1], abs=1e-3)
        np.testing.assert_allclose(np.linalg.norm(p[0] - o[0]), r[0], atol=1e-9)
    else:
        assert np.isnan(r[0]) and np.all(np.isnan(p[0]))


@pytest.mark.portability
def test_raycast_plane_batch_accuracy():
    a, b, c = 0.1, 0.07, -80.0  # bed below -28 m: every origin is above it
    t = _plane(a, b, c, n=201, cell=2.0)
    rng = np.random.default_rng(0)
    n = 20000
    o = np.column_stack([rng.uniform(150, 250, n), rng.uniform(150, 250, n), rng.uniform(-20, 0, n)])
    th = rng.uniform(0, np.radians(70), n)
    ph = rng.uniform(0, 2 * np.pi, n)
    d = np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), -np.cos(th)])
    _, r = t.raycast(o, d, 400.0)
    exp = _plane_hit(o, d, a, b, c)
    hx, hy = (o[:, :2] + exp[:, None] * d[:, :2]).T
    inside = t.contains(hx, hy)
    assert inside.mean() > 0.8
    np.testing.assert_array_equal(np.isfinite(r), inside)  # hits exactly where the analytic hit is on the grid
    assert np.max(np.abs(r[inside] - exp[inside])) < 1e-3  # 1 mm, ten times tighter than the 1 cm spec


def test_raycast_misses_are_nan():
    t = _plane(0.0, 0.0, -40.0, n=51)  # flat at -40 over [0, 100]^2
    o = np.array(
        [
            [50.0, 50.0, -10.0],  # upward
            [50.0, 50.0, -10.0],  # horizontal above the bed
            [50.0, 50.0, -10.0],  # would hit at 30 m, max range 20 m
            [50.0, 50.0, -10.0],  # leaves the extent (hit would be at x=150)
            [-50.0, 50.0, -10.0],  # starts outside, points away
            [50.0, 50.0, -45.0],  # starts below the seabed
            [50.0, 50.0, -10.0],  # valid control ray
        ]
    )
    d = np.array(
        [[0, 0, 1.0], [1, 0, 0.0], [0, 0, -1.0], [1, 0, -0.3], [-1, 0, -0.1], [0, 0, -1.0], [0, 0, -1.0]]
    )
    rmax = np.array([100, 100, 20, 1000, 1000, 100, 100.0])
    p, r = t.raycast(o, d, rmax)
    assert np.all(np.isnan(r[:-1]))
    assert np.all(np.isnan(p[:-1]))
    assert r[-1] == pytest.approx(30.0, abs=1e-6)


def test_raycast_from_outside_enters_and_hits():
    a, b, c = 0.0, 0.0, -40.0
    t = _plane(a, b, c, n=51)  # [0, 100]^2
    o = np.array([[-20.0, 50.0, -10.0], [120.0, 120.0, -10.0], [50.0, 50.0, 30.0]])
    d = np.array([[1.0, 0.0, -0.5], [-1.0, -1.0, -0.6], [0.0, 0.0, -1.0]])
    p, r = t.raycast(o, d, 1000.0)
    np.testing.assert_allclose(r, _plane_hit(o, d, a, b, c), atol=1e-3)
    np.testing.assert_allclose(p[:, 2], -40.0, atol=1e-3)


def test_raycast_first_hit_on_rough_terrain():
    t = _rough()
    rng = np.random.default_rng(3)
    n = 3000
    o = np.column_stack([rng.uniform(50, 350, n), rng.uniform(50, 350, n), np.full(n, -20.0)])
    th = rng.uniform(-np.radians(70), np.radians(70), n)
    ph = rng.uniform(0, 2 * np.pi, n)
    d = np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), -np.cos(th)])
    p, r = t.raycast(o, d, 60.0)
    hit = np.isfinite(r)
    assert hit.mean() > 0.9
    # The returned point is on the surface to within 1 mm vertically.
    assert np.max(np.abs(p[hit, 2] - t.height(p[hit, 0], p[hit, 1]))) < 1e-3
    # ... and it is the *first* crossing: densely sampled (0.05 m) ray stays above before it.
    s = np.linspace(0.0, 1.0, 400)[None, :] * (r[hit, None] - 0.05)
    pts = o[hit, None, :] + s[..., None] * d[hit, None, :]
    gap = pts[..., 2] - t.height(pts[..., 0], pts[..., 1])
    assert np.all(gap > -1e-6)


@pytest.mark.portability
def test_raycast_non_unit_directions_equal_unit():
    t = _rough(n=101)
    rng = np.random.default_rng(5)
    o = np.column_stack([rng.uniform(50, 150, 200), rng.uniform(50, 150, 200), np.full(200, -20.0)])
    d = np.column_stack([rng.normal(0, 0.5, 200), rng.normal(0, 0.5, 200), -np.ones(200)])
    p1, r1 = t.raycast(o, d, 80.0)
    p2, r2 = t.raycast(o, d * 37.5, 80.0)
    np.testing.assert_allclose(r1, r2, atol=1e-4, equal_nan=True)
    np.testing.assert_allclose(p1, p2, atol=1e-4, equal_nan=True)


def test_raycast_bad_input():
    t = _plane(n=11)
    with pytest.raises(ValueError, match="zero-length"):
        t.raycast(np.zeros((2, 3)), np.array([[0, 0, -1.0], [0, 0, 0.0]]), 10.0)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        t.raycast(np.zeros((2, 2)), np.zeros((2, 2)), 10.0)
    with pytest.raises(ValueError, match="same shape"):
        t.raycast(np.zeros((2, 3)), np.zeros((3, 3)), 10.0)
    with pytest.raises(ValueError, match="finite"):
        t.raycast(np.array([[np.nan, 0, 0]]), np.array([[0, 0, -1.0]]), 10.0)
    with pytest.raises(ValueError, match="max_range"):
        t.raycast(np.zeros((1, 3)), np.array([[0, 0, -1.0]]), -1.0)
    p, r = t.raycast(np.zeros((0, 3)), np.zeros((0, 3)), 10.0)
    assert p.shape == (0, 3) and r.shape == (0,)


def test_raycast_throughput():
    # 1 km^2 at 2 m, 60 m range, swath beams from 25 m altitude-ish: the simulator's workload.
    x = np.arange(0.0, 1000.1, 2.0)
    X, Y = np.meshgrid(x, x)
    t = Terrain(-50 + 5 * np.sin(X / 37) + 4 * np.cos(Y / 23), x, x)
    rng = np.random.default_rng(0)
    n = 100_000
    o = np.column_stack([rng.uniform(100, 900, n), rng.uniform(100, 900, n), np.full(n, -25.0)])
    th = rng.uniform(-np.radians(65), np.radians(65), n)
    d = np.column_stack([np.zeros(n), np.sin(th), -np.cos(th)])
    t0 = time.perf_counter()
    _, r = t.raycast(o, d, 60.0)
    rate = n / (time.perf_counter() - t0)
    assert np.isfinite(r).mean() > 0.9
    # Measured ~4e5 beams/s on one core; the simulator needs >= 1e6 beams in 30 s (3.3e4/s).
    # The bound leaves a wide margin for a loaded 2-core CI machine.
    assert rate > 3.4e4, f"raycast too slow: {rate:.0f} beams/s"


@_BOTH_PATHS
def test_raycast_matches_dense_reference_including_outside_origins(monkeypatch, budget):
    monkeypatch.setattr(raycast_mod, "_DENSE_BUDGET", budget)
    # Smooth multi-scale bed; reference = first sign change on a 1 cm sampling of each ray.
    x = np.arange(0.0, 201.0, 2.0)
    X, Y = np.meshgrid(x, x)
    t = Terrain(-40 + 6 * np.sin(X / 17.0) * np.cos(Y / 23.0) + 0.02 * X, x, x)
    rng = np.random.default_rng(11)
    n = 300
    # Origins inside and up to 50 m outside the extent, above the highest seabed.
    o = np.column_stack([rng.uniform(-50, 250, n), rng.uniform(-50, 250, n), rng.uniform(-30, 10, n)])
    th = rng.uniform(0, np.radians(75), n)
    ph = rng.uniform(0, 2 * np.pi, n)
    d = np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), -np.cos(th)])
    _, r = t.raycast(o, d, 120.0)
    s = np.arange(0.0, 120.0, 0.01)
    pts = o[:, None, :] + s[None, :, None] * d[:, None, :]
    h = t.height(pts[..., 0], pts[..., 1])
    below = (pts[..., 2] - h) <= 0  # NaN height (outside) compares False
    first = np.where(below.any(axis=1), np.argmax(below, axis=1), -1)
    # A reference "hit" only counts if the ray was above the bed on the sample before it
    # (rays that enter the grid below the bed are misses by definition).
    ref = np.full(n, np.nan)
    ok = first > 0
    prev_above = np.zeros(n, dtype=bool)
    prev_above[ok] = (pts[ok, first[ok] - 1, 2] - h[ok, first[ok] - 1]) > 0
    ref[prev_above] = s[first[prev_above]]
    assert np.isfinite(ref).sum() > 100
    np.testing.assert_array_equal(np.isfinite(r), np.isfinite(ref))
    # Reference resolution is 1 cm: agreement within 1 cm.
    assert np.nanmax(np.abs(r - ref)) <= 0.01 + 1e-9


@_BOTH_PATHS
def test_raycast_never_skips_past_a_thin_pillar(monkeypatch, budget):
    monkeypatch.setattr(raycast_mod, "_DENSE_BUDGET", budget)
    # Flat bed at -40 m with one node raised 30 m: a 4 m wide bilinear spike (slope 15).
    x = np.arange(0.0, 101.0, 2.0)
    z = np.full((x.size, x.size), -40.0)
    z[25, 25] = -10.0  # node at (50, 50)
    t = Terrain(z, x, x)
    n = 200
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    # Shallow rays from 30 m away aimed at the spike's flank (z = -25 m at 1 m from the apex).
    o = np.column_stack([50 + 30 * np.cos(ang), 50 + 30 * np.sin(ang), np.full(n, -20.0)])
    target = np.column_stack([50 + 1.0 * np.cos(ang), 50 + 1.0 * np.sin(ang), np.full(n, -25.0)])
    d = target - o
    _, r = t.raycast(o, d, 100.0)
    assert np.all(np.isfinite(r))
    hit = o + r[:, None] * d / np.linalg.norm(d, axis=1, keepdims=True)
    # Hit on the spike (within 2 m of its axis, above the flat bed), not on the bed behind it.
    assert np.all(np.hypot(hit[:, 0] - 50, hit[:, 1] - 50) < 2.0)
    assert np.all(hit[:, 2] > -39.0)
    np.testing.assert_allclose(hit[:, 2], t.height(hit[:, 0], hit[:, 1]), atol=1e-3)


@_BOTH_PATHS
def test_raycast_first_hit_on_a_narrow_ridge_from_many_distances(monkeypatch, budget):
    monkeypatch.setattr(raycast_mod, "_DENSE_BUDGET", budget)
    # A 4 m wide, 20 m high ridge along x = 50 m on a flat bed; shallow rays from various
    # distances aimed just below its crest must stop on it, not on the bed behind it.
    x = np.arange(0.0, 201.0, 2.0)
    z = np.full((x.size, x.size), -40.0)
    z[:, 25] = -20.0
    t = Terrain(z, x, x)
    n = 400
    start = np.linspace(2.0, 48.0, n)  # horizontal distance to the ridge axis (m)
    o = np.column_stack([50.0 - start, np.full(n, 100.0), np.full(n, -12.0)])
    target = np.array([49.5, 100.0, -26.0])  # 1 m inside the near flank (surface -25 m there)
    d = target - o
    _, r = t.raycast(o, d, 200.0)
    hit = o + r[:, None] * d / np.linalg.norm(d, axis=1, keepdims=True)
    assert np.all(np.isfinite(r))
    assert np.all(np.abs(hit[:, 0] - 50.0) <= 2.0)  # on the ridge
    np.testing.assert_allclose(hit[:, 2], t.height(hit[:, 0], hit[:, 1]), atol=1e-3)


# ----------------------------------------------------------------------------- small-batch path
def _cast_with_budget(monkeypatch, t, o, d, rmax, budget):
    """Cast with the dense small-batch path enabled (huge budget) or disabled (budget 0)."""
    monkeypatch.setattr(raycast_mod, "_DENSE_BUDGET", budget)
    return t.raycast(o, d, rmax)


def test_dense_path_is_chosen_for_one_ping_and_marcher_for_surveys(monkeypatch):
    t = _rough(n=101)
    calls = {"dense": 0, "march": 0}
    dense, march = Terrain._raycast_dense, Terrain._raycast_chunk

    def spy_dense(self, *a):
        calls["dense"] += 1
        return dense(self, *a)

    def spy_march(self, *a):
        calls["march"] += 1
        return march(self, *a)

    monkeypatch.setattr(Terrain, "_raycast_dense", spy_dense)
    monkeypatch.setattr(Terrain, "_raycast_chunk", spy_march)
    th = np.radians(np.linspace(-60, 60, 32))
    d = np.column_stack([np.zeros(32), np.sin(th), -np.cos(th)])
    t.raycast(np.tile([100.0, 100.0, -20.0], (32, 1)), d, 200.0)
    assert calls == {"dense": 1, "march": 0}
    n = 20000
    t.raycast(np.tile([100.0, 100.0, -20.0], (n, 1)), np.tile(d, (n // 32 + 1, 1))[:n], 200.0)
    assert calls == {"dense": 1, "march": 2}  # two chunks of at most 16384 rays


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dense_path_agrees_with_marcher_on_random_rays(monkeypatch, seed):
    # Smooth procedural bed (features much wider than half a cell, so both samplings see
    # the same first crossing); origins inside, above, and up to 60 m outside the grid;
    # directions from nadir to 20 deg above horizontal (misses: upward, out of range,
    # leaving the grid, starting below the bed).
    x = np.arange(0.0, 301.0, 2.0)
    X, Y = np.meshgrid(x, x)
    t = Terrain(-45 + 8 * np.sin(X / 29.0) * np.cos(Y / 41.0) + 3 * np.cos((X + Y) / 13.0), x, x)
    rng = np.random.default_rng(seed)
    n = 600
    o = np.column_stack([rng.uniform(-60, 360, n), rng.uniform(-60, 360, n), rng.uniform(-55, 5, n)])
    th = rng.uniform(0, np.radians(110), n)
    ph = rng.uniform(0, 2 * np.pi, n)
    d = np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), -np.cos(th)])
    rmax = rng.uniform(0.0, 250.0, n)
    p_m, r_m = _cast_with_budget(monkeypatch, t, o, d, rmax, 0)
    p_d, r_d = _cast_with_budget(monkeypatch, t, o, d, rmax, 1 << 40)
    hit = np.isfinite(r_m)
    assert 0.2 < hit.mean() < 0.9  # both hits and misses are exercised
    assert (~t.contains(o[:, 0], o[:, 1]) & hit).sum() >= 5  # hits from outside the grid
    np.testing.assert_array_equal(np.isfinite(r_d), hit)
    # Marcher brackets refine to 0.1 mm; the dense path solves each cell exactly: 1 mm.
    assert np.max(np.abs(r_d[hit] - r_m[hit])) <= 1e-3
    np.testing.assert_allclose(p_d, p_m, atol=1e-3, equal_nan=True)
    # The dense root is on the bilinear surface to rounding.
    assert np.max(np.abs(p_d[hit, 2] - t.height(p_d[hit, 0], p_d[hit, 1]))) < 1e-9
    # Ping-sized batches (the (N, 3) slab clipping for <= 256 rays) give the same ranges
    # as one 600-ray batch (per-axis clipping) up to rounding.
    r_small = np.concatenate([t.raycast(o[k:k + 30], d[k:k + 30], rmax[k:k + 30])[1]
                              for k in range(0, n, 30)])
    np.testing.assert_allclose(r_small, r_d, rtol=0, atol=1e-9, equal_nan=True)


def test_dense_path_on_planes_and_degenerate_rays(monkeypatch):
    a, b, c = 0.08, -0.05, -40.0
    t = _plane(a, b, c)
    # Nadir, grid-line-aligned, diagonal through nodes, near-horizontal, zero max range.
    o = np.array([[50.0, 50.0, -10.0], [40.0, 61.0, -10.0], [20.0, 20.0, 0.0],
                  [100.0, 100.0, -30.0], [60.0, 60.0, -10.0], [50.0, 50.0, c + 0.08 * 50 - 0.05 * 50]])
    d = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, -1.0], [1.0, 1.0, -0.5],
                  [1.0, 0.3, -0.02], [0.0, 1.0, -1.0], [0.0, 0.0, -1.0]])
    rmax = np.array([100.0, 100.0, 200.0, 500.0, 0.0, 10.0])
    _, r = _cast_with_budget(monkeypatch, t, o, d, rmax, 1 << 40)
    exp = _plane_hit(o, d, a, b, c)
    np.testing.assert_allclose(r[[0, 1, 2, 3, 5]], exp[[0, 1, 2, 3, 5]], atol=1e-6)  # exact in-cell solve
    assert np.isnan(r[4])  # zero range cannot reach a bed 10+ m below


@pytest.mark.portability
def test_dense_path_plane_batch_matches_analytic(monkeypatch):
    # Random rays on a tilted plane through the dense path only: the in-cell quadratic is
    # then linear and exact, so 1e-6 m (rounding over ~100 m ranges) is the tolerance.
    a, b, c = 0.1, 0.07, -80.0
    t = _plane(a, b, c, n=201, cell=2.0)
    rng = np.random.default_rng(4)
    n = 1500
    o = np.column_stack([rng.uniform(150, 250, n), rng.uniform(150, 250, n), rng.uniform(-20, 0, n)])
    th = rng.uniform(0, np.radians(70), n)
    ph = rng.uniform(0, 2 * np.pi, n)
    d = np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), -np.cos(th)])
    _, r = _cast_with_budget(monkeypatch, t, o, d, 400.0, 1 << 40)
    exp = _plane_hit(o, d, a, b, c)
    hx, hy = (o[:, :2] + exp[:, None] * d[:, :2]).T
    inside = t.contains(hx, hy)
    assert inside.mean() > 0.8
    np.testing.assert_array_equal(np.isfinite(r), inside)
    assert np.max(np.abs(r[inside] - exp[inside])) < 1e-6
