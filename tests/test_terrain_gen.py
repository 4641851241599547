"""Tests for auvgp_env.sim.terrain_gen: procedural seabeds, registry and determinism."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.ndimage import gaussian_filter

from auvgp_env.sim.terrain import Terrain
from auvgp_env.sim.terrain_gen import (
    DEFAULT_TERRAIN,
    TERRAINS,
    make_terrain,
    terrain_names,
)

NAMES = sorted(TERRAINS)


def _power_fraction(z: np.ndarray, res: float, lo_m: float, hi_m: float) -> float:
    """Fraction of relief variance at wavelengths in [lo_m, hi_m) (m)."""
    P = np.abs(np.fft.fft2(z - z.mean())) ** 2
    kx, ky = np.meshgrid(np.fft.fftfreq(z.shape[1], res), np.fft.fftfreq(z.shape[0], res))
    k = np.hypot(kx, ky)
    lam = 1.0 / np.where(k > 0, k, 1e-12)
    sel = (lam >= lo_m) & (lam < hi_m) & (k > 0)
    return float(P[sel].sum() / P.sum())


@pytest.fixture(scope="module")
def default_terrains() -> dict[str, Terrain]:
    return {name: make_terrain(name, seed=0) for name in NAMES}


@pytest.mark.parametrize("name", NAMES)
def test_default_grid_and_depth_range(name, default_terrains):
    t = default_terrains[name]
    assert t.shape == (501, 501)
    assert t.extent == (0.0, 1000.0, 0.0, 1000.0)
    assert t.resolution == (2.0, 2.0)
    zmin, zmax = t.depth_range
    # Linear rescale maps min/max exactly onto the range, up to float rounding.
    lo, hi = (-60.0, -35.0) if name == "hills_and_ridges" else (-80.0, -15.0)
    assert zmin == pytest.approx(lo, abs=1e-9)
    assert zmax == pytest.approx(hi, abs=1e-9)
    assert t.name == name
    assert t.metadata["generator"] == name and t.metadata["seed"] == 0


@pytest.mark.parametrize("name", NAMES)
def test_roughness_present(name, default_terrains):
    z = default_terrains[name].z
    span = float(np.ptp(z))
    assert z.std() > 0.075 * span  # relief fills the depth range, not a flat bed with spikes
    # Small-scale content below ~30 m (Gaussian sigma 5 cells = 10 m): present but modest.
    hp = z - gaussian_filter(z, 5)
    assert 0.1 < hp.std() < 3.0
    # Seabed-like slopes: not a staircase of cliffs. Median slope under 25 degrees.
    gy, gx = np.gradient(z, 2.0)
    assert np.degrees(np.arctan(np.median(np.hypot(gx, gy)))) < 25.0
    # Features at the 10-100 m scale a particle filter can lock on to.
    assert _power_fraction(z, 2.0, 10.0, 100.0) > 0.02


@pytest.mark.parametrize("name", NAMES)
def test_determinism_and_seed_dependence(name):
    kw = dict(size_m=(300.0, 200.0), resolution_m=4.0)
    a = make_terrain(name, seed=7, **kw)
    b = make_terrain(name, seed=7, **kw)
    c = make_terrain(name, seed=8, **kw)
    np.testing.assert_array_equal(a.z, b.z)
    # Different seeds: heights differ by metres on average, not by rounding.
    assert np.mean(np.abs(a.z - c.z)) > 1.0


@pytest.mark.parametrize("name", NAMES)
def test_custom_geometry(name):
    t = make_terrain(name, seed=1, size_m=(400.0, 240.0), resolution_m=4.0, depth_range=(-50.0, -20.0), origin=(1000.0, -300.0))
    assert t.shape == (61, 101)
    assert t.extent == (1000.0, 1400.0, -300.0, -60.0)
    assert t.depth_range[0] == pytest.approx(-50.0) and t.depth_range[1] == pytest.approx(-20.0)


@pytest.mark.parametrize("seed", [0, 3])
def test_sand_waves_have_sand_wave_wavelength(seed):
    t = make_terrain("sand_waves", seed=seed)
    # Remove the sloping bed and swells (Gaussian sigma 80 m), then a Hann window so the
    # non-periodic edges do not leak power across the spectrum.
    z = t.z - gaussian_filter(t.z, 40, mode="nearest")
    z = z * np.hanning(z.shape[0])[:, None] * np.hanning(z.shape[1])[None, :]
    P = np.abs(np.fft.rfft2(z)) ** 2
    ky = np.fft.fftfreq(z.shape[0], 2.0)
    kx = np.fft.rfftfreq(z.shape[1], 2.0)
    k = np.hypot(kx[None, :], ky[:, None])
    P[k < 1.0 / 250.0] = 0
    peak = 1.0 / k.flat[np.argmax(P)]
    # Generator draws sand-wave wavelengths in 60-120 m; 1 km spectral bins are ~10 % coarse.
    assert 55.0 < peak < 135.0
    # Ripples (8-14 m) add visible power at short wavelengths.
    assert _power_fraction(t.z, 2.0, 7.0, 16.0) > 1e-4


def test_default_terrain_is_svgp_friendly():
    t = make_terrain("default", seed=0)
    np.testing.assert_array_equal(t.z, make_terrain(DEFAULT_TERRAIN, seed=0).z)
    assert DEFAULT_TERRAIN in TERRAINS
    # An SVGP with ~1000 inducing points on 1 km^2 (spacing ~30 m) cannot follow much below
    # ~30 m; the default keeps that share of variance small ...
    assert _power_fraction(t.z, 2.0, 0.0, 30.0) < 0.05
    # ... yet has 10-100 m structure for localisation (measured 5-8 % over seeds 0-4).
    assert _power_fraction(t.z, 2.0, 10.0, 100.0) > 0.04


def test_registry_and_errors():
    names = terrain_names()
    assert set(NAMES) <= set(names) and "default" in names
    assert {"sand_waves", "rolling_hills", "trench_ridges"} <= set(names)
    with pytest.raises(ValueError, match="valid names: .*rolling_hills.*sand_waves"):
        make_terrain("moon_craters")
    with pytest.raises(ValueError, match="unknown terrain option"):
        make_terrain("sand_waves", cell=3.0)
    with pytest.raises(ValueError, match="depth_range"):
        make_terrain("rolling_hills", depth_range=(-10.0, -50.0))
    with pytest.raises(ValueError, match="resolution_m"):
        make_terrain("rolling_hills", resolution_m=0.0)
    with pytest.raises(ValueError, match="size_m"):
        make_terrain("rolling_hills", size_m=(1.0, 100.0))
    with pytest.raises(ValueError, match="cell limit"):
        make_terrain("rolling_hills", size_m=(1e5, 1e5), resolution_m=1.0)


@given(
    name=st.sampled_from(NAMES),
    seed=st.integers(0, 2**31),
    sx=st.floats(40.0, 300.0),
    sy=st.floats(40.0, 300.0),
    res=st.floats(1.0, 8.0),
    lo=st.floats(-200.0, -20.0),
    span=st.floats(1.0, 100.0),
)
def test_generators_respect_any_geometry(name, seed, sx, sy, res, lo, span):
    t = make_terrain(name, seed=seed, size_m=(sx, sy), resolution_m=res, depth_range=(lo, lo + span))
    assert np.all(np.isfinite(t.z))
    assert t.shape[0] >= 2 and t.shape[1] >= 2
    assert t.depth_range[0] == pytest.approx(lo, abs=1e-9 * (1 + abs(lo)))
    assert t.depth_range[1] == pytest.approx(lo + span, abs=1e-9 * (1 + abs(lo)))


def test_generated_terrain_raycasts(default_terrains):
    t = default_terrains[DEFAULT_TERRAIN]
    n = 2000
    rng = np.random.default_rng(0)
    o = np.column_stack([rng.uniform(200, 800, n), rng.uniform(200, 800, n), np.full(n, -10.0)])
    th = rng.uniform(-1.0, 1.0, n)
    d = np.column_stack([np.zeros(n), np.sin(th), -np.cos(th)])
    p, r = t.raycast(o, d, 150.0)
    ok = np.isfinite(r)
    assert ok.mean() > 0.95
    assert np.max(np.abs(p[ok, 2] - t.height(p[ok, 0], p[ok, 1]))) < 1e-3
