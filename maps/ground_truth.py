"""``GroundTruthPredictor``: the true terrain as an oracle map (bilinear true height, constant
variance), the upper bound of what a filter can do with a perfect map; optionally only over
previously surveyed discs, the prior elsewhere (a map of part of the area).

Implements ``maps.predictor.MapPredictor`` (map frame, m; z up; variance in m²).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.terrain import Terrain
from maps.predictor import QueryCounters, as_queries

__all__ = ["GroundTruthPredictor"]


class GroundTruthPredictor(QueryCounters):
    """Oracle map from a ``Terrain``: bilinear true height, constant variance.

    Args:
        terrain: ``auvgp_env.sim.terrain.Terrain`` (``height(x, y)`` NaN outside, ``extent``).
        variance: latent variance reported everywhere inside the terrain (m²).
        noise: variance added by ``include_noise=True`` (m²).
        prior_mean: answer outside the terrain (m); default the mean terrain height.
        prior_variance: variance outside the terrain (m²); default the terrain height variance.
        surveyed: ``(K, 3)`` discs ``(x, y, radius)`` (map frame, m) where the map knows the seabed;
            elsewhere it answers ``prior_mean`` / ``prior_variance`` as outside the terrain, as a
            map from a survey of those patches only would. ``None``: the whole terrain.
        prior_correlation_m: with ``surveyed``, the prior's errors outside the discs are one
            smooth field, not independent per point: :meth:`predict_covariance` correlates them as
            ``prior_variance · exp(-d / prior_correlation_m)`` (``None``: independent, diagonal).

    Outside queries (of the terrain, or of every surveyed disc) are counted in ``n_outside``;
    non-finite ones give NaN and ``n_nan``.
    """

    def __init__(
        self,
        terrain: Terrain,
        variance: float = 0.0,
        noise: float = 0.0,
        prior_mean: float | None = None,
        prior_variance: float | None = None,
        surveyed: ArrayLike | None = None,
        prior_correlation_m: float | None = None,
    ) -> None:
        if not (math.isfinite(variance) and variance >= 0) or not (math.isfinite(noise) and noise >= 0):
            raise ValueError(f"variance and noise must be finite and >= 0 m², got {variance}, {noise}")
        self.surveyed: NDArray[np.float64] | None = None
        if surveyed is not None:
            d = np.asarray(surveyed, dtype=np.float64)
            if d.ndim != 2 or d.shape[1] != 3 or d.shape[0] == 0 or not np.isfinite(d).all() or (d[:, 2] <= 0).any():
                raise ValueError("surveyed must be a non-empty (K, 3) array of discs (x, y, radius > 0) in metres, "
                                 f"got shape {d.shape}")
            self.surveyed = d
        if prior_correlation_m is not None and not (math.isfinite(prior_correlation_m) and prior_correlation_m > 0):
            raise ValueError(f"prior_correlation_m must be a positive length (m) or None, got {prior_correlation_m}")
        self.prior_correlation_m = None if prior_correlation_m is None else float(prior_correlation_m)
        self.terrain = terrain
        x0, x1, y0, y1 = (float(v) for v in terrain.extent)
        self.extent: tuple[float, float, float, float] = (x0, x1, y0, y1)
        self.variance = float(variance)
        self.noise = float(noise)
        z = np.asarray(terrain.z, dtype=np.float64)
        self.prior_mean = float(z.mean()) if prior_mean is None else float(prior_mean)
        self.prior_variance = float(z.var()) if prior_variance is None else float(prior_variance)
        self.reset_counters()

    def _lookup(self, xy: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_],
                                              NDArray[np.bool_], NDArray[np.bool_], tuple[int, ...]]:
        """``(mean, variance, finite, on the terrain, known, shape)`` of the flattened queries ``xy``
        ``(..., 2)`` (map frame, m): the truth where known (on the terrain and, with discs, in a
        surveyed one), the prior elsewhere, NaN for a non-finite query. Counters are the caller's."""
        q, shape, ok = as_queries(xy)
        h = np.full(q.shape[0], np.nan)
        if ok.any():
            h[ok] = self.terrain.height(q[ok, 0], q[ok, 1])
        on_terrain = ok & np.isfinite(h)
        known = on_terrain & self.in_surveyed(q) if self.surveyed is not None else on_terrain
        mean = np.where(known, h, self.prior_mean)
        var = np.where(known, self.variance, self.prior_variance)
        mean[~ok] = np.nan
        var[~ok] = np.nan
        return mean, var, ok, on_terrain, known, shape

    def predict(self, xy: ArrayLike, include_noise: bool = False) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """True height z (m) and the constant variance (m²) at ``xy`` ``(..., 2)`` (map frame, m)."""
        mean, var, ok, _, known, shape = self._lookup(xy)
        n = ok.size
        if include_noise:
            var = var + self.noise
        self.n_queries += n
        self.n_nan += int(n - np.count_nonzero(ok))
        self.n_outside += int(np.count_nonzero(ok & ~known))
        return mean.reshape(shape), var.reshape(shape)

    @staticmethod
    def correlation_length_m(terrain: Terrain) -> float:
        """The lag (m) at which the terrain's height autocorrelation, averaged over the x and y grid
        axes, first falls below 1/e (linear between lags; at most half the shorter side)."""
        z = np.asarray(terrain.z, dtype=np.float64)
        z = z - z.mean()
        v = float((z * z).mean())
        dx = float(terrain.x[1] - terrain.x[0])
        n_max = max(1, min(z.shape) // 2)
        if v <= 0:
            return dx
        prev_l, prev_a = 0.0, 1.0
        for L in range(1, n_max + 1):
            a = 0.5 * (float((z[:, :-L] * z[:, L:]).mean()) + float((z[:-L] * z[L:]).mean())) / v
            if a < math.exp(-1.0):
                t = (prev_a - math.exp(-1.0)) / (prev_a - a)
                return dx * (prev_l + t * (L - prev_l))
            prev_l, prev_a = float(L), a
        return dx * n_max

    def in_surveyed(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """Whether each point of ``xy`` ``(..., 2)`` (map frame, m) lies in a surveyed disc (all True
        without discs)."""
        q = np.asarray(xy, dtype=np.float64)
        if self.surveyed is None:
            return np.ones(q.shape[:-1], dtype=bool)
        d = self.surveyed
        dx = q[..., None, 0] - d[:, 0]
        dy = q[..., None, 1] - d[:, 1]
        return np.asarray((dx * dx + dy * dy <= d[:, 2] ** 2).any(axis=-1))

    def predict_covariance(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Covariance ``(..., n, n)`` (m²) between the points of ``xy`` ``(..., n, 2)``: ``diag`` of the
        variance (the oracle's errors are independent; ``prior_variance`` outside the terrain), except
        that with ``surveyed`` and ``prior_correlation_m`` two points on the terrain outside every disc
        covary as ``prior_variance · exp(-d / prior_correlation_m)``. Not counted as depth queries."""
        a = np.asarray(xy, dtype=np.float64)
        if a.ndim < 2 or a.shape[-1] != 2:
            raise ValueError(f"predict_covariance needs points of shape (..., n, 2) = (x, y) in metres, got {a.shape}")
        _, var, _, on_terrain, known, _ = self._lookup(a)
        lead = a.shape[:-1]
        var = var.reshape(lead)
        n = a.shape[-2]
        cov = var[..., :, None] * np.eye(n)
        if self.surveyed is not None and self.prior_correlation_m is not None:
            # Where the map is its prior, the errors are the seabed's own deviation from the prior
            # mean: one smooth field, so two nearby beams share most of it.
            prior = (on_terrain & ~known).reshape(lead)
            d = np.sqrt(((a[..., :, None, :] - a[..., None, :, :]) ** 2).sum(-1))
            both = prior[..., :, None] & prior[..., None, :]
            with np.errstate(invalid="ignore"):
                k = self.prior_variance * np.exp(-d / self.prior_correlation_m)
            cov = np.where(both, k, cov)
        return cov
