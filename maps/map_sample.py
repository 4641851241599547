"""Posterior samples of an SVGP map: seabeds that the map's own uncertainty says are possible.

One sample is one function, consistent at every query, drawn by pathwise conditioning
(Matheron's rule, as in Wilson et al. 2020, "Efficiently sampling functions from Gaussian process
posteriors")::

    f_s(x) = μ(x) + g(x) + k(x, Z) K_ZZ⁻¹ (u − μ_u − g(Z)),   u ~ q(u) = N(μ_u, S)

with ``g`` a sample of the zero-mean prior GP (the map's Matérn kernel) drawn with ``n_features``
random Fourier features, and ``u`` the inducing values drawn from the map's variational posterior
(whitened: ``u = L v``, ``v ~ N(m_w, S_w)``, ``L = chol(K_ZZ)``). Its variance is the SVGP's full
predictive variance, the part the inducing points cannot represent (``k(x, x) − Q(x, x)``,
which dominates for rough kernels) included; the random features make the prior draw
approximate, and the test of this module measures the sample variance against the posterior
variance. Map frame, metres.

Used by the map-sample consistency test (``auvgp_env.experiments.consistency``): fly the filter
over a sample with the map as its map, where the map's error is, by construction, an error that
its posterior describes.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from auvgp_env.uncertainty.cholesky import robust_cholesky
from maps.compiled import CompiledPredictor, _matern
from maps.predictor import as_queries
from maps.svgp_model import SVGPParameters

__all__ = ["MapSample", "sample_map"]


class MapSample:
    """One posterior sample of an SVGP map (see the module docstring).

    Attributes:
        extent: the map's ``(xmin, xmax, ymin, ymax)`` (m).
        seed: the seed of the draw.
        n_features: random Fourier features of the prior draw.
    """

    def __init__(self, compiled: CompiledPredictor, omega: NDArray[np.float64], phase: NDArray[np.float64],
                 weight: NDArray[np.float64], seed: int) -> None:
        self._c = compiled
        self._omega = omega  # (F, 2) frequencies in scaled coordinates
        self._phase = phase  # (F,)
        self._amp = math.sqrt(2.0 * compiled.outputscale / omega.shape[0])
        self._w = weight  # σ² L⁻ᵀ (chol(S_w) ε − L⁻¹ g(Z)), inducing order of the compiled predictor
        self.extent = compiled.extent
        self.seed = int(seed)
        self.n_features = int(omega.shape[0])

    def height(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Seabed z (m) of this sample at ``xy`` ``(..., 2)`` (map frame, m); NaN for non-finite queries."""
        q, shape, ok = as_queries(xy)
        out = np.full(q.shape[0], np.nan)
        if ok.any():
            out[ok] = self._c.predict_mean(q[ok]) + self.deviation(q[ok])
        return out.reshape(shape)

    def _prior(self, qs: NDArray[np.float64]) -> NDArray[np.float64]:
        """The prior draw ``g`` at scaled points ``qs`` ``(n, 2)``."""
        return self._amp * np.cos(qs @ self._omega.T + self._phase).sum(axis=1)

    def deviation(self, xy: ArrayLike) -> NDArray[np.float64]:
        """``f_s − μ`` (m) at ``xy`` ``(n, 2)`` (map frame), in blocks (memory n × max(S, F))."""
        q = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        c = self._c
        out = np.empty(q.shape[0])
        for s in range(0, q.shape[0], 2048):
            qs = (q[s:s + 2048] - c.origin) / c.lengthscale
            d = np.sqrt(((qs[:, None, :] - c.Zs[None, :, :]) ** 2).sum(axis=-1))
            out[s:s + 2048] = self._prior(qs) + _matern(d, c.nu) @ self._w
        return out

    def grid(self, resolution_m: float = 2.0) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(z (ny, nx), x (nx,), y (ny,))``: the sample on a regular grid over the extent (m)."""
        r = float(resolution_m)
        if not (math.isfinite(r) and r > 0):
            raise ValueError(f"resolution_m must be a positive number of metres, got {resolution_m}")
        x0, x1, y0, y1 = self.extent
        x = np.asarray(x0 + r * np.arange(int(math.floor((x1 - x0) / r + 1e-9)) + 1), dtype=np.float64)
        y = np.asarray(y0 + r * np.arange(int(math.floor((y1 - y0) / r + 1e-9)) + 1), dtype=np.float64)
        gx, gy = np.meshgrid(x, y)
        z = self.height(np.stack([gx, gy], axis=-1))
        return z, x, y

    def rms_from_mean(self, n: int = 4000) -> float:
        """RMS (m) of the sample's deviation from the map mean at ``n`` points spread over the extent."""
        x0, x1, y0, y1 = self.extent
        rng = np.random.default_rng(12345)
        q = np.stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)], axis=1)
        return float(np.sqrt(np.mean(self.deviation(q) ** 2)))


def sample_map(svgp_map: SVGPParameters, seed: int = 0, compiled: CompiledPredictor | None = None,
               n_features: int = 1024) -> MapSample:
    """One posterior sample of ``svgp_map`` (an ``SVGPMap``), deterministic under ``seed``.

    ``compiled``: the map's float64 ``CompiledPredictor`` if already built (its caches are reused).
    ``n_features``: random Fourier features of the prior draw (more: closer to the exact prior).
    """
    if int(n_features) < 1:
        raise ValueError(f"n_features must be >= 1, got {n_features}")
    c = compiled if compiled is not None else CompiledPredictor(svgp_map, dtype=np.float64)
    strategy: Any = svgp_map.model.variational_strategy
    with torch.no_grad():
        Sq = strategy._variational_distribution().covariance_matrix.detach().double().numpy()
    S = Sq.shape[0]
    # Round-off can leave the variational covariance slightly indefinite: repaired (or refused) there.
    R = robust_cholesky(Sq, "the map's variational covariance (retrain the map)")[0]
    rng = np.random.default_rng(int(seed))
    F = int(n_features)
    # The Matérn-ν spectral density in scaled coordinates is a bivariate Student-t with 2ν dof.
    dof = 2.0 * c.nu
    omega = rng.standard_normal((F, 2)) * np.sqrt(dof / rng.chisquare(dof, size=F))[:, None]
    phase = rng.uniform(0.0, 2.0 * np.pi, F)
    eps = rng.standard_normal(S)
    sample = MapSample(c, omega, phase, np.zeros(S), int(seed))
    gz = sample._prior(c.Zs)  # the prior draw at the inducing points
    sample._w = c.outputscale * np.linalg.solve(c.L.T, R @ eps - np.linalg.solve(c.L, gz))
    return sample
