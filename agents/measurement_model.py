"""Update step of the SVGP particle filter (Algorithm 1, lines 4-5): the GP ping likelihood.

The measured multibeam ping (sensor frame) is georeferenced into every particle's pose
(:func:`auvgp_env.sim.geometry.georeference`, batched over particles), the map is queried once
for all particle-beam xy points, and each particle's log-likelihood is::

    log w_j = sum_b log N(z_jb ; mu(xy_jb), var(xy_jb) + Q_z * inflation)

over the valid (optionally subsampled) beams: both the map's posterior mean and its variance
enter, as in the paper. A beam whose map prediction is not finite (off the map) gives that
particle ``offmap_beam_loglik`` (``-inf`` by default: the particle cannot explain the ping).

Option beyond the paper, ``depth_bias_std = τ > 0``: the ping's residuals share an unknown
depth offset c ~ N(0, τ²) (a map that is right in shape but biased in depth, as the SVGP maps
are over unseen areas), integrated out in closed form: the beams are jointly Gaussian with
covariance diag(s²) + τ² 11ᵀ, whose inverse and determinant follow from Sherman–Morrison in
O(n) per particle. τ → 0 recovers the paper's likelihood; large τ keeps only the profile shape.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.geometry import rotation_matrix
from maps.predictor import MapPredictor

__all__ = ["MeasurementModel", "GPMeasurementModel", "PingLikelihood", "select_beams"]

_LOG_2PI = float(np.log(2.0 * np.pi))


def select_beams(valid: ArrayLike, n: int | None) -> NDArray[np.intp]:
    """Indices of at most ``n`` valid beams spread evenly across the swath (beam order).

    ``valid`` is the ``(B,)`` mask of a ping; ``n=None`` keeps every valid beam. The choice is
    deterministic, so the update cost per ping is fixed at ``min(n, n_valid)`` beams.
    """
    idx = np.flatnonzero(np.asarray(valid, dtype=bool))
    if n is None or idx.size <= n:
        return idx
    pick = np.round(np.linspace(0.0, idx.size - 1, int(n))).astype(np.intp)
    return idx[pick]


@dataclass
class PingLikelihood:
    """Per-particle result of one ping's likelihood evaluation.

    Attributes:
        loglik: ``(J,)`` log-likelihood of the ping for each particle (may be ``-inf``).
        residual: ``(J, n)`` measured beam z minus map mean z (m); NaN where off the map.
        map_var: ``(J, n)`` map posterior variance at the beams (m²).
        total_var: ``(J, n)`` map variance + (inflated) measurement noise variance (m²).
        beam_index: ``(n,)`` indices of the beams used in the ping.
        all_finite: every particle-beam term was finite (no off-map or NaN prediction).
        norm_sq: ``(J,)`` mean over the finite beams of residual² / total variance (inf if none).
    """

    loglik: NDArray[np.float64]
    residual: NDArray[np.float64]
    map_var: NDArray[np.float64]
    total_var: NDArray[np.float64]
    beam_index: NDArray[np.intp]
    all_finite: bool = True
    norm_sq: NDArray[np.float64] | None = None

    @property
    def n_beams(self) -> int:
        """Number of beams that entered the likelihood."""
        return int(self.beam_index.size)


@runtime_checkable
class MeasurementModel(Protocol):
    """The update step :class:`agents.particle_filter.ParticleFilter` needs (swap in your own).

    ``log_likelihood`` scores one ping for ``(J, 6)`` map-frame particle poses: ``beams``
    ``(B, 3)`` in the sensor frame (m, NaN allowed), ``valid`` ``(B,)`` mask (None: every finite
    beam), ``noise_inflation`` multiplies the measurement-noise variance (the filter's knob).
    Returns a :class:`PingLikelihood` (``loglik`` ``(J,)`` may hold ``-inf``; ``norm_sq`` may be
    None, the filter then derives it from ``residual`` and ``total_var``).
    """

    def log_likelihood(
        self,
        particles: ArrayLike,
        beams: ArrayLike,
        valid: ArrayLike | None = None,
        noise_inflation: float = 1.0,
    ) -> PingLikelihood: ...


class GPMeasurementModel:
    """Gaussian beam-depth likelihood against a probabilistic map (``MapPredictor``).

    Args:
        predictor: the map; ``predict(xy (..., 2)) -> (mean z, var)`` in the map frame.
        measurement_noise_std: ``sqrt(Q_z)``, std of the measured beam z (m).
        mount_xyz: sensor origin in the body frame (m).
        mount_rpy: sensor orientation relative to the body (rad).
        beams_per_ping: fixed number of beams used per ping (evenly across the swath), or None for all.
        include_map_noise: query the map with ``include_noise=True`` (adds its likelihood noise).
        offmap_beam_loglik: log-density given to a beam the map cannot predict (``-inf``: the
            particle is ruled out; a finite floor makes the filter tolerate partial map coverage).
        depth_bias_std: std τ (m) of a per-ping depth offset shared by all beams and integrated
            out (0, the default: the paper's independent-beam likelihood).
    """

    def __init__(
        self,
        predictor: MapPredictor,
        measurement_noise_std: float = 0.5,
        mount_xyz: ArrayLike = (0.0, 0.0, 0.0),
        mount_rpy: ArrayLike = (0.0, 0.0, 0.0),
        beams_per_ping: int | None = 32,
        include_map_noise: bool = False,
        offmap_beam_loglik: float = -np.inf,
        depth_bias_std: float = 0.0,
    ) -> None:
        if not callable(getattr(predictor, "predict", None)):
            raise ValueError("predictor must have a predict(xy) -> (mean, var) method (maps.predictor.MapPredictor)")
        self.predictor = predictor
        s = float(measurement_noise_std)
        if not np.isfinite(s) or s <= 0:
            raise ValueError(f"measurement_noise_std must be a finite std > 0 (m), got {measurement_noise_std}")
        self.measurement_noise_std = s
        self.mount_xyz = np.asarray(mount_xyz, dtype=np.float64).reshape(3)
        self.mount_rpy = np.asarray(mount_rpy, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(self.mount_xyz)) and np.all(np.isfinite(self.mount_rpy))):
            raise ValueError("mount_xyz and mount_rpy must be finite (m, rad)")
        self._R_mount_T = rotation_matrix(*self.mount_rpy).T
        if beams_per_ping is not None and int(beams_per_ping) < 1:
            raise ValueError(f"beams_per_ping must be >= 1 or None (all beams), got {beams_per_ping}")
        self.beams_per_ping = None if beams_per_ping is None else int(beams_per_ping)
        self.include_map_noise = bool(include_map_noise)
        f = float(offmap_beam_loglik)
        if np.isnan(f) or f == np.inf:
            raise ValueError(f"offmap_beam_loglik must be a finite value or -inf, got {offmap_beam_loglik}")
        self.offmap_beam_loglik = f
        t = float(depth_bias_std)
        if not np.isfinite(t) or t < 0:
            raise ValueError(f"depth_bias_std must be a finite std >= 0 (m; 0 = off), got {depth_bias_std}")
        self.depth_bias_std = t

    def log_likelihood(
        self,
        particles: ArrayLike,
        beams: ArrayLike,
        valid: ArrayLike | None = None,
        noise_inflation: float = 1.0,
    ) -> PingLikelihood:
        """Log-likelihood of one ping for ``(J, 6)`` particle poses (map frame).

        Args:
            particles: ``(J, 6)`` poses.
            beams: ``(B, 3)`` beam end points in the sensor frame (m); invalid ones may be NaN.
            valid: ``(B,)`` mask (bool or 0/1); None means every finite beam.
            noise_inflation: multiplies ``Q_z`` (the filter's measurement-noise knob).
        """
        p = np.asarray(particles, dtype=np.float64)
        b = np.asarray(beams, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 6:
            raise ValueError(f"particles must have shape (J, 6), got {p.shape}")
        if b.ndim != 2 or b.shape[1] != 3:
            raise ValueError(f"beams must have shape (B, 3) in the sensor frame, got {b.shape}")
        finite = np.all(np.isfinite(b), axis=1)
        if valid is None:
            ok = finite
        else:
            v = np.asarray(valid).reshape(-1)
            if v.shape != (b.shape[0],):
                raise ValueError(f"valid must have shape ({b.shape[0]},) matching beams, got {v.shape}")
            ok = (v > 0.5) & finite if v.dtype != bool else v & finite
        idx = select_beams(ok, self.beams_per_ping)
        J, n = p.shape[0], idx.size
        if n == 0:
            e = np.empty((J, 0))
            return PingLikelihood(np.zeros(J), e, e, e, idx, True, np.zeros(J))
        pts = self._georeference(p, b[idx])  # (J, n, 3)
        mu, var = self.predictor.predict(pts[..., :2], include_noise=self.include_map_noise)
        mu = np.asarray(mu, dtype=np.float64)
        var = np.maximum(np.asarray(var, dtype=np.float64), 0.0)  # round-off can give -1e-12
        r = pts[..., 2] - mu
        s2 = var + (self.measurement_noise_std ** 2) * float(noise_inflation)
        with np.errstate(invalid="ignore", divide="ignore"):
            q = r * r / s2
            qs = q.sum(axis=1)
            ll = -0.5 * (qs + np.log(s2).sum(axis=1) + n * _LOG_2PI)
        if np.isfinite(ll).all():  # the common case: no masking needed
            if self.depth_bias_std > 0:
                ll = ll + self._bias_correction(r, s2)
            return PingLikelihood(ll, r, var, s2, idx, True, qs / n)
        # Some particle-beam terms are not finite (off the map, NaN prediction): per-beam fallback.
        with np.errstate(invalid="ignore", divide="ignore"):
            lb = -0.5 * (q + np.log(s2) + _LOG_2PI)
        bad = ~np.isfinite(lb)
        good = np.count_nonzero(~bad, axis=1)
        lb = np.where(bad, self.offmap_beam_loglik, lb)
        nsq = np.where(good > 0, np.where(bad, 0.0, q).sum(axis=1) / np.maximum(good, 1), np.inf)
        total = lb.sum(axis=1)
        if self.depth_bias_std > 0:
            # The shared offset couples only the beams the map can predict.
            corr = self._bias_correction(np.where(bad, 0.0, r), np.where(bad, np.inf, s2))
            total = np.where(good > 0, total + corr, total)
        return PingLikelihood(total, r, var, s2, idx, False, nsq)

    def _bias_correction(self, r: NDArray[np.float64], s2: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(J,)`` log N(r; 0, diag(s2) + τ² 11ᵀ) − Σ_b log N(r_b; 0, s2_b) (Sherman–Morrison).

        With a = Σ 1/s2 and g = Σ r/s2 (beams with s2 = inf drop out): the quadratic form loses
        τ² g² / (1 + τ² a) and the log-determinant gains log(1 + τ² a).
        """
        t2 = self.depth_bias_std ** 2
        with np.errstate(divide="ignore", invalid="ignore"):
            w = 1.0 / s2
            a = w.sum(axis=1)
            g = (r * w).sum(axis=1)
        den = 1.0 + t2 * a
        return 0.5 * t2 * g * g / den - 0.5 * np.log(den)

    def _georeference(self, particles: NDArray[np.float64], beams: NDArray[np.float64]) -> NDArray[np.float64]:
        """Beams ``(n, 3)`` (sensor frame) into every particle's map frame: ``(J, n, 3)``.

        Exactly ``auvgp_env.sim.geometry.georeference(particles, beams[None], mount_xyz, mount_rpy)``
        (tested to rounding), written as one batched ``matmul``: the broadcasting ``einsum``
        there costs ~5x more at 100 particles x 32 beams, which is the filter's hot path.
        """
        body = beams @ self._R_mount_T + self.mount_xyz  # (n, 3)
        R = rotation_matrix(particles[:, 3], particles[:, 4], particles[:, 5])  # (J, 3, 3)
        return np.matmul(body, R.transpose(0, 2, 1)) + particles[:, None, :3]
