"""Array-level map-evaluation metrics: consistency error, RMSE, 95 % CIs, Tr(K_ss), grid sampling.

``consistency_error`` is the consistency-based error evaluation of Roman & Singh (2006) in the
gridded form used by Bore et al. (2018) and by the paper (Table I): see docs/maps-prediction.md
for the exact definition implemented here.

Two ways to turn a map into the point set it is compared with:

- ``posterior_point_cloud``: the paper's, the posterior mean at the cell centres of a grid
  (100 × 100). Against a dense ground-truth (GT) cloud the nearest-neighbour distances then
  carry the grid's horizontal spacing: even the true seabed scores metres (a sampling floor).
- ``posterior_point_cloud_at`` / ``matched_consistency_error``: the posterior mean at the
  horizontal positions of the GT soundings themselves (a cloud as dense as, and co-located
  with, the GT cloud). A map equal to the surface the GT points lie on scores exactly 0; a
  map offset by c metres scores ≤ |c|.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:  # pragma: no cover
    from maps.predictor import MapPredictor
    from maps.svgp_map import SVGPMap

__all__ = [
    "ConsistencyResult",
    "consistency_error",
    "rmse",
    "mean_ci95",
    "trace_kss",
    "grid_points",
    "evaluate_on_grid",
    "posterior_point_cloud",
    "posterior_point_cloud_at",
    "matched_consistency_error",
    "DisplacementResult",
    "map_displacement",
]


@dataclass(frozen=True)
class ConsistencyResult:
    """Result of ``consistency_error``.

    Attributes:
        rms: RMS of the per-cell errors over the cells where a comparison was possible (m).
        error_map: ``(ny, nx)`` per-cell consistency error (m); NaN where fewer than two point
            sets meet (row ``j`` ↔ y, column ``i`` ↔ x, row 0 at ``ymin``).
        extent: ``(xmin, xmax, ymin, ymax)`` of the grid (m, map frame).
        n_valid: number of cells with a defined error.
        n_fallback: sampled points whose nearest neighbour had to be searched exactly inside
            the 3×3 neighbourhood (global nearest neighbour farther than one cell).
    """

    rms: float
    error_map: NDArray[np.float64]
    extent: tuple[float, float, float, float]
    n_valid: int
    n_fallback: int

    @property
    def mean(self) -> float:
        """Mean per-cell error (m) over valid cells."""
        v = self.error_map[np.isfinite(self.error_map)]
        return float(v.mean()) if v.size else float("nan")


def _as_points(p: ArrayLike, name: str) -> NDArray[np.float64]:
    a = np.asarray(p)
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be a real numeric (N, 3) array of x, y, z in metres, got dtype {a.dtype}")
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3) = (x, y, z) in metres, got {a.shape}")
    a = a.astype(np.float64)
    return a[np.isfinite(a).all(axis=1)]


def consistency_error(
    point_sets: Sequence[ArrayLike],
    extent: Sequence[float] | None = None,
    shape: tuple[int, int] = (100, 100),
    n_samples: int = 10,
    rng: np.random.Generator | int | None = 0,
) -> ConsistencyResult:
    """Consistency-based error between two or more 3-D point sets (Roman & Singh 2006).

    The area ``extent`` is cut into ``shape = (ny, nx)`` cells. For every cell and each of
    ``n_samples`` repetitions: for every point set *m* with points in the cell, draw one of
    them at random; its 3-D Euclidean distance to the nearest point of every *other* set *n*
    within the 3×3 cell neighbourhood is computed; the repetition's value is the maximum over
    all such (m, n). The cell error is the mean over repetitions; ``rms`` is the root mean
    square over the cells where at least one (m, n) comparison exists.

    Args:
        point_sets: ≥ 2 arrays ``(N_k, 3)`` of x, y, z (m, map frame); non-finite rows ignored.
            For the paper's metric: the ground-truth point cloud and the SVGP posterior-mean
            point cloud sampled on a 100 × 100 grid (``posterior_point_cloud``); for the
            refined one without a sampling floor see ``matched_consistency_error``.
        extent: ``(xmin, xmax, ymin, ymax)`` of the grid (m); default the union bounding box.
        shape: ``(ny, nx)`` number of cells.
        n_samples: random draws per set and cell (auvlib uses 10).
        rng: ``numpy.random.Generator`` or seed for the draws (same seed → same result).
    """
    if len(point_sets) < 2:
        raise ValueError(f"consistency_error needs at least 2 point sets, got {len(point_sets)}")
    sets = [_as_points(p, f"point_sets[{k}]") for k, p in enumerate(point_sets)]
    ny, nx = int(shape[0]), int(shape[1])
    if ny < 1 or nx < 1:
        raise ValueError(f"shape must be (ny, nx) with positive entries, got {shape}")
    if int(n_samples) < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples}")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    if extent is None:
        allp = np.concatenate([s[:, :2] for s in sets if s.size], axis=0) if any(s.size for s in sets) else np.zeros((1, 2))
        extent = (allp[:, 0].min(), allp[:, 0].max(), allp[:, 1].min(), allp[:, 1].max())
    x0, x1, y0, y1 = (float(v) for v in extent)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"extent must satisfy xmin < xmax and ymin < ymax, got {extent}")
    dx, dy = (x1 - x0) / nx, (y1 - y0) / ny

    from scipy.spatial import cKDTree

    ncell = nx * ny
    cells: list[NDArray[np.intp]] = []
    kept: list[NDArray[np.float64]] = []
    for s in sets:
        i = np.floor((s[:, 0] - x0) / dx).astype(np.intp)
        j = np.floor((s[:, 1] - y0) / dy).astype(np.intp)
        # Points exactly on the upper border belong to the last cell.
        i = np.where(s[:, 0] == x1, nx - 1, i)
        j = np.where(s[:, 1] == y1, ny - 1, j)
        inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        kept.append(s[inside])
        cells.append((j * nx + i)[inside])
    occupied = [np.bincount(c, minlength=ncell) > 0 for c in cells]
    # A set is "present in the neighbourhood" of a cell if it occupies any of the 3×3 cells.
    present = [_dilate(o.reshape(ny, nx)).reshape(-1) for o in occupied]
    trees = [cKDTree(p) if p.shape[0] else None for p in kept]
    order = [np.argsort(c, kind="stable") for c in cells]
    starts = [np.searchsorted(c[o], np.arange(ncell + 1)) for c, o in zip(cells, order)]

    best = np.zeros((ncell, int(n_samples)))
    compared = np.zeros(ncell, dtype=bool)
    n_fallback = 0
    for m, (pm, cm) in enumerate(zip(kept, cells)):
        if pm.shape[0] == 0:
            continue
        occ = np.flatnonzero(occupied[m])
        cnt = starts[m][occ + 1] - starts[m][occ]
        # n_samples random members (with replacement) of set m in each occupied cell.
        pick = starts[m][occ][:, None] + np.floor(gen.random((occ.size, int(n_samples))) * cnt[:, None]).astype(np.intp)
        pts = pm[order[m][pick]]  # (n_occ, n_samples, 3)
        for n in range(len(sets)):
            if n == m or trees[n] is None:
                continue
            sel = present[n][occ]
            if not sel.any():
                continue
            q = pts[sel].reshape(-1, 3)
            d, idx = trees[n].query(q)
            # The neighbourhood reaches at least one cell beyond the point horizontally, so a
            # global nearest neighbour closer than min(dx, dy) is inside it; others are redone
            # exactly over the 3×3 neighbourhood.
            far = d >= min(dx, dy)
            nb_cell = cells[n][idx]
            qi = np.floor((q[:, 0] - x0) / dx).clip(0, nx - 1).astype(np.intp)
            qj = np.floor((q[:, 1] - y0) / dy).clip(0, ny - 1).astype(np.intp)
            outside = (np.abs(nb_cell % nx - qi) > 1) | (np.abs(nb_cell // nx - qj) > 1)
            redo = np.flatnonzero(far & outside)
            for r in redo:  # rare: only where sets disagree by more than a cell size
                d[r] = _nearest_in_neighbourhood(q[r], kept[n], order[n], starts[n], qi[r], qj[r], nx, ny)
            n_fallback += int(redo.size)
            cidx = occ[sel]
            best[cidx] = np.maximum(best[cidx], d.reshape(-1, int(n_samples)))
            compared[cidx] = True
    err = np.full(ncell, np.nan)
    err[compared] = best[compared].mean(axis=1)
    vals = err[compared]
    rms = float(np.sqrt(np.mean(vals * vals))) if vals.size else float("nan")
    return ConsistencyResult(rms, err.reshape(ny, nx), (x0, x1, y0, y1), int(vals.size), n_fallback)


def _dilate(o: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """3×3 binary dilation (cells touching an occupied cell, borders clipped)."""
    p = np.pad(o, 1)
    out = np.zeros_like(o)
    for a in range(3):
        for b in range(3):
            out |= p[a : a + o.shape[0], b : b + o.shape[1]]
    return out


def _nearest_in_neighbourhood(
    q: NDArray[np.float64],
    pts: NDArray[np.float64],
    order: NDArray[np.intp],
    starts: NDArray[np.intp],
    qi: int,
    qj: int,
    nx: int,
    ny: int,
) -> float:
    rows = []
    for jj in range(max(qj - 1, 0), min(qj + 1, ny - 1) + 1):
        for ii in range(max(qi - 1, 0), min(qi + 1, nx - 1) + 1):
            c = jj * nx + ii
            rows.append(order[starts[c] : starts[c + 1]])
    idx = np.concatenate(rows)
    if idx.size == 0:  # cannot happen: the set is present in the neighbourhood
        return float("nan")
    return float(np.sqrt(((pts[idx] - q) ** 2).sum(axis=1)).min())


def rmse(a: ArrayLike, b: ArrayLike, mask: ArrayLike | None = None) -> float:
    """Root-mean-square of ``a − b`` over ``mask`` (and finite pairs); NaN if nothing is left."""
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        raise ValueError(f"rmse needs arrays of the same shape, got {x.shape} and {y.shape}")
    ok = np.isfinite(x) & np.isfinite(y)
    if mask is not None:
        mk = np.asarray(mask, dtype=bool)
        if mk.shape != x.shape:
            raise ValueError(f"rmse mask must have shape {x.shape}, got {mk.shape}")
        ok &= mk
    if not ok.any():
        return float("nan")
    d = x[ok] - y[ok]
    return float(np.sqrt(np.mean(d * d)))


def mean_ci95(values: ArrayLike) -> tuple[float, float]:
    """Mean and Student-t 95 % confidence half-width of the finite ``values``.

    Half-width = t_{0.975, n−1} · s / √n with the sample standard deviation s (ddof = 1);
    NaN for fewer than two values (mean is NaN for none).
    """
    from scipy.stats import t

    v = np.asarray(values, dtype=np.float64).reshape(-1)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    if v.size == 1:
        return float(v[0]), float("nan")
    half = float(t.ppf(0.975, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return float(v.mean()), half


def trace_kss(svgp_map: SVGPMap, posterior: bool = False) -> float:
    """Tr(K_ss) (m²), the paper's Table I column: trace of the kernel matrix over the inducing points.

    ``posterior=False`` (the paper's column): Σ_s k(z_s, z_s) = S·σ² for the stationary Matérn
    kernel. ``posterior=True``: trace of the unwhitened q(u) covariance L S_q Lᵀ, i.e. the
    summed posterior variance at the inducing points.
    """
    import torch

    model = svgp_map.model
    with torch.no_grad():
        Z = model.variational_strategy.inducing_points
        if not posterior:
            return float(model.cov(Z, diag=True).sum())
        from maps.compiled import CompiledPredictor

        comp = CompiledPredictor(svgp_map)
        q = model.variational_strategy._variational_distribution()
        Sq = q.covariance_matrix.detach().double().numpy()
        return float(np.einsum("ij,jk,ik->", comp.L, Sq, comp.L))


def grid_points(extent: Sequence[float], shape: tuple[int, int] = (100, 100)) -> NDArray[np.float64]:
    """``(ny, nx, 2)`` cell-centre points of a regular grid over ``extent`` (m, map frame)."""
    x0, x1, y0, y1 = (float(v) for v in extent)
    ny, nx = int(shape[0]), int(shape[1])
    if ny < 1 or nx < 1 or not (x1 > x0 and y1 > y0):
        raise ValueError(f"need a non-empty extent and positive shape, got extent={extent}, shape={shape}")
    xs = x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx
    ys = y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx, gy], axis=-1)


def evaluate_on_grid(
    predictor: MapPredictor,
    extent: Sequence[float] | None = None,
    shape: tuple[int, int] = (100, 100),
    include_noise: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(xy (ny, nx, 2), mean (ny, nx), var (ny, nx))`` of ``predictor`` on a cell-centre grid.

    ``extent`` defaults to ``predictor.extent``.
    """
    xy = grid_points(predictor.extent if extent is None else extent, shape)
    mean, var = predictor.predict(xy, include_noise=include_noise)
    return xy, np.asarray(mean, dtype=np.float64), np.asarray(var, dtype=np.float64)


def posterior_point_cloud(
    predictor: MapPredictor, extent: Sequence[float] | None = None, shape: tuple[int, int] = (100, 100)
) -> NDArray[np.float64]:
    """``(ny·nx, 3)`` points (x, y, posterior mean z) sampled on a grid (paper: 100 × 100).

    Compared with a dense GT cloud this carries the grid's horizontal spacing into every
    nearest-neighbour distance (a sampling floor); ``posterior_point_cloud_at`` has none.
    """
    xy, mean, _ = evaluate_on_grid(predictor, extent, shape)
    return np.concatenate([xy.reshape(-1, 2), mean.reshape(-1, 1)], axis=1)


def _mean_function(predictor_or_map: Any) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    """Posterior-mean callable ``(n, 2) → (n,)`` of a map or predictor.

    An ``SVGPMap`` (anything with ``compiled()``) goes through its exact compiled predictor; a
    predictor's ``predict_mean`` is used where it exists (it skips the O(S²) variance term),
    else ``predict(xy)[0]``.
    """
    p = predictor_or_map.compiled() if callable(getattr(predictor_or_map, "compiled", None)) else predictor_or_map
    if callable(getattr(p, "predict_mean", None)):
        return lambda q: np.asarray(p.predict_mean(q), dtype=np.float64)
    if callable(getattr(p, "predict", None)):
        return lambda q: np.asarray(p.predict(q)[0], dtype=np.float64)
    raise ValueError(
        f"expected a map predictor (with predict/predict_mean) or an SVGPMap (with compiled()), got {type(p).__name__}"
    )


def posterior_point_cloud_at(
    predictor_or_map: Any, points: ArrayLike, chunk_size: int = 65536
) -> NDArray[np.float64]:
    """``(N, 3)`` points (x, y, posterior mean z) at the horizontal positions of ``points`` (matched sampling).

    Row k is ``(x_k, y_k, mean(x_k, y_k))`` for row k of ``points``: the map evaluated where
    each GT sounding lies, so the cloud is as dense as, and co-located with, the GT cloud
    (unlike the paper's grid sampling, ``posterior_point_cloud``). Rows with non-finite x or y
    get z = NaN (``consistency_error`` ignores them).

    Args:
        predictor_or_map: an ``SVGPMap`` (evaluated through its exact ``compiled()`` predictor)
            or any ``MapPredictor`` (``predict_mean`` used if present).
        points: ``(N, 2)`` x, y or ``(N, 3)`` x, y, z soundings (m, map frame); z is ignored.
        chunk_size: queries per call, bounding the memory of predictors that do not chunk.
    """
    a = np.asarray(points)
    if a.dtype.kind not in "iuf":
        raise ValueError(
            f"points must be a real numeric (N, 2) or (N, 3) array of x, y[, z] in metres, got dtype {a.dtype}; "
            "convert with np.asarray(points, dtype=float)"
        )
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise ValueError(f"points must have shape (N, 2) = (x, y) or (N, 3) = (x, y, z) in metres, got {a.shape}")
    if int(chunk_size) < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    xy = np.ascontiguousarray(a[:, :2], dtype=np.float64)
    mean_of = _mean_function(predictor_or_map)
    z = np.full(xy.shape[0], np.nan)
    ok = np.flatnonzero(np.isfinite(xy).all(axis=1))
    step = int(chunk_size)
    for s in range(0, ok.size, step):
        sel = ok[s : s + step]
        m = mean_of(xy[sel]).reshape(-1)
        if m.shape[0] != sel.size:
            raise ValueError(f"the predictor returned {m.shape[0]} means for {sel.size} queries")
        z[sel] = m
    return np.concatenate([xy, z[:, None]], axis=1)


def matched_consistency_error(
    predictor_or_map: Any,
    gt_points: ArrayLike,
    extent: Sequence[float] | None = None,
    shape: tuple[int, int] = (100, 100),
    n_samples: int = 10,
    rng: np.random.Generator | int | None = 0,
) -> ConsistencyResult:
    """Consistency error of a map against ``gt_points`` with the map sampled at the GT soundings.

    ``consistency_error([gt, posterior_point_cloud_at(map, gt)], extent, shape, n_samples, rng)``:
    the same cells, draws and 3 × 3 nearest-neighbour search as the paper's metric, but without
    its sampling floor. For every GT sounding p the map contributes the point straight above or
    below it, so each nearest-neighbour distance is at most |z_map(p) − z_p|: the surface the
    GT points lie on scores exactly 0, and a constant offset c scores between |c|·cos(slope) and
    |c| (a neighbour at another x, y can be nearer on a slope).

    Args:
        predictor_or_map: an ``SVGPMap`` or a ``MapPredictor`` (see ``posterior_point_cloud_at``).
        gt_points: ``(N, 3)`` ground-truth soundings x, y, z (m, map frame).
        extent, shape, n_samples, rng: as in ``consistency_error``.
    """
    gt = _as_points(gt_points, "gt_points")
    return consistency_error([gt, posterior_point_cloud_at(predictor_or_map, gt)], extent, shape, n_samples, rng)


# ---------------------------------------------------------------------------------------------- displacement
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


def _bilinear_raster(
    z: NDArray[np.float64], x0: float, y0: float, h: float
) -> Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]:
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


