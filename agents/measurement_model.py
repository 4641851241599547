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

Robust beam likelihoods (``beam_likelihood``, beyond the paper; ``"gaussian"`` is the paper's and
the default), for pings with gross outliers (multipath, fish, a bad bottom detection). With
residual r and total variance s² = var + Q_z · inflation, per beam:

* ``"student_t"``: Student-t with ``student_t_nu`` = ν degrees of freedom and scale s,
  ``lgamma((ν+1)/2) − lgamma(ν/2) − ½ log(ν π s²) − (ν+1)/2 · log(1 + r² / (ν s²))``
  (``scipy.stats.t.logpdf(r, ν, scale=s)``);
* ``"outlier_mixture"``: ``log((1 − ε) N(r; 0, s²) + ε / R)``, a Gaussian plus a uniform outlier
  component of weight ``outlier_weight`` = ε over a depth range of ``outlier_depth_range_m`` = R.

With a robust likelihood the filter's gate statistic ``norm_sq`` is robust too: the median over the
beams of residual² / s², divided by the median of χ²₁ (≈ 1 when consistent), so a few outlier
beams do not fail an update that the likelihood itself tolerates, while a ping whose beams are
mostly wrong still fails the gate.

The depth-bias marginal (``depth_bias_std > 0``) is exact only for Gaussian beams, so it is
supported with ``"gaussian"`` alone; other combinations are a ValueError.

