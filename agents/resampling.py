"""Resampling schemes for the particle filter (Algorithm 1, lines 8-11), vectorised.

Each resampler maps normalised weights ``(N,)`` and a ``numpy.random.Generator`` to ``(N,)``
ancestor indices whose expected copy counts are ``N * w`` (unbiased). Residual resampling
(Liu & Chen 1998) is the paper's choice and the default. Cumulative sums are renormalised and
their last element pinned to exactly 1.0, so round-off can never produce an index ``N``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Resampler",
    "RESAMPLERS",
    "resample_rows",
    "resampler_names",
    "get_resampler",
    "effective_sample_size",
    "multinomial_resample",
    "systematic_resample",
    "stratified_resample",
    "residual_resample",
]

Resampler = Callable[[NDArray[np.float64], np.random.Generator], NDArray[np.intp]]


def _check_weights(weights: ArrayLike) -> NDArray[np.float64]:
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 1 or w.size == 0:
        raise ValueError(f"weights must be a non-empty 1-D array, got shape {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("weights must be finite and >= 0 (normalise log-weights with log-sum-exp first)")
    s = w.sum()
    if not s > 0:
        raise ValueError("weights sum to 0; at least one particle needs positive weight")
    return w / s


def _cumsum(w: NDArray[np.float64]) -> NDArray[np.float64]:
    c = np.cumsum(w)
    c /= c[-1]
    c[-1] = 1.0  # searchsorted of any u < 1 then always lands inside [0, N-1]
    return c


def effective_sample_size(weights: ArrayLike) -> float:
    """Kish's ESS ``1 / sum(w**2)`` of (possibly unnormalised) weights, in ``[1, N]``."""
    w = _check_weights(weights)
    return float(1.0 / np.dot(w, w))


_BELOW_ONE = float(np.nextafter(1.0, 0.0))


def _search(c: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.intp]:
    # (k + u) / N can round up to exactly 1.0; clamping u below the pinned c[-1] = 1.0 keeps every
    # index in range, and side="right" (first c > u) never lands on a zero-weight particle.
    u = np.minimum(u, _BELOW_ONE)
    return np.searchsorted(c, u, side="right").astype(np.intp)


def multinomial_resample(weights: ArrayLike, rng: np.random.Generator) -> NDArray[np.intp]:
    """N iid draws from the categorical distribution ``w`` (sorted ancestor indices)."""
    w = _check_weights(weights)
    u = np.sort(rng.random(w.size))
    return _search(_cumsum(w), u)


def stratified_resample(weights: ArrayLike, rng: np.random.Generator) -> NDArray[np.intp]:
    """One uniform draw in each of the N strata ``[k/N, (k+1)/N)``."""
    w = _check_weights(weights)
    n = w.size
    u = (np.arange(n) + rng.random(n)) / n
    return _search(_cumsum(w), u)


def systematic_resample(weights: ArrayLike, rng: np.random.Generator) -> NDArray[np.intp]:
    """One uniform offset shared by N evenly spaced points; copy counts are floor or ceil of N*w."""
    w = _check_weights(weights)
    n = w.size
    u = (np.arange(n) + rng.random()) / n
    return _search(_cumsum(w), u)


def residual_resample(weights: ArrayLike, rng: np.random.Generator) -> NDArray[np.intp]:
    """``floor(N*w)`` deterministic copies, the remaining R drawn multinomially from the residuals."""
    w = _check_weights(weights)
    n = w.size
    nw = n * w
    counts = np.floor(nw).astype(np.intp)
    det = np.repeat(np.arange(n, dtype=np.intp), counts)
    r = n - det.size
    if r == 0:
        return det
    res = nw - counts
    u = np.sort(rng.random(r))
    extra = _search(_cumsum(res), u)
    return np.sort(np.concatenate([det, extra])).astype(np.intp)


RESAMPLERS: dict[str, Resampler] = {
    "residual": residual_resample,
    "systematic": systematic_resample,
    "stratified": stratified_resample,
    "multinomial": multinomial_resample,
}


def resampler_names() -> tuple[str, ...]:
    """Names accepted by :func:`get_resampler` (and the ``--resampler`` CLI options), the paper's first."""
    return tuple(RESAMPLERS)


