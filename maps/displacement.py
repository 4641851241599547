"""``map_displacement``: the rigid horizontal motion (shift, optionally a small rotation) that
best aligns the true seabed with a map, found by a deterministic coarse-to-fine lattice search
and a Nelder–Mead polish of the RMS of map − moved truth on a grid (map frame, m).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize

from auvgp_env.sim.terrain import Terrain
from maps.metrics import MeanSource, grid_points, mean_function

__all__ = ["DisplacementResult", "map_displacement"]

HeightFn = Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]


@dataclass(frozen=True)
class DisplacementResult:
    """Result of ``map_displacement``: the rigid horizontal motion that best aligns the truth with a map.

    The map is modelled as the true seabed moved by ``T(q) = c + R(θ)(q − c) + (dx, dy)``
    (rotation ``θ`` about the extent centre ``c``, then the shift), i.e.
    ``map(p) ≈ truth(T⁻¹(p))``: a seabed feature truly at q appears in the map at T(q).

    Attributes:
        shift: ``(dx, dy)`` (m, map frame) of the best T.
        rotation_rad: θ of the best T (rad, counter-clockwise; 0 when no rotation was searched).
        rms_before: RMS of map − truth over the used grid points without moving the truth (m).
        rms_after: the same RMS after moving the truth by the best T (m).
        offset_m: mean of map − moved truth over the used points (m; a vertical bias, not removed
            from ``rms_after`` unless ``fit_offset`` was set).
        xy: ``(ny, nx, 2)`` cell-centre grid over ``extent`` (m, map frame).
        used: ``(ny, nx)`` bool, the grid points in the RMS (mask, finite map, and truth finite
            under every candidate T, so every candidate is scored on the same points).
        at_search_edge: the best shift lies on the border of the ±``search_m`` box (or the best
            rotation on the border of its range): the true displacement may be larger.
    """

    shift: tuple[float, float]
    rotation_rad: float
    rms_before: float
    rms_after: float
    offset_m: float
    xy: NDArray[np.float64]
    used: NDArray[np.bool_]
    at_search_edge: bool

    @property
    def distance(self) -> float:
        """Length of the shift (m)."""
        return float(math.hypot(*self.shift))

    @property
    def n_points(self) -> int:
        """Number of grid points in the RMS."""
        return int(np.count_nonzero(self.used))


def _bilinear_raster(z: NDArray[np.float64], x0: float, y0: float, h: float) -> HeightFn:
    """Bilinear interpolant of ``z[j, i]`` at ``(x0 + i·h, y0 + j·h)``; NaN outside the nodes."""
    ny, nx = z.shape

    def f(x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        u = (x - x0) / h
        v = (y - y0) / h
        inside = (u >= 0) & (u <= nx - 1) & (v >= 0) & (v <= ny - 1)
        i = np.clip(np.floor(np.where(inside, u, 0.0)), 0, nx - 2).astype(np.intp)
        j = np.clip(np.floor(np.where(inside, v, 0.0)), 0, ny - 2).astype(np.intp)
        a = np.where(inside, u, 0.0) - i
        b = np.where(inside, v, 0.0) - j
        out = (z[j, i] * (1 - a) + z[j, i + 1] * a) * (1 - b) + (z[j + 1, i] * (1 - a) + z[j + 1, i + 1] * a) * b
        return np.where(inside, out, np.nan)

    return f


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and math.isfinite(v)


def _check_search(search_m: float, step_m: float, rotation_deg: float, rotation_step_deg: float,
                  coarse_step_m: float | None, extent: Sequence[float]) -> float:
    """Validate the search settings → the coarse lattice step (m)."""
    for name, v in (("search_m", search_m), ("step_m", step_m), ("rotation_step_deg", rotation_step_deg)):
        if not (_is_number(v) and v > 0):
            raise ValueError(f"{name} must be a positive finite number, got {v!r}")
    if not (_is_number(rotation_deg) and rotation_deg >= 0):
        raise ValueError(f"rotation_deg must be a finite half-width >= 0 (deg), got {rotation_deg!r}")
    coarse = 4.0 * float(step_m) if coarse_step_m is None else float(coarse_step_m)
    if not (math.isfinite(coarse) and coarse >= step_m):
        raise ValueError(f"coarse_step_m must be finite and >= step_m = {step_m}, got {coarse_step_m!r}")
    if len(extent) != 4:
        raise ValueError(f"extent must be (xmin, xmax, ymin, ymax) in metres, got {extent!r}")
    return coarse


def _grid_and_mask(extent: Sequence[float], shape: tuple[int, int],
                   mask: ArrayLike | None) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The ``(ny, nx, 2)`` cell-centre grid (m) and the ``(ny, nx)`` points to use (``mask``, if any)."""
    xy = grid_points(extent, shape)  # validates extent and shape
    used = np.ones(xy.shape[:2], dtype=bool)
    if mask is not None:
        mk = np.asarray(mask)
        if mk.shape != used.shape or mk.dtype.kind != "b":
            raise ValueError(f"mask must be a bool array of the grid shape {used.shape}, got {mk.dtype} {mk.shape}")
        used &= mk
    return xy, used