Off the map: ``PingLikelihood.offmap_fraction`` is, per particle, the fraction of its beam points
outside the predictor's ``extent`` (or answered with a non-finite prediction): there the map can
only answer with its prior, and the filter counts such an update as failed (``offmap_threshold``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.geometry import rotation_matrix
from maps.predictor import MapPredictor

__all__ = ["BEAM_LIKELIHOODS", "MeasurementModel", "GPMeasurementModel", "PingLikelihood", "select_beams"]

_LOG_2PI = float(np.log(2.0 * np.pi))
BEAM_LIKELIHOODS = ("gaussian", "student_t", "outlier_mixture")  # "gaussian": the paper's
_CHI2_1_MEDIAN = 0.454936423119572  # median of a chi-square with 1 dof: scales the robust gate statistic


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
        offmap_fraction: ``(J,)`` fraction of each particle's beam points outside the map extent
            or without a finite prediction (None: the model does not know).
    """

    loglik: NDArray[np.float64]
    residual: NDArray[np.float64]
    map_var: NDArray[np.float64]
    total_var: NDArray[np.float64]
    beam_index: NDArray[np.intp]
    all_finite: bool = True
    norm_sq: NDArray[np.float64] | None = None
    offmap_fraction: NDArray[np.float64] | None = None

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

    Optional hooks the filter calls when a model has them: ``set_reference_pose(pose (6,))``
    with the filter's estimate before every update (a model that linearises there, e.g.
    :class:`agents.correlated_measurement_model.CorrelatedGPMeasurementModel`), and
    ``reset_track()`` on every filter reset (a model with along-track state).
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
            out (0, the default: the paper's independent-beam likelihood); Gaussian beams only.
        beam_likelihood: one of ``BEAM_LIKELIHOODS``: ``"gaussian"`` (the paper's),
            ``"student_t"`` or ``"outlier_mixture"`` (module docstring).
        student_t_nu: degrees of freedom ν of ``"student_t"`` (> 0; 4 by default).
        outlier_weight: weight ε in (0, 1) of the uniform outlier component of ``"outlier_mixture"``.
        outlier_depth_range_m: depth range R (m) the outlier component is uniform over (> 0).

    ``extent`` is the predictor's ``(xmin, xmax, ymin, ymax)`` (m) when it has a valid one, else None.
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
        beam_likelihood: str = "gaussian",
        student_t_nu: float = 4.0,
        outlier_weight: float = 0.05,
        outlier_depth_range_m: float = 100.0,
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
        self._set_beam_likelihood(beam_likelihood, student_t_nu, outlier_weight, outlier_depth_range_m)
        self.extent = _valid_extent(getattr(predictor, "extent", None))

    def _set_beam_likelihood(self, kind: str, nu: float, eps: float, depth_range: float) -> None:
        if kind not in BEAM_LIKELIHOODS:
            raise ValueError(f"beam_likelihood must be one of {list(BEAM_LIKELIHOODS)} (--beam-likelihood), got {kind!r}")
        if kind != "gaussian" and self.depth_bias_std > 0:
            raise ValueError(f"depth_bias_std > 0 (got {self.depth_bias_std} m) is supported only with "
                             f"beam_likelihood='gaussian', got {kind!r}; set one of them to its default")
        nu, eps, depth_range = float(nu), float(eps), float(depth_range)
        if not (math.isfinite(nu) and nu > 0):
            raise ValueError(f"student_t_nu must be a finite number of degrees of freedom > 0, got {nu}")
        if not 0.0 < eps < 1.0:
            raise ValueError(f"outlier_weight must be a fraction in (0, 1), got {eps}")
        if not (math.isfinite(depth_range) and depth_range > 0):
            raise ValueError(f"outlier_depth_range_m must be a finite depth range > 0 (m), got {depth_range}")
        self.beam_likelihood = kind
        self.student_t_nu, self.outlier_weight, self.outlier_depth_range_m = nu, eps, depth_range
        # Per-beam constants of the robust densities (nats).
        self._t_const = math.lgamma((nu + 1) / 2) - math.lgamma(nu / 2) - 0.5 * math.log(nu * math.pi)
        self._mix_log_in = math.log1p(-eps)
        self._mix_log_out = math.log(eps) - math.log(depth_range)

    def beam_log_density(self, r: ArrayLike, s2: ArrayLike) -> NDArray[np.float64]:
        """Per-beam log-density (nats) of residuals ``r`` (m) with total variances ``s2`` (m²)."""
        r = np.asarray(r, dtype=np.float64)
        s2 = np.asarray(s2, dtype=np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            if self.beam_likelihood == "student_t":
                nu = self.student_t_nu
                return self._t_const - 0.5 * np.log(s2) - 0.5 * (nu + 1) * np.log1p(r * r / (nu * s2))
            gauss = -0.5 * (r * r / s2 + np.log(s2) + _LOG_2PI)
            if self.beam_likelihood == "outlier_mixture":
                return np.logaddexp(self._mix_log_in + gauss, self._mix_log_out)
            return gauss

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
        p, b, idx = self._checked_ping(particles, beams, valid)
        J, n = p.shape[0], idx.size
        if n == 0:
            e = np.empty((J, 0))
            return PingLikelihood(np.zeros(J), e, e, e, idx, True, np.zeros(J))
        pts = self._georeference(p, b[idx])  # (J, n, 3)
        mu, var = self.predictor.predict(pts[..., :2], include_noise=self.include_map_noise)
        mu = np.asarray(mu, dtype=np.float64)
        var = np.maximum(np.asarray(var, dtype=np.float64), 0.0)  # round-off can give -1e-12
        offmap = self._offmap_fraction(pts, mu)
        r = pts[..., 2] - mu
        s2 = var + (self.measurement_noise_std ** 2) * float(noise_inflation)
        with np.errstate(invalid="ignore", divide="ignore"):
            q = r * r / s2
            qs = q.sum(axis=1)
            if self.beam_likelihood == "gaussian":  # the paper's: summed in closed form, no (J, n) logs
                ll = -0.5 * (qs + np.log(s2).sum(axis=1) + n * _LOG_2PI)
            else:
                ll = self.beam_log_density(r, s2).sum(axis=1)
        if np.isfinite(ll).all():  # the common case: no masking needed
            if self.depth_bias_std > 0:
                ll = ll + self._bias_correction(r, s2)
            nsq = qs / n if self.beam_likelihood == "gaussian" else _median_rows(q, None) / _CHI2_1_MEDIAN
            return PingLikelihood(ll, r, var, s2, idx, True, nsq, offmap)
        # Some particle-beam terms are not finite (off the map, NaN prediction): per-beam fallback.
        lb = self.beam_log_density(r, s2)
        bad = ~np.isfinite(lb)
        good = np.count_nonzero(~bad, axis=1)
        lb = np.where(bad, self.offmap_beam_loglik, lb)
        if self.beam_likelihood == "gaussian":
            nsq = np.where(good > 0, np.where(bad, 0.0, q).sum(axis=1) / np.maximum(good, 1), np.inf)
        else:
            nsq = _median_rows(q, bad) / _CHI2_1_MEDIAN
        total = lb.sum(axis=1)
        if self.depth_bias_std > 0:
            # The shared offset couples only the beams the map can predict.
            corr = self._bias_correction(np.where(bad, 0.0, r), np.where(bad, np.inf, s2))
            total = np.where(good > 0, total + corr, total)
        return PingLikelihood(total, r, var, s2, idx, False, nsq, offmap)

    def _checked_ping(self, particles: ArrayLike, beams: ArrayLike,
                      valid: ArrayLike | None) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
        """``(particles (J, 6), beams (B, 3), used beam indices)`` after the shape checks (ValueError
        naming the input); the used beams are the valid, finite ones, subsampled to ``beams_per_ping``."""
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
        return p, b, select_beams(ok, self.beams_per_ping)

    def _offmap_fraction(self, pts: NDArray[np.float64], mu: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(J,)`` fraction of each particle's beam points outside ``extent`` or without a finite mean."""
        out = ~np.isfinite(mu)
        if self.extent is not None:
            x0, x1, y0, y1 = self.extent
            x, y = pts[..., 0], pts[..., 1]
            out |= (x < x0) | (x > x1) | (y < y0) | (y > y1)
        return np.asarray(out.mean(axis=1), dtype=np.float64)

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


def _valid_extent(ext: object) -> tuple[float, float, float, float] | None:
    """``ext`` as an ordered, finite ``(xmin, xmax, ymin, ymax)`` (m), else None (unknown)."""
    if ext is None:
        return None
    try:
        e = np.asarray(ext, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
    if e.shape != (4,) or not np.all(np.isfinite(e)) or e[0] > e[1] or e[2] > e[3]:
        return None
    return (float(e[0]), float(e[1]), float(e[2]), float(e[3]))


def _median_rows(q: NDArray[np.float64], bad: NDArray[np.bool_] | None) -> NDArray[np.float64]:
    """``(J,)`` median of each row of ``q`` ``(J, n)`` over the entries not ``bad`` (inf for an empty row)."""
    if bad is None:
        return np.asarray(np.median(q, axis=1), dtype=np.float64)
    srt = np.sort(np.where(bad, np.inf, q), axis=1)  # the bad entries sort last
    good = np.count_nonzero(~bad, axis=1)
    g = np.maximum(good, 1)
    lo = np.take_along_axis(srt, ((g - 1) // 2)[:, None], axis=1)[:, 0]
    hi = np.take_along_axis(srt, (g // 2)[:, None], axis=1)[:, 0]
    return np.where(good > 0, 0.5 * (lo + hi), np.inf)