def map_displacement(
    predictor_or_map: Any,
    truth: Any,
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
    ``extent`` (``grid_points``); the truth t is evaluated at the grid points moved back by a
    candidate T (see ``DisplacementResult``), and the candidate minimising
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
        predictor_or_map: the map, an ``SVGPMap`` or a ``MapPredictor`` (``_mean_function``).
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
    for name, v in (("search_m", search_m), ("step_m", step_m), ("rotation_step_deg", rotation_step_deg)):
        if not (isinstance(v, (int, float, np.integer, np.floating)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive finite number, got {v!r}")
    search_m, step_m, rotation_step_deg = float(search_m), float(step_m), float(rotation_step_deg)
    if not (isinstance(rotation_deg, (int, float, np.integer, np.floating)) and math.isfinite(rotation_deg)
            and rotation_deg >= 0):
        raise ValueError(f"rotation_deg must be a finite half-width >= 0 (deg), got {rotation_deg!r}")
    coarse = 4.0 * float(step_m) if coarse_step_m is None else float(coarse_step_m)
    if not (math.isfinite(coarse) and coarse >= step_m):
        raise ValueError(f"coarse_step_m must be finite and >= step_m = {step_m}, got {coarse_step_m!r}")
    if len(extent) != 4:
        raise ValueError(f"extent must be (xmin, xmax, ymin, ymax) in metres, got {extent!r}")
    xy = grid_points(extent, shape)  # validates extent and shape
    x0, x1, y0, y1 = (float(v) for v in extent)
    c = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    used = np.ones(xy.shape[:2], dtype=bool)
    if mask is not None:
        mk = np.asarray(mask)
        if mk.shape != used.shape or mk.dtype.kind != "b":
            raise ValueError(f"mask must be a bool array of the grid shape {used.shape}, got {mk.dtype} {mk.shape}")
        used &= mk

    # Truth as a callable (x, y) -> z; NaN outside its domain.
    if callable(getattr(truth, "height", None)):
        def t_of(x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.asarray(truth.height(x, y), dtype=np.float64)
    else:
        t_mean = _mean_function(truth)  # raises the ValueError for a non-map
        # Pad so every moved grid point falls inside the raster: shift, rotation sweep, one cell.
        half = 0.5 * math.hypot(x1 - x0, y1 - y0)
        pad = float(search_m) + half * math.sin(math.radians(rotation_deg)) * 1.01 + 2 * float(step_m)
        h = float(step_m)
        rx = np.arange(x0 - pad, x1 + pad + h, h)
        ry = np.arange(y0 - pad, y1 + pad + h, h)
        gx, gy = np.meshgrid(rx, ry)
        zr = t_mean(np.stack([gx.ravel(), gy.ravel()], axis=1)).reshape(gx.shape)
        t_of = _bilinear_raster(np.asarray(zr, dtype=np.float64), float(rx[0]), float(ry[0]), h)

    mu = np.full(used.shape, np.nan)
    pts = xy[used]
    if pts.shape[0]:
        mu[used] = _mean_function(predictor_or_map)(pts).reshape(-1)
    used &= np.isfinite(mu)

    rot_max = math.radians(rotation_deg)
    n_rot = int(math.floor(rotation_deg / rotation_step_deg + 1e-9))
    angles = np.arange(-n_rot, n_rot + 1) * math.radians(rotation_step_deg)
    n_c = int(math.floor(search_m / coarse + 1e-9))
    coarse_shifts = np.arange(-n_c, n_c + 1) * coarse

    def back(p: NDArray[np.float64], d: NDArray[np.float64], th: float) -> NDArray[np.float64]:
        """T⁻¹(p) = c + R(−θ)(p − c − d) for shifts d (K, 2): (K, N, 2)."""
        q = p[None, :, :] - c - d[:, None, :]
        ct, st = math.cos(th), math.sin(th)
        return np.stack([ct * q[..., 0] + st * q[..., 1], -st * q[..., 0] + ct * q[..., 1]], axis=-1) + c

    # Same points for every candidate: drop those whose truth is undefined at a search corner.
    s = float(search_m)
    corners = np.array([[-s, -s], [-s, s], [s, -s], [s, s], [0.0, 0.0]])
    for th in {float(angles[0]), 0.0, float(angles[-1])}:
        q = back(xy[used], corners, th)
        ok = np.isfinite(t_of(q[..., 0], q[..., 1])).all(axis=0)
        idx = np.flatnonzero(used.ravel())
        used.ravel()[idx[~ok]] = False
    n = int(np.count_nonzero(used))
    if n < 10:
        raise ValueError(
            f"only {n} grid points have a finite map and a truth defined over the whole ±{search_m} m search; "
            "enlarge the extent or the mask, lower search_m, or check that map and truth overlap"
        )
    p_used = xy[used]
    m_used = mu[used]

    def rms_of(d: NDArray[np.float64], th: float) -> NDArray[np.float64]:
        """RMS (m) for shifts d (K, 2) at rotation th, in chunks bounding memory (~2e6 values)."""
        out = np.empty(d.shape[0])
        k = max(1, 2_000_000 // n)
        for a in range(0, d.shape[0], k):
            q = back(p_used, d[a : a + k], th)
            r = m_used[None, :] - t_of(q[..., 0], q[..., 1])
            ms = np.mean(r * r, axis=1)
            if fit_offset:
                ms = ms - np.mean(r, axis=1) ** 2
            out[a : a + k] = np.sqrt(np.maximum(ms, 0.0))
        return out

    # 1. coarse lattice over all rotations.
    cx, cy = np.meshgrid(coarse_shifts, coarse_shifts)
    cd = np.stack([cx.ravel(), cy.ravel()], axis=1)
    coarse_rms = np.stack([rms_of(cd, float(th)) for th in angles])  # (n_angles, K)
    ia, ik = np.unravel_index(int(np.argmin(coarse_rms)), coarse_rms.shape)
    best_d, best_a = cd[ik], int(ia)
    # 2. fine lattice around it, at the best rotation and its neighbours.
    n_f = int(round(coarse / step_m))
    fine = np.arange(-n_f, n_f + 1) * float(step_m)
    fx, fy = np.meshgrid(best_d[0] + fine, best_d[1] + fine)
    keep = (np.abs(fx) <= s + 1e-9) & (np.abs(fy) <= s + 1e-9)
    best_rms, best_th = float("inf"), 0.0
    for a in range(max(best_a - 1, 0), min(best_a + 1, angles.size - 1) + 1):
        r = np.full(fx.shape, np.inf)
        r[keep] = rms_of(np.stack([fx[keep], fy[keep]], axis=1), float(angles[a]))
        j, i = np.unravel_index(int(np.argmin(r)), r.shape)
        if r[j, i] < best_rms:
            best_rms, best_th = float(r[j, i]), float(angles[a])
            best_d = np.array([fx[j, i], fy[j, i]])
    # 3. sub-step polish: Nelder–Mead from the lattice best (the lattice point nearest the true
    # minimum need not be the lattice best on an anisotropic basin), in units of the lattice
    # steps; kept only if it lowers the RMS. Candidates outside the search box score inf.
    from scipy.optimize import minimize

    rstep = math.radians(rotation_step_deg)
    search_rot = rot_max > 0

    def objective(v: NDArray[np.float64]) -> float:
        d = v[:2] * float(step_m)
        th = float(v[2]) * rstep if search_rot else best_th
        if np.any(np.abs(d) > s) or abs(th) > rot_max + 1e-12:
            return float("inf")
        return float(rms_of(d[None, :], th)[0])

    v0 = np.r_[best_d / float(step_m), [best_th / rstep] if search_rot else []]
    simplex = np.vstack([v0] + [v0 + 0.5 * e for e in np.eye(v0.size)])
    res = minimize(objective, v0, method="Nelder-Mead",
                   options={"initial_simplex": simplex, "xatol": 1e-3, "fatol": 1e-9, "maxiter": 400})
    if np.isfinite(res.fun) and float(res.fun) < best_rms:
        best_d, best_rms = np.asarray(res.x[:2]) * float(step_m), float(res.fun)
        if search_rot:
            best_th = float(res.x[2]) * rstep
    q = back(p_used, best_d[None, :], best_th)[0]
    offset = float(np.mean(m_used - t_of(q[:, 0], q[:, 1])))
    rms_before = float(rms_of(np.zeros((1, 2)), 0.0)[0])
    edge = bool(np.any(np.abs(best_d) >= s - 0.5 * float(step_m))) or bool(
        rot_max > 0 and abs(best_th) >= angles[-1] - 0.5 * math.radians(rotation_step_deg)
    )
    return DisplacementResult(
        (float(best_d[0]), float(best_d[1])), best_th, rms_before, best_rms, offset, xy, used, edge
    )