def _truth_function(truth: Terrain | MeanSource, extent: tuple[float, float, float, float], search_m: float,
                    step_m: float, rotation_deg: float) -> HeightFn:
    """The truth as a callable (x, y) → z (m), NaN outside its domain.

    A ``height(x, y)`` object is used directly; a map or predictor is rasterised once at
    ``step_m`` over the extent padded so every moved grid point falls inside (shift, rotation
    sweep, one cell), then interpolated bilinearly.
    """
    height = getattr(truth, "height", None)
    if callable(height):
        def t_of(x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.asarray(height(x, y), dtype=np.float64)

        return t_of
    # Without height() it must be a map or predictor (mean_function raises the ValueError otherwise).
    t_mean = mean_function(cast(MeanSource, truth))
    x0, x1, y0, y1 = extent
    half = 0.5 * math.hypot(x1 - x0, y1 - y0)
    pad = float(search_m) + half * math.sin(math.radians(rotation_deg)) * 1.01 + 2 * float(step_m)
    h = float(step_m)
    rx = np.arange(x0 - pad, x1 + pad + h, h)
    ry = np.arange(y0 - pad, y1 + pad + h, h)
    gx, gy = np.meshgrid(rx, ry)
    zr = t_mean(np.stack([gx.ravel(), gy.ravel()], axis=1)).reshape(gx.shape)
    return _bilinear_raster(np.asarray(zr, dtype=np.float64), float(rx[0]), float(ry[0]), h)


def _move_back(p: NDArray[np.float64], d: NDArray[np.float64], th: float, c: NDArray[np.float64]) -> NDArray[np.float64]:
    """T⁻¹(p) = c + R(−θ)(p − c − d) for points p (N, 2) and shifts d (K, 2): (K, N, 2) (m)."""
    q = p[None, :, :] - c - d[:, None, :]
    ct, st = math.cos(th), math.sin(th)
    return np.stack([ct * q[..., 0] + st * q[..., 1], -st * q[..., 0] + ct * q[..., 1]], axis=-1) + c


class _Alignment:
    """The RMS of map − moved truth over the used grid points, as a function of the motion."""

    def __init__(self, xy: NDArray[np.float64], used: NDArray[np.bool_], mu: NDArray[np.float64],
                 t_of: HeightFn, centre: NDArray[np.float64], fit_offset: bool) -> None:
        self.p, self.m = xy[used], mu[used]
        self.t_of, self.c, self.fit_offset = t_of, centre, fit_offset

    def rms(self, d: NDArray[np.float64], th: float) -> NDArray[np.float64]:
        """RMS (m) for shifts d (K, 2) at rotation th, in chunks bounding memory (~2e6 values)."""
        n = self.p.shape[0]
        out = np.empty(d.shape[0])
        k = max(1, 2_000_000 // n)
        for a in range(0, d.shape[0], k):
            q = _move_back(self.p, d[a : a + k], th, self.c)
            r = self.m[None, :] - self.t_of(q[..., 0], q[..., 1])
            ms = np.mean(r * r, axis=1)
            if self.fit_offset:
                ms = ms - np.mean(r, axis=1) ** 2
            out[a : a + k] = np.sqrt(np.maximum(ms, 0.0))
        return out

    def offset(self, d: NDArray[np.float64], th: float) -> float:
        """Mean of map − truth moved by shift ``d`` (2,) and rotation ``th`` (m)."""
        q = _move_back(self.p, d[None, :], th, self.c)[0]
        return float(np.mean(self.m - self.t_of(q[:, 0], q[:, 1])))


def _drop_undefined(xy: NDArray[np.float64], used: NDArray[np.bool_], t_of: HeightFn, centre: NDArray[np.float64],
                    s: float, angles: NDArray[np.float64]) -> None:
    """Same points for every candidate: unmark (in place) those whose truth is undefined at a
    corner of the ±``s`` search box (or no shift) at the extreme and zero rotations."""
    corners = np.array([[-s, -s], [-s, s], [s, -s], [s, s], [0.0, 0.0]])
    for th in {float(angles[0]), 0.0, float(angles[-1])}:
        q = _move_back(xy[used], corners, th, centre)
        ok = np.isfinite(t_of(q[..., 0], q[..., 1])).all(axis=0)
        idx = np.flatnonzero(used.ravel())
        used.ravel()[idx[~ok]] = False


def _lattice_search(al: _Alignment, angles: NDArray[np.float64], s: float, coarse: float,
                    step_m: float) -> tuple[NDArray[np.float64], float, float]:
    """Coarse shifts at every rotation, then fine shifts around the coarse best at its rotation
    and the two neighbouring ones → ``(best shift (2,), best rotation, best RMS)``."""
    n_c = int(math.floor(s / coarse + 1e-9))
    coarse_shifts = np.arange(-n_c, n_c + 1) * coarse
    cx, cy = np.meshgrid(coarse_shifts, coarse_shifts)
    cd = np.stack([cx.ravel(), cy.ravel()], axis=1)
    coarse_rms = np.stack([al.rms(cd, float(th)) for th in angles])  # (n_angles, K)
    ia, ik = np.unravel_index(int(np.argmin(coarse_rms)), coarse_rms.shape)
    best_d, best_a = cd[ik], int(ia)
    n_f = int(round(coarse / step_m))
    fine = np.arange(-n_f, n_f + 1) * float(step_m)
    fx, fy = np.meshgrid(best_d[0] + fine, best_d[1] + fine)
    keep = (np.abs(fx) <= s + 1e-9) & (np.abs(fy) <= s + 1e-9)
    best_rms, best_th = float("inf"), 0.0
    for a in range(max(best_a - 1, 0), min(best_a + 1, angles.size - 1) + 1):
        r = np.full(fx.shape, np.inf)
        r[keep] = al.rms(np.stack([fx[keep], fy[keep]], axis=1), float(angles[a]))
        j, i = np.unravel_index(int(np.argmin(r)), r.shape)
        if r[j, i] < best_rms:
            best_rms, best_th = float(r[j, i]), float(angles[a])
            best_d = np.array([fx[j, i], fy[j, i]])
    return best_d, best_th, best_rms


def _polish(al: _Alignment, best: tuple[NDArray[np.float64], float, float], s: float, step_m: float,
            rot_max: float, rotation_step_deg: float) -> tuple[NDArray[np.float64], float, float]:
    """Sub-step polish: Nelder–Mead from the lattice best (the lattice point nearest the true
    minimum need not be the lattice best on an anisotropic basin), in units of the lattice steps;
    kept only if it lowers the RMS. Candidates outside the search box score inf."""
    best_d, best_th, best_rms = best
    rstep = math.radians(rotation_step_deg)
    search_rot = rot_max > 0

    def objective(v: NDArray[np.float64]) -> float:
        d = v[:2] * float(step_m)
        th = float(v[2]) * rstep if search_rot else best_th
        if np.any(np.abs(d) > s) or abs(th) > rot_max + 1e-12:
            return float("inf")
        return float(al.rms(d[None, :], th)[0])

    v0 = np.r_[best_d / float(step_m), [best_th / rstep] if search_rot else []]
    simplex = np.vstack([v0] + [v0 + 0.5 * e for e in np.eye(v0.size)])
    res = minimize(objective, v0, method="Nelder-Mead",
                   options={"initial_simplex": simplex, "xatol": 1e-3, "fatol": 1e-9, "maxiter": 400})
    if np.isfinite(res.fun) and float(res.fun) < best_rms:
        best_d, best_rms = np.asarray(res.x[:2]) * float(step_m), float(res.fun)
        if search_rot:
            best_th = float(res.x[2]) * rstep
    return best_d, best_th, best_rms


def map_displacement(
    predictor_or_map: MeanSource,
    truth: Terrain | MeanSource,
    extent: Sequence[float],
    search_m: float = 40.0,
    step_m: float = 1.0,
    shape: tuple[int, int] = (100, 100),
    mask: ArrayLike | None = None,
    rotation_deg: float = 0.0,
    rotation_step_deg: float = 0.25,
    coarse_step_m: float | None = None,
    fit_offset: bool = False,
) -> DisplacementResult:
    """Horizontal shift (and optionally small rotation) that best aligns the true seabed with a map.

    The map's posterior mean μ is evaluated once on the ``shape`` cell-centre grid over
    ``extent`` (``maps.metrics.grid_points``); the truth t is evaluated at the grid points moved
    back by a candidate T (see ``DisplacementResult``), and the candidate minimising
    RMS(T) = √(mean_p (μ(p) − t(T⁻¹(p)))²) over the used points wins. Search, deterministic:

    1. coarse: shifts on a lattice of spacing ``coarse_step_m`` (default 4·``step_m``) over
       [−``search_m``, ``search_m``]², at every rotation of the rotation lattice;
    2. fine: shifts at ``step_m`` within ± one coarse step of the coarse best, at the coarse best
       rotation and its two lattice neighbours;
    3. polish: Nelder–Mead on (dx, dy[, θ]) from the fine best to ~1e-3 of a lattice step
       (kept only if it lowers the RMS), so the result is not limited to the lattice.

    The coarse stage finds the global minimum only if the RMS basin around it is wider than the
    coarse step, i.e. the seabed's correlation length is well above ``coarse_step_m`` (metres
    for the simulated seabeds); lower it for rougher surfaces. Only points where the truth is
    finite under every corner of the search box (and every rotation) are used, so all
    candidates are compared on the same points; near the truth's border the area shrinks by
    about ``search_m``.

    Args:
        predictor_or_map: the map, an ``SVGPMap`` or a ``MapPredictor`` (``maps.metrics.mean_function``).
        truth: the true seabed: anything with ``height(x, y)`` (an ``auvgp_env.sim.terrain.Terrain``,
            evaluated directly) or a predictor/map (rasterised once at ``step_m`` over the extent
            padded by the search range, then interpolated bilinearly).
        extent: ``(xmin, xmax, ymin, ymax)`` of the grid (m, map frame).
        search_m: half-width of the shift search box (m).
        step_m: fine shift lattice spacing (m).
        shape: ``(ny, nx)`` grid of points where map and truth are compared.
        mask: optional ``(ny, nx)`` bool, the grid points to compare (e.g. a ring without the
            centre).
        rotation_deg: half-width of the rotation search (deg); 0 searches shifts only.
        rotation_step_deg: rotation lattice spacing (deg).
        coarse_step_m: coarse shift lattice spacing (m); default ``4·step_m``.
        fit_offset: if True, a constant vertical offset is removed per candidate (the RMS is then
            the standard deviation of map − moved truth), so a vertical bias cannot pull the shift.
    """
    coarse = _check_search(search_m, step_m, rotation_deg, rotation_step_deg, coarse_step_m, extent)
    search_m, step_m, rotation_step_deg = float(search_m), float(step_m), float(rotation_step_deg)
    xy, used = _grid_and_mask(extent, shape, mask)
    x0, x1, y0, y1 = (float(v) for v in extent)
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    t_of = _truth_function(truth, (x0, x1, y0, y1), search_m, step_m, rotation_deg)
    mu = np.full(used.shape, np.nan)
    pts = xy[used]
    if pts.shape[0]:
        mu[used] = mean_function(predictor_or_map)(pts).reshape(-1)
    used &= np.isfinite(mu)

    rot_max = math.radians(rotation_deg)
    n_rot = int(math.floor(rotation_deg / rotation_step_deg + 1e-9))
    angles: NDArray[np.float64] = np.arange(-n_rot, n_rot + 1, dtype=np.float64) * math.radians(rotation_step_deg)
    s = float(search_m)
    _drop_undefined(xy, used, t_of, c, s, angles)
    n = int(np.count_nonzero(used))
    if n < 10:
        raise ValueError(
            f"only {n} grid points have a finite map and a truth defined over the whole ±{search_m} m search; "
            "enlarge the extent or the mask, lower search_m, or check that map and truth overlap"
        )
    al = _Alignment(xy, used, mu, t_of, c, fit_offset)
    best_d, best_th, best_rms = _polish(al, _lattice_search(al, angles, s, coarse, step_m), s, step_m, rot_max,
                                        rotation_step_deg)
    offset = al.offset(best_d, best_th)
    rms_before = float(al.rms(np.zeros((1, 2)), 0.0)[0])
    edge = bool(np.any(np.abs(best_d) >= s - 0.5 * float(step_m))) or bool(
        rot_max > 0 and abs(best_th) >= angles[-1] - 0.5 * math.radians(rotation_step_deg)
    )
    return DisplacementResult(
        (float(best_d[0]), float(best_d[1])), best_th, rms_before, best_rms, offset, xy, used, edge
    )
