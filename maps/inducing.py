"""Initial inducing-point locations Z for an SVGP map (map frame, m).

Three strategies, all seeded and all returning points drawn from / summarising the training
inputs (the paper draws them at random from the data):

* ``"random"`` — S distinct training inputs drawn uniformly;
* ``"kmeans"`` — k-means centroids (``scipy.cluster.vq.kmeans2``, seeded with S random distinct
  inputs) of a random subset of the inputs;
* ``"greedy"`` — greedy conditional-variance selection (Burt, Rasmussen & van der Wilk 2020): on a
  random candidate subset, repeatedly pick the candidate with the largest prior variance
  conditioned on the points already chosen. This is a pivoted partial Cholesky of the kernel
  matrix; each of the S rounds is one vectorised O(n·S) update over all candidates.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.cluster.vq import kmeans2

__all__ = ["INDUCING_INITS", "init_inducing", "random_inducing", "kmeans_inducing", "greedy_variance_inducing", "matern_kernel"]

INDUCING_INITS = ("random", "kmeans", "greedy")


def _check_xy(xy: ArrayLike, num_inducing: int) -> NDArray[np.float64]:
    pts = np.asarray(xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"xy must have shape (N, 2), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("xy contains NaN or inf; drop non-finite points before choosing inducing points")
    if int(num_inducing) < 1:
        raise ValueError(f"num_inducing must be >= 1, got {num_inducing}")
    if int(num_inducing) > pts.shape[0]:
        raise ValueError(
            f"num_inducing={num_inducing} exceeds the {pts.shape[0]} input points; use at most that many"
        )
    return pts


def _rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def random_inducing(xy: ArrayLike, num_inducing: int, seed: int | np.random.Generator | None = 0) -> NDArray[np.float64]:
    """``(S, 2)`` distinct training inputs chosen uniformly at random (m)."""
    pts = _check_xy(xy, num_inducing)
    idx = _rng(seed).choice(pts.shape[0], size=int(num_inducing), replace=False)
    return pts[np.sort(idx)].copy()


def kmeans_inducing(
    xy: ArrayLike,
    num_inducing: int,
    seed: int | np.random.Generator | None = 0,
    max_points: int = 20000,
    iters: int = 20,
) -> NDArray[np.float64]:
    """``(S, 2)`` k-means centroids of (a random subset of at most ``max_points``) inputs (m).

    Empty clusters, which ``kmeans2`` leaves at their seed, are replaced by distinct random
    inputs so that Z never holds duplicates (duplicates make K_ZZ singular).
    """
    pts = _check_xy(xy, num_inducing)
    rng = _rng(seed)
    S = int(num_inducing)
    n = min(pts.shape[0], max(int(max_points), S))
    sub = pts[rng.choice(pts.shape[0], size=n, replace=False)] if n < pts.shape[0] else pts
    # Centre and scale so that k-means works in well-conditioned units; undo afterwards.
    c = sub.mean(0)
    s = float(sub.std(0).max()) or 1.0
    # Seeded with S distinct inputs ("matrix"): k-means++ seeding in scipy is a Python loop over
    # S and costs ~30 s for S = 1000 on 20k points, against 0.2 s for the Lloyd iterations.
    seeds = (sub[rng.choice(sub.shape[0], size=S, replace=False)] - c) / s
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # empty clusters are handled just below
        cent, label = kmeans2((sub - c) / s, seeds, iter=int(iters), minit="matrix")
    cent = cent * s + c
    counts = np.bincount(label, minlength=S)
    empty = np.flatnonzero(counts == 0)
    if empty.size:
        cent[empty] = sub[rng.choice(sub.shape[0], size=empty.size, replace=False)]
    _, uniq = np.unique(cent, axis=0, return_index=True)
    if uniq.size < S:  # coincident centroids (duplicated inputs): top up with random inputs
        dup = np.setdiff1d(np.arange(S), uniq)
        cent[dup] = sub[rng.choice(sub.shape[0], size=dup.size, replace=False)] + 1e-6 * s * rng.standard_normal((dup.size, 2))
    return cent


def matern_kernel(
    nu: float = 0.5, lengthscale: ArrayLike = 1.0, outputscale: float = 1.0
) -> Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]:
    """Numpy scaled Matérn kernel ``k(a (n,2), b (m,2)) -> (n, m)`` with per-axis ``lengthscale`` (m)."""
    ls = np.broadcast_to(np.asarray(lengthscale, dtype=np.float64), (2,)).copy()
    if np.any(ls <= 0):
        raise ValueError(f"lengthscale must be positive, got {ls}")

    def k(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        d = np.sqrt(np.maximum((((a[:, None, :] - b[None, :, :]) / ls) ** 2).sum(-1), 0.0))
        if nu == 0.5:
            r = np.exp(-d)
        elif nu == 1.5:
            t = np.sqrt(3.0) * d
            r = (1.0 + t) * np.exp(-t)
        elif nu == 2.5:
            t = np.sqrt(5.0) * d
            r = (1.0 + t + t * t / 3.0) * np.exp(-t)
        else:
            raise ValueError(f"Matérn nu must be 0.5, 1.5 or 2.5, got {nu}")
        return outputscale * r

    return k


def greedy_variance_inducing(
    xy: ArrayLike,
    num_inducing: int,
    seed: int | np.random.Generator | None = 0,
    kernel: Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]] | None = None,
    max_points: int = 5000,
    nu: float = 0.5,
) -> NDArray[np.float64]:
    """``(S, 2)`` inputs picked by greedy conditional variance (Burt et al. 2020) on a random subset.

    Args:
        xy: ``(N, 2)`` training inputs (m).
        num_inducing: S.
        seed: seed or Generator for the candidate subset and the first pick.
        kernel: ``k(a, b) -> (n, m)``; default: Matérn ``nu`` with the lengthscale that
            ``maps.svgp_model.init_hyperparameters`` starts from (1/10 of the larger extent side).
        max_points: candidate subset size (at least S); the cost is O(max_points · S²).
        nu: Matérn smoothness of the default kernel.
    """
    pts = _check_xy(xy, num_inducing)
    rng = _rng(seed)
    S = int(num_inducing)
    n = min(pts.shape[0], max(int(max_points), S))
    cand = pts[rng.choice(pts.shape[0], size=n, replace=False)] if n < pts.shape[0] else pts
    if kernel is None:
        span = float((cand.max(0) - cand.min(0)).max()) or 1.0
        kernel = matern_kernel(nu, max(span / 10.0, 1e-3), 1.0)
    # Pivoted partial Cholesky: L[:, j] is the j-th column of the Cholesky factor of K restricted
    # to the chosen pivots; d is the conditional variance of every candidate.
    d = np.diag(kernel(cand[:1], cand[:1]))[0] * np.ones(n)
    L = np.zeros((S, n))
    chosen = np.empty(S, dtype=np.int64)
    first = int(rng.integers(n))  # a stationary kernel has equal prior variances: start anywhere
    j = first
    for m in range(S):
        chosen[m] = j
        dj = d[j]
        if dj <= 1e-12 * max(d.max(), 1e-300) and m > 0:
            # Every remaining candidate is (numerically) spanned: fill up with random distinct ones.
            rest = np.setdiff1d(np.arange(n), chosen[:m])
            chosen[m:] = rng.choice(rest, size=S - m, replace=False)
            break
        kj = kernel(cand[j : j + 1], cand)[0]
        col = (kj - L[:m, j] @ L[:m]) / np.sqrt(dj)
        L[m] = col
        d = np.maximum(d - col * col, 0.0)
        d[chosen[: m + 1]] = -np.inf
        j = int(np.argmax(d))
    return cand[chosen].copy()


def init_inducing(
    xy: ArrayLike, num_inducing: int, method: str = "random", seed: int | np.random.Generator | None = 0, nu: float = 0.5
) -> NDArray[np.float64]:
    """Initial inducing points ``(S, 2)`` (m) by ``method`` in :data:`INDUCING_INITS`."""
    if method == "random":
        return random_inducing(xy, num_inducing, seed)
    if method == "kmeans":
        return kmeans_inducing(xy, num_inducing, seed)
    if method == "greedy":
        return greedy_variance_inducing(xy, num_inducing, seed, nu=nu)
    raise ValueError(f"unknown inducing init {method!r}; choose one of {', '.join(INDUCING_INITS)}")
