"""Tests for maps.displacement: known shifts and rotations recovered, the search edge, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from auvgp_env.sim.terrain import Terrain
from maps.displacement import map_displacement
from maps.ground_truth import GroundTruthPredictor
from maps.metrics import grid_points


def _relief(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Smooth, non-periodic-looking seabed (m): features 17–31 m wide, so the RMS basin of a shift
    is much wider than the default 4 m coarse step."""
    return -30 + 3 * np.sin(x / 23) + 2 * np.cos(y / 31) + 1.5 * np.sin((x + y) / 17)


class _MovedSurface:
    """Analytic map: the relief moved by T(q) = c + R(θ)(q − c) + d (predict_mean only)."""

    extent = (0.0, 400.0, 0.0, 400.0)

    def __init__(self, d: tuple[float, float], theta: float = 0.0, c: tuple[float, float] = (200.0, 200.0)) -> None:
        self.d, self.theta, self.c = np.asarray(d), theta, np.asarray(c)

    def predict_mean(self, xy: np.ndarray) -> np.ndarray:
        q = np.asarray(xy) - self.c - self.d  # T⁻¹(p) = c + R(−θ)(p − c − d)
        ct, st = np.cos(self.theta), np.sin(self.theta)
        return _relief(ct * q[..., 0] + st * q[..., 1] + self.c[0], -st * q[..., 0] + ct * q[..., 1] + self.c[1])


def _relief_terrain() -> Terrain:
    # 0.5 m grid: bilinear error ≈ h²/8 · |z''| ≲ 2e-4 m, negligible against the shift signal.
    x = np.arange(0.0, 400.5, 0.5)
    X, Y = np.meshgrid(x, x)
    return Terrain(_relief(X, Y), x, x)


@pytest.mark.parametrize("as_predictor", [False, True])
def test_displacement_recovers_a_known_shift(as_predictor: bool) -> None:
    t = _relief_terrain()
    truth = GroundTruthPredictor(t) if as_predictor else t  # rasterised path vs direct height()
    r = map_displacement(_MovedSurface((7.3, -12.6)), truth, (100, 300, 100, 300), search_m=20, shape=(50, 50))
    # The exact minimum is the true shift up to the truth's interpolation error (≤ 2e-4 m on the
    # 0.5 m terrain, ~1e-3 m on the 1 m raster of the predictor path); Nelder–Mead stops at
    # 1e-3 of a 1 m step. 0.02 m leaves a 10× margin over both while a lattice-only answer
    # (7, −13) would fail it.
    assert r.shift == pytest.approx((7.3, -12.6), abs=0.02)
    assert r.rotation_rad == 0.0 and not r.at_search_edge
    # Unmoved, the surfaces differ by ~1 m RMS; aligned, only by the interpolation error.
    assert r.rms_before > 0.5 and r.rms_after < 0.01
    assert r.n_points == 2500 and r.xy.shape == (50, 50, 2) and abs(r.offset_m) < 0.1
    assert r.distance == pytest.approx(np.hypot(*r.shift))


def test_displacement_zero_for_identical_surfaces() -> None:
    t = _relief_terrain()
    r = map_displacement(GroundTruthPredictor(t), t, (100, 300, 100, 300), search_m=10, shape=(30, 30))
    # The zero shift is on the lattice and scores exactly 0; nothing can score lower. (Exact on any CPU:
    # p − c is exact for p in [c/2, 2c] (Sterbenz), so the unmoved truth is height() at p itself, as the map.)
    assert r.shift == (0.0, 0.0) and r.rms_before == 0.0 and r.rms_after == 0.0


def test_displacement_rotation_and_mask() -> None:
    t = _relief_terrain()
    m = _MovedSurface((3.0, -2.0), theta=np.radians(1.0))
    ext = (100, 300, 100, 300)
    # A ring mask (centre cells excluded) still sees the same rigid motion.
    xy = grid_points(ext, (40, 40))
    ring = (np.abs(xy[..., 0] - 200) > 50) | (np.abs(xy[..., 1] - 200) > 50)
    r = map_displacement(m, t, ext, search_m=10, shape=(40, 40), mask=ring, rotation_deg=2.0, rotation_step_deg=0.25)
    # Polished jointly: 0.01° moves the ring's farthest points (~140 m from c) by 2.4 cm, so a
    # residual below the 0.02 m shift tolerance implies the angle to ~0.01°.
    assert np.degrees(r.rotation_rad) == pytest.approx(1.0, abs=0.01)
    assert r.shift == pytest.approx((3.0, -2.0), abs=0.02) and r.rms_after < 0.01
    assert r.n_points == int(ring.sum()) and not r.used[20, 20]
    shift_only = map_displacement(m, t, ext, search_m=10, shape=(40, 40), mask=ring)
    assert r.rms_after < shift_only.rms_after  # the rotation explains what a shift cannot


def test_displacement_flags_a_shift_beyond_the_search() -> None:
    r = map_displacement(_MovedSurface((15.0, 0.0)), _relief_terrain(), (100, 300, 100, 300), search_m=8, shape=(30, 30))
    assert r.at_search_edge


def test_displacement_bad_input() -> None:
    t = _relief_terrain()
    m = GroundTruthPredictor(t)
    ext = (100, 300, 100, 300)
    with pytest.raises(ValueError, match="step_m"):
        map_displacement(m, t, ext, step_m=0)
    with pytest.raises(ValueError, match="search_m"):
        map_displacement(m, t, ext, search_m=-1)
    with pytest.raises(ValueError, match="rotation_deg"):
        map_displacement(m, t, ext, rotation_deg=float("nan"))
    with pytest.raises(ValueError, match="coarse_step_m"):
        map_displacement(m, t, ext, coarse_step_m=0.5)
    with pytest.raises(ValueError, match="extent"):
        map_displacement(m, t, (0, 1, 2))
    with pytest.raises(ValueError, match="extent"):
        map_displacement(m, t, (10, 0, 0, 10))
    with pytest.raises(ValueError, match="mask"):
        map_displacement(m, t, ext, shape=(10, 10), mask=np.ones((5, 5), dtype=bool))
    with pytest.raises(ValueError, match="map predictor"):
        map_displacement(m, object(), ext)
    with pytest.raises(ValueError, match="overlap"):  # grid entirely outside the truth
        map_displacement(m, t, (1000, 1100, 1000, 1100), shape=(10, 10))