def get_resampler(name_or_fn: str | Resampler) -> Resampler:
    """A resampler by name (one of :func:`resampler_names`) or a callable ``f(weights, rng) -> indices``."""
    if callable(name_or_fn):
        return name_or_fn
    try:
        return RESAMPLERS[str(name_or_fn)]
    except KeyError:
        raise ValueError(f"unknown resampler {name_or_fn!r}; choose one of {list(resampler_names())}") from None


# ---------------------------------------------------------------------------- row-wise (batched filters)
def _row_cumsum(w: NDArray[np.float64]) -> NDArray[np.float64]:
    """``_cumsum`` of every row of ``(R, N)`` normalised weights (same arithmetic, row by row)."""
    c = np.cumsum(w, axis=1)
    c /= c[:, -1:]
    c[:, -1] = 1.0
    return c


def _row_search(c: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.intp]:
    """``_search`` per row: for ``c`` ``(R, N)`` and ``u`` ``(R, M)``, the count of ``c <= u`` (exactly
    ``searchsorted(side="right")``, which numpy has only for 1-D arrays)."""
    u = np.minimum(u, _BELOW_ONE)
    return np.count_nonzero(c[:, None, :] <= u[:, :, None], axis=2).astype(np.intp)


def _rows_from_counts(counts: NDArray[np.intp]) -> NDArray[np.intp]:
    """Sorted ancestor indices ``(R, N)`` from per-row copy counts ``(R, N)`` that each add up to N."""
    R, N = counts.shape
    flat = np.repeat(np.tile(np.arange(N, dtype=np.intp), R), counts.reshape(-1))
    return flat.reshape(R, N)


def resample_rows(resampler: Resampler, weights: ArrayLike, rngs: list[np.random.Generator]) -> NDArray[np.intp]:
    """Ancestor indices ``(R, N)`` for ``R`` independent particle sets at once.

    Row ``k`` is exactly ``resampler(weights[k], rngs[k])`` for the four named schemes (the same
    draws from ``rngs[k]``, in the same order, and the same indices), computed for all rows in one
    pass; each row draws only from its own generator, so the rows stay independent filters. A
    user's own callable is applied row by row.
    """
    W = np.asarray(weights, dtype=np.float64)
    if W.ndim != 2 or W.shape[0] != len(rngs):
        raise ValueError(f"weights must be (R, N) with one generator per row, got {W.shape} and {len(rngs)} generators")
    R, N = W.shape
    if R == 0:
        return np.empty((0, N), dtype=np.intp)
    if resampler not in RESAMPLERS.values():
        return np.stack([np.asarray(resampler(W[k], rngs[k]), dtype=np.intp) for k in range(R)])
    if not np.all(np.isfinite(W)) or np.any(W < 0):
        raise ValueError("weights must be finite and >= 0 (normalise log-weights with log-sum-exp first)")
    s = W.sum(axis=1)
    if not np.all(s > 0):
        raise ValueError("weights sum to 0 in some row; at least one particle per row needs positive weight")
    W = W / s[:, None]
    ar = np.arange(N)
    if resampler is systematic_resample:
        u = (ar[None, :] + np.array([g.random() for g in rngs])[:, None]) / N
        return _row_search(_row_cumsum(W), u)
    if resampler is stratified_resample:
        u = (ar[None, :] + np.stack([g.random(N) for g in rngs])) / N
        return _row_search(_row_cumsum(W), u)
    if resampler is multinomial_resample:
        u = np.sort(np.stack([g.random(N) for g in rngs]), axis=1)
        return _row_search(_row_cumsum(W), u)
    # residual: floor(N w) copies, the rest multinomially from the residuals (a different count per row)
    nw = N * W
    counts = np.floor(nw).astype(np.intp)
    r = N - counts.sum(axis=1)
    res = nw - counts
    need = r > 0
    if need.any():
        rows = np.flatnonzero(need)
        m = int(r.max())
        u = np.zeros((rows.size, m))
        for i, k in enumerate(rows):
            u[i, : r[k]] = np.sort(rngs[k].random(int(r[k])))
        c = _row_cumsum(res[rows])
        pad = np.arange(m)[None, :] >= r[rows][:, None]
        extra = np.where(pad, N, _row_search(c, u))  # (rows, m); the padding goes to the dropped column N
        add = np.zeros((rows.size, N + 1), dtype=np.intp)
        np.add.at(add, (np.repeat(np.arange(rows.size), m), extra.reshape(-1)), 1)
        counts[rows] += add[:, :N]
    return _rows_from_counts(counts)
