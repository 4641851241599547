"""Seeded procedural seabeds at AUV survey scale (default 1 km x 1 km, 2 m cells; -80 ... -15 m, the embedded default -60 ... -35 m).

Every generator has the signature ``name(seed=0, size_m=(1000.0, 1000.0), resolution_m=2.0,
depth_range=(-80.0, -15.0), origin=(0.0, 0.0)) -> Terrain`` and is fully vectorised. Randomness
comes only from ``numpy.random.default_rng(seed)``, so the same seed and arguments give the
identical grid. The raw relief is finally rescaled linearly so that its minimum and maximum
are exactly ``depth_range`` (m, z up).

Generators (``TERRAINS``):

- ``sand_waves``: a sloping sandy bed with large asymmetric sand waves (60-120 m wavelength,
  sinuous crests), small ripples (8-14 m) whose amplitude grows in the wave troughs, and
  weak fractal roughness.
- ``rolling_hills``: isotropic multi-scale (fractal, 6 octaves from ~500 m to ~16 m
  wavelength) Gaussian relief over a gentle regional slope.
- ``trench_ridges``: a meandering trench crossing a field of asymmetric parallel ridges
  whose height varies along strike, with fractal roughness.
- ``hills_and_ridges`` (the default): multi-scale rolling hills plus a few ridges from ridged
  noise. Most relief sits at 30-300 m wavelengths: rich enough at the 10-100 m scale for a
  particle filter to localise on, smooth enough below ~20 m for an SVGP with ~1000 inducing
  points to represent.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from auvgp_env.sim.terrain import Terrain

__all__ = [
    "sand_waves",
    "rolling_hills",
    "trench_ridges",
    "hills_and_ridges",
    "TERRAINS",
    "DEFAULT_TERRAIN",
    "terrain_names",
    "make_terrain",
]

# Refuse grids beyond this many cells (about 200 MB of float64 per temporary).
_MAX_CELLS = 25_000_000

_Grid = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


def _grid(
    size_m: tuple[float, float], resolution_m: float, origin: tuple[float, float]
) -> _Grid:
    """Validate the common arguments and return ``(x, y, X, Y)`` with X, Y relative to the centre."""
    try:
        sx, sy = (float(v) for v in size_m)
        ox, oy = (float(v) for v in origin)
    except (TypeError, ValueError):
        raise ValueError(
            f"size_m and origin must be pairs of numbers (m), got size_m={size_m!r}, origin={origin!r}"
        ) from None
    res = float(resolution_m)
    if not (np.isfinite(res) and res > 0):
        raise ValueError(f"resolution_m must be a positive number of metres, got {resolution_m!r}")
    if not (np.isfinite(sx) and np.isfinite(sy) and sx >= res and sy >= res):
        raise ValueError(
            f"size_m must be at least one cell ({res} m) on each axis, got {size_m!r}"
        )
    if not (np.isfinite(ox) and np.isfinite(oy)):
        raise ValueError(f"origin must be finite (m), got {origin!r}")
    nx = int(round(sx / res)) + 1
    ny = int(round(sy / res)) + 1
    if nx * ny > _MAX_CELLS:
        raise ValueError(
            f"{nx} x {ny} cells exceeds the {_MAX_CELLS} cell limit; use a coarser resolution_m"
        )
    x = ox + res * np.arange(nx, dtype=np.float64)
    y = oy + res * np.arange(ny, dtype=np.float64)
    X, Y = np.meshgrid(x - x.mean(), y - y.mean())
    return x, y, X, Y


def _check_depth_range(depth_range: tuple[float, float]) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in depth_range)
    except (TypeError, ValueError):
        raise ValueError(f"depth_range must be a pair (zmin, zmax) in metres, got {depth_range!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ValueError(
            f"depth_range must be (zmin, zmax) with zmin < zmax (m, z up, e.g. (-80, -15)), got {depth_range!r}"
        )
    return lo, hi


def _rescale(z: NDArray[np.float64], depth_range: tuple[float, float]) -> NDArray[np.float64]:
    lo, hi = depth_range
    zmin, zmax = float(z.min()), float(z.max())
    if zmax - zmin <= 0:
        return np.full_like(z, 0.5 * (lo + hi))
    return lo + (z - zmin) * ((hi - lo) / (zmax - zmin))


def _spectral_noise(
    rng: np.random.Generator,
    shape: tuple[int, int],
    res: float,
    wavelengths_m: NDArray[np.float64],
    amplitudes: NDArray[np.float64],
    bandwidth_oct: float = 0.5,
) -> NDArray[np.float64]:
    """Gaussian random field whose radial spectrum is a sum of log-Gaussian bands.

    Band ``o`` is centred on wavelength ``wavelengths_m[o]`` (m) with width ``bandwidth_oct``
    octaves and RMS proportional to ``amplitudes[o]``; several bands one octave apart give
    fractal (multi-octave) noise. White noise is filtered in the Fourier domain on a grid
    padded by the longest wavelength and cropped, so the periodic FFT wrap does not show.
    """
    ny, nx = shape
    pad = int(np.ceil(float(np.max(wavelengths_m)) / res))
    py, px = ny + pad, nx + pad
    white = rng.standard_normal((py, px))
    kx = np.fft.rfftfreq(px, d=res)
    ky = np.fft.fftfreq(py, d=res)
    k = np.hypot(kx[None, :], ky[:, None])
    k[0, 0] = 1.0  # the mean is removed below; avoid log(0)
    logk = np.log2(k)
    H = np.zeros_like(k)
    for lam, amp in zip(wavelengths_m, amplitudes):  # a handful of octaves, not a hot loop
        band = np.exp(-0.5 * ((logk - np.log2(1.0 / lam)) / bandwidth_oct) ** 2)
        # Normalise each band to unit variance so `amp` is its RMS contribution.
        band /= np.sqrt(np.sum(band**2) * 2.0 / (px * py)) + 1e-300
        H += amp * band
    H[0, 0] = 0.0
    field = np.fft.irfft2(np.fft.rfft2(white) * H, s=(py, px))
    field = field[:ny, :nx]
    return field - field.mean()


def _fractal(
    rng: np.random.Generator,
    shape: tuple[int, int],
    res: float,
    base_wavelength_m: float,
    octaves: int,
    persistence: float,
    min_wavelength_m: float | None = None,
) -> NDArray[np.float64]:
    """Fractal noise: ``octaves`` bands halving in wavelength from ``base_wavelength_m`` (m),
    each ``persistence`` times the RMS of the previous; bands below 2.5 cells are dropped."""
    lam = base_wavelength_m / 2.0 ** np.arange(octaves)
    amp = persistence ** np.arange(octaves)
    floor = max(2.5 * res, min_wavelength_m or 0.0)
    keep = lam >= floor
    if not np.any(keep):
        keep[0] = True
    return _spectral_noise(rng, shape, res, np.asarray(lam[keep], dtype=np.float64), np.asarray(amp[keep], dtype=np.float64))


def _slope(rng: np.random.Generator, X: NDArray[np.float64], Y: NDArray[np.float64], grade: float) -> NDArray[np.float64]:
    """Regional planar slope of ``grade`` (m/m) in a random direction."""
    az = rng.uniform(0.0, 2.0 * np.pi)
    return grade * (np.cos(az) * X + np.sin(az) * Y)


def _finish(
    z: NDArray[np.float64],
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    name: str,
    seed: int,
    depth_range: tuple[float, float],
    resolution_m: float,
) -> Terrain:
    return Terrain(
        _rescale(z, depth_range),
        x,
        y,
        name=name,
        metadata={
            "source": "procedural",
            "generator": name,
            "seed": int(seed),
            "resolution_m": float(resolution_m),
            "depth_range": [float(depth_range[0]), float(depth_range[1])],
        },
    )


def sand_waves(
    seed: int = 0,
    size_m: tuple[float, float] = (1000.0, 1000.0),
    resolution_m: float = 2.0,
    depth_range: tuple[float, float] = (-80.0, -15.0),
    origin: tuple[float, float] = (0.0, 0.0),
) -> Terrain:
    """Sloping sandy bed with sinuous asymmetric sand waves and trough ripples.

    Sand waves: wavelength 60-120 m, crests perpendicular to a random current direction,
    made sinuous by a smooth random phase warp (tens of metres along crest), with a steep lee
    and gentle stoss side. Ripples: 8-14 m wavelength, up to ~10 % of the wave height,
    strongest in the troughs. Heights in m (z up), rescaled into ``depth_range``.
    """
    depth_range = _check_depth_range(depth_range)
    rng = np.random.default_rng(seed)
    x, y, X, Y = _grid(size_m, resolution_m, origin)
    res = float(resolution_m)
    shape = X.shape

    # Along-current (u) and along-crest (v) coordinates.
    cur = rng.uniform(0.0, 2.0 * np.pi)
    u = np.cos(cur) * X + np.sin(cur) * Y
    v = -np.sin(cur) * X + np.cos(cur) * Y

    lam_w = rng.uniform(60.0, 120.0)
    height_w = rng.uniform(3.0, 6.0)
    # Crest sinuosity: phase warp from smooth noise (~200-400 m features) plus a meander term.
    warp = _fractal(rng, shape, res, 400.0, 2, 0.5)
    warp *= 0.2 * lam_w / (warp.std() + 1e-12)
    meander = 0.15 * lam_w * np.sin(2 * np.pi * v / rng.uniform(250.0, 450.0) + rng.uniform(0, 2 * np.pi))
    phase = 2 * np.pi * (u + warp + meander) / lam_w
    # Asymmetric profile (steep lee): first two Fourier terms of a sawtooth-like wave.
    profile = np.sin(phase) + 0.3 * np.sin(2 * phase - 0.5 * np.pi)
    profile /= np.max(np.abs(profile))
    # Wave height varies slowly over the field, as over a real sand-wave patch.
    envelope = 1.0 + 0.35 * np.tanh(_fractal(rng, shape, res, 500.0, 1, 1.0) / 0.5)
    waves = 0.5 * height_w * envelope * profile

    lam_r = rng.uniform(8.0, 14.0)
    rip_dir = cur + rng.uniform(-0.3, 0.3)
    ur = np.cos(rip_dir) * X + np.sin(rip_dir) * Y
    rwarp = _fractal(rng, shape, res, 60.0, 2, 0.5)
    rwarp *= 0.25 * lam_r / (rwarp.std() + 1e-12)
    trough = 0.5 * (1.0 - profile)  # 1 in the troughs, 0 on crests
    ripples = 0.1 * height_w * (0.3 + 0.7 * trough) * np.sin(2 * np.pi * (ur + rwarp) / lam_r)

    bed = _slope(rng, X, Y, rng.uniform(0.02, 0.04))
    bed += 3.0 * _fractal(rng, shape, res, 800.0, 1, 1.0)  # broad swells, below the wave band
    rough = 0.08 * _fractal(rng, shape, res, 16.0, 2, 0.6)
    return _finish(bed + waves + ripples + rough, x, y, "sand_waves", seed, depth_range, res)


def rolling_hills(
    seed: int = 0,
    size_m: tuple[float, float] = (1000.0, 1000.0),
    resolution_m: float = 2.0,
    depth_range: tuple[float, float] = (-80.0, -15.0),
    origin: tuple[float, float] = (0.0, 0.0),
) -> Terrain:
    """Isotropic multi-scale rolling hills: 6-octave fractal relief (~500 m down to ~16 m
    wavelength, persistence 0.45) over a gentle regional slope. Heights in m, z up."""
    depth_range = _check_depth_range(depth_range)
    rng = np.random.default_rng(seed)
    x, y, X, Y = _grid(size_m, resolution_m, origin)
    res = float(resolution_m)
    relief = 10.0 * _fractal(rng, X.shape, res, 500.0, 6, 0.45)
    bed = _slope(rng, X, Y, rng.uniform(0.005, 0.015))
    return _finish(relief + bed, x, y, "rolling_hills", seed, depth_range, res)


def trench_ridges(
    seed: int = 0,
    size_m: tuple[float, float] = (1000.0, 1000.0),
    resolution_m: float = 2.0,
    depth_range: tuple[float, float] = (-80.0, -15.0),
    origin: tuple[float, float] = (0.0, 0.0),
) -> Terrain:
    """A meandering trench (60-120 m wide) across a field of asymmetric parallel ridges
    (100-180 m spacing, height varying along strike), with fractal roughness. Heights in m."""
    depth_range = _check_depth_range(depth_range)
    rng = np.random.default_rng(seed)
    x, y, X, Y = _grid(size_m, resolution_m, origin)
    res = float(resolution_m)
    shape = X.shape

    strike = rng.uniform(0.0, np.pi)
    a = np.cos(strike) * X + np.sin(strike) * Y  # across-strike
    spacing = rng.uniform(100.0, 180.0)
    bend = _fractal(rng, shape, res, 500.0, 2, 0.5)
    bend *= 0.25 * spacing / (bend.std() + 1e-12)
    ph = 2 * np.pi * (a + bend) / spacing + rng.uniform(0, 2 * np.pi)
    # Two Fourier terms: asymmetric ridges (one steep flank, like tilted blocks), smooth crests.
    crest = np.sin(ph) + 0.35 * np.sin(2 * ph)
    along = 1.0 + 0.5 * np.tanh(_fractal(rng, shape, res, 400.0, 2, 0.6) / 0.5)
    ridges = rng.uniform(5.0, 8.0) * along * crest

    # Trench roughly across the ridges, meandering with ~300-600 m wavelength.
    tdir = strike + 0.5 * np.pi + rng.uniform(-0.5, 0.5)
    ta = np.cos(tdir) * X + np.sin(tdir) * Y
    tb = -np.sin(tdir) * X + np.cos(tdir) * Y
    offset = rng.uniform(-0.15, 0.15) * min(np.ptp(X), np.ptp(Y))
    meander = rng.uniform(20.0, 60.0) * np.sin(2 * np.pi * ta / rng.uniform(300.0, 600.0) + rng.uniform(0, 2 * np.pi))
    width = rng.uniform(60.0, 120.0)
    dist = tb - offset - meander
    trench = -rng.uniform(20.0, 30.0) * np.exp(-0.5 * (dist / (0.35 * width)) ** 2)
    # Trench floor deepens along its axis.
    trench *= 1.0 + 0.3 * ta / (0.5 * np.ptp(X) + 1e-12)

    rough = 0.6 * _fractal(rng, shape, res, 80.0, 4, 0.45)
    bed = _slope(rng, X, Y, rng.uniform(0.005, 0.02))
    return _finish(ridges + trench + rough + bed, x, y, "trench_ridges", seed, depth_range, res)


# The embedded default has a shelf-like relief (25 m over 1 km, slopes of a few degrees), like
# the mostly gentle survey area of the paper: with the full -80...-15 m range an SVGP of
# ~1000 inducing points leaves metre-scale residuals and the unseen centre cannot be
# predicted at all, which would make every DI/UI comparison meaningless.
DEFAULT_DEPTH_RANGE: tuple[float, float] = (-60.0, -35.0)


def hills_and_ridges(
    seed: int = 0,
    size_m: tuple[float, float] = (1000.0, 1000.0),
    resolution_m: float = 2.0,
    depth_range: tuple[float, float] = DEFAULT_DEPTH_RANGE,
    origin: tuple[float, float] = (0.0, 0.0),
) -> Terrain:
    """Multi-scale rolling hills plus ridges from ridged noise (the default seabed).

    Fractal hills (5 octaves, 400 m down to 25 m wavelength), ridges along the zero
    lines of smooth noise (``exp(-n^2 / 2w^2)``, ridges ~30-60 m wide, 100-400 m apart), mild 12-25 m roughness and a regional slope. The
    spectrum is cut below ~12 m so an SVGP map with ~1000 inducing points can follow it.
    """
    depth_range = _check_depth_range(depth_range)
    rng = np.random.default_rng(seed)
    x, y, X, Y = _grid(size_m, resolution_m, origin)
    res = float(resolution_m)
    shape = X.shape
    hills = 10.0 * _fractal(rng, shape, res, 400.0, 5, 0.45, min_wavelength_m=12.0)
    n = _fractal(rng, shape, res, 500.0, 2, 0.35, min_wavelength_m=12.0)
    n /= n.std() + 1e-12
    # Ridge lines where the smooth noise crosses zero; a Gaussian keeps the crests smooth.
    ridges = 10.0 * np.exp(-0.5 * (n / 0.3) ** 2)
    rough = 0.25 * _fractal(rng, shape, res, 25.0, 2, 0.5, min_wavelength_m=12.0)
    bed = _slope(rng, X, Y, rng.uniform(0.015, 0.03))
    return _finish(hills + ridges + rough + bed, x, y, "hills_and_ridges", seed, depth_range, res)


TERRAINS: dict[str, Callable[..., Terrain]] = {
    "hills_and_ridges": hills_and_ridges,
    "rolling_hills": rolling_hills,
    "sand_waves": sand_waves,
    "trench_ridges": trench_ridges,
}

DEFAULT_TERRAIN = "hills_and_ridges"


def terrain_names() -> list[str]:
    """Registered generator names (sorted), plus the alias ``"default"``."""
    return sorted(TERRAINS) + ["default"]


def make_terrain(name: str, seed: int = 0, **kwargs: object) -> Terrain:
    """Build the procedural terrain ``name`` (or ``"default"`` → ``DEFAULT_TERRAIN``).

    ``kwargs`` are passed to the generator: ``size_m`` (m, m), ``resolution_m`` (m),
    ``depth_range`` (m, z up), ``origin`` (m, map frame of the lower-left cell centre).
    """
    key = DEFAULT_TERRAIN if name == "default" else name
    if key not in TERRAINS:
        raise ValueError(
            f"unknown terrain {name!r}; valid names: {', '.join(terrain_names())}"
        )
    allowed = {"size_m", "resolution_m", "depth_range", "origin"}
    bad = sorted(set(kwargs) - allowed)
    if bad:
        raise ValueError(
            f"unknown terrain option(s) {bad}; generators accept {sorted(allowed)} and seed"
        )
    return TERRAINS[key](seed=seed, **kwargs)
