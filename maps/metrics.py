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

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from scipy.stats import t as student_t

from maps.compiled import CompiledPredictor
from maps.predictor import MapPredictor
from maps.svgp_map import SVGPMap

# What the map-sampling metrics accept: a trained map (through its exact compiled predictor) or
# any predictor.
MeanSource = MapPredictor | SVGPMap
# Queries per predictor call of posterior_point_cloud_at (read at call time: the test suite's
# portability check sets it small).
MATCHED_CHUNK = 65536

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
    "MeanSource",
    "mean_function",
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
    grid = _Grid(x0, x1, y0, y1, nx, ny)
    index = [_CellIndex(s, grid) for s in sets]
    best = np.zeros((grid.ncell, int(n_samples)))
    compared = np.zeros(grid.ncell, dtype=bool)
    n_fallback = 0
    for m, im in enumerate(index):
        if im.points.shape[0] == 0:
            continue
        occ = np.flatnonzero(im.occupied)
        cnt = im.starts[occ + 1] - im.starts[occ]
        # n_samples random members (with replacement) of set m in each occupied cell.
        pick = im.starts[occ][:, None] + np.floor(gen.random((occ.size, int(n_samples))) * cnt[:, None]).astype(np.intp)
        pts = im.points[im.order[pick]]  # (n_occ, n_samples, 3)
        for n, other in enumerate(index):
            if n == m or other.tree is None:
                continue
            sel = other.present[occ]
            if not sel.any():
                continue
            d, redone = _distances_to(pts[sel].reshape(-1, 3), other, grid)
            n_fallback += redone
            cidx = occ[sel]
            best[cidx] = np.maximum(best[cidx], d.reshape(-1, int(n_samples)))
            compared[cidx] = True
    err = np.full(grid.ncell, np.nan)
    err[compared] = best[compared].mean(axis=1)
    vals = err[compared]
    rms = float(np.sqrt(np.mean(vals * vals))) if vals.size else float("nan")
    return ConsistencyResult(rms, err.reshape(ny, nx), (x0, x1, y0, y1), int(vals.size), n_fallback)


@dataclass(frozen=True)
class _Grid:
    """The cells of ``consistency_error``: ``(ny, nx)`` cells over ``(x0, x1, y0, y1)`` (m)."""

    x0: float
    x1: float
    y0: float
    y1: float
    nx: int
    ny: int

    @property
    def dx(self) -> float:
        return (self.x1 - self.x0) / self.nx

    @property
    def dy(self) -> float:
        return (self.y1 - self.y0) / self.ny

    @property
    def ncell(self) -> int:
        return self.nx * self.ny


class _CellIndex:
    """One point set binned into the grid: its points inside (``points``), their cell numbers,
    the members of each cell (``order[starts[c]:starts[c + 1]]``), the occupied cells, the cells
    whose 3×3 neighbourhood holds a point (``present``) and a k-d tree (None when empty)."""

    def __init__(self, s: NDArray[np.float64], g: _Grid) -> None:
        i = np.floor((s[:, 0] - g.x0) / g.dx).astype(np.intp)
        j = np.floor((s[:, 1] - g.y0) / g.dy).astype(np.intp)
        # Points exactly on the upper border belong to the last cell.
        i = np.where(s[:, 0] == g.x1, g.nx - 1, i)
        j = np.where(s[:, 1] == g.y1, g.ny - 1, j)
        inside = (i >= 0) & (i < g.nx) & (j >= 0) & (j < g.ny)
        self.points = s[inside]
        self.cells = (j * g.nx + i)[inside]
        self.occupied = np.bincount(self.cells, minlength=g.ncell) > 0
        # A set is "present in the neighbourhood" of a cell if it occupies any of the 3×3 cells.
        self.present = _dilate(self.occupied.reshape(g.ny, g.nx)).reshape(-1)
        self.tree = cKDTree(self.points) if self.points.shape[0] else None
        self.order = np.argsort(self.cells, kind="stable")
        self.starts = np.searchsorted(self.cells[self.order], np.arange(g.ncell + 1))


def _distances_to(q: NDArray[np.float64], other: _CellIndex, g: _Grid) -> tuple[NDArray[np.float64], int]:
    """3-D distances (m) of the query points ``q`` (K, 3) to the nearest point of ``other`` within
    each query's 3×3 cell neighbourhood → ``(distances, number searched exactly)``."""
    assert other.tree is not None  # callers skip empty sets
    d, idx = other.tree.query(q)
    # The neighbourhood reaches at least one cell beyond the point horizontally, so a global
    # nearest neighbour closer than min(dx, dy) is inside it; others are redone exactly over the
    # 3×3 neighbourhood.
    far = d >= min(g.dx, g.dy)
    nb_cell = other.cells[idx]
    qi = np.floor((q[:, 0] - g.x0) / g.dx).clip(0, g.nx - 1).astype(np.intp)
    qj = np.floor((q[:, 1] - g.y0) / g.dy).clip(0, g.ny - 1).astype(np.intp)
    outside = (np.abs(nb_cell % g.nx - qi) > 1) | (np.abs(nb_cell // g.nx - qj) > 1)
    redo = np.flatnonzero(far & outside)
    for r in redo:  # rare: only where sets disagree by more than a cell size
        d[r] = _nearest_in_neighbourhood(q[r], other.points, other.order, other.starts, qi[r], qj[r], g.nx, g.ny)
    return d, int(redo.size)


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
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    if v.size == 1:
        return float(v[0]), float("nan")
    half = float(student_t.ppf(0.975, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return float(v.mean()), half


def trace_kss(svgp_map: SVGPMap, posterior: bool = False) -> float:
    """Tr(K_ss) (m²), the paper's Table I column: trace of the kernel matrix over the inducing points.

    ``posterior=False`` (the paper's column): Σ_s k(z_s, z_s) = S·σ² for the stationary Matérn
    kernel. ``posterior=True``: trace of the unwhitened q(u) covariance L S_q Lᵀ, i.e. the
    summed posterior variance at the inducing points.
    """
    model = svgp_map.model
    with torch.no_grad():
        Z = model.variational_strategy.inducing_points
        if not posterior:
            return float(model.cov(Z, diag=True).sum())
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


def mean_function(predictor_or_map: MeanSource) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    """Posterior-mean callable ``(n, 2) → (n,)`` of a map or predictor.

    An ``SVGPMap`` (anything with ``compiled()``) goes through its exact compiled predictor; a
    predictor's ``predict_mean`` is used where it exists (it skips the O(S²) variance term),
    else ``predict(xy)[0]``.
    """
    # Duck-typed on purpose: callers pass fakes and wrappers as well as the library's classes.
    compiled = getattr(predictor_or_map, "compiled", None)
    p = compiled() if callable(compiled) else predictor_or_map
    predict_mean = getattr(p, "predict_mean", None)
    if callable(predict_mean):
        return lambda q: np.asarray(predict_mean(q), dtype=np.float64)
    predict = getattr(p, "predict", None)
    if callable(predict):
        return lambda q: np.asarray(predict(q)[0], dtype=np.float64)
    raise ValueError(
        f"expected a map predictor (with predict/predict_mean) or an SVGPMap (with compiled()), got {type(p).__name__}"
    )


def posterior_point_cloud_at(
    predictor_or_map: MeanSource, points: ArrayLike, chunk_size: int | None = None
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
        chunk_size: queries per call, bounding the memory of predictors that do not chunk
            (None: :data:`MATCHED_CHUNK`).
    """
    a = np.asarray(points)
    if a.dtype.kind not in "iuf":
        raise ValueError(
            f"points must be a real numeric (N, 2) or (N, 3) array of x, y[, z] in metres, got dtype {a.dtype}; "
            "convert with np.asarray(points, dtype=float)"
        )
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise ValueError(f"points must have shape (N, 2) = (x, y) or (N, 3) = (x, y, z) in metres, got {a.shape}")
    if chunk_size is None:
        chunk_size = MATCHED_CHUNK
    if int(chunk_size) < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    xy = np.ascontiguousarray(a[:, :2], dtype=np.float64)
    mean_of = mean_function(predictor_or_map)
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
    predictor_or_map: MeanSource,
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
