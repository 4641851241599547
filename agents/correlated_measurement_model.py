"""The correlated map likelihood: one joint Gaussian per ping, tempered along the track.

The paper's likelihood (:class:`agents.measurement_model.GPMeasurementModel`) multiplies the
beams of a ping, and the pings of a track, as if their map errors were independent. They are
not: the SVGP's posterior error, and the terrain it cannot resolve, are spatially correlated, so
the paper's filter counts one map error hundreds of times and collapses on a wrong pose. This
updater models that correlation in two ways.

**Across the swath** (one ping, ``n`` beams): the residuals ``r = z − μ(xy)`` are jointly Gaussian,
``r ~ N(0, Σ)`` with::

    Σ = Σ_map(X) + τ² ρ_e(X) + τ_b² 11ᵀ + Q_z · inflation · I

* ``Σ_map``: the map's latent posterior covariance between the beam footprints
  (``predict_covariance`` of the predictor: exact SVGP, the map's calibration applied);
* ``τ² ρ_e``: the *model error*, what the map cannot resolve (terrain below its inducing-point
  spacing), with an exponential correlation ``exp(−d / ℓ_e)``. ``τ²`` defaults to the map's
  learned noise minus the sonar's own ``Q_z`` (the noise the SVGP learned is mostly unresolved,
  spatially correlated terrain), ``ℓ_e`` to the map's calibrated ``error_correlation_m``, else its
  inducing-point spacing ``sqrt(area / S)``;
* ``τ_b² 11ᵀ``: the optional per-ping depth offset (``depth_bias_std``);
* ``Q_z``: the sonar's white noise (the filter's ``noise_inflation`` knob scales it).

All particles share the covariance ``Σ`` evaluated at the footprints of the reference pose (the
filter's estimate): one ``n × n`` Cholesky per ping serves all J particles, and the per-particle
cost is one triangular product. Sharing it is more than a speed-up. With each particle's own
variances (``form="per_particle"``: ``Σ_j`` exactly at its own footprints, J covariance builds per
ping, kept for measuring the approximation) the log-determinant differs between particles, and
the filter is pulled towards where the map is most confident, not where the ping fits: over a
map's unsurveyed centre, 32 beams with variances 2.3 against 1.5 m² give 6.8 nats per ping in
favour of the surveyed edge whatever the residuals say. The truth is near the estimate, so the
map's uncertainty there is the one to use for every hypothesis; particles are compared on their
residuals alone. The reference covariance is rebuilt when the
reference has moved more than ``refresh_m`` (or turned, or the beam set changed), since the
correlation changes on the scale of the map's correlation length, not per ping; a new noise knob
alone refactorises the cached map covariance with the new ``Q_z`` (no new map query).

**Along the track**: consecutive pings see almost the same map error. With a per-beam
correlation ``ρ`` between this update's errors and the last one's (the correlated share of the
variance times ``exp(−Δs / ℓ_e)``, Δs the distance the reference moved), the log-likelihood is
multiplied by ``α = (1 − ρ) / (1 + ρ)``: the Fisher information an AR(1) sequence with coefficient
ρ adds per new sample about a shared offset, relative to an independent sample. A ping over new
map (Δs ≫ ℓ_e) or against a white-noise map (the true seabed: ``ρ = 0``) gets ``α = 1``; a ping
1.5 m after the last over a map whose errors correlate over 50 m gets about 0.03–0.1.
``track_tempering=False`` turns this off.

Off the map or NaN predictions: the beams a particle cannot predict leave its joint Gaussian (the
rows and columns of ``C`` become the identity and the residual 0, which is the exact marginal of
the rest) and each adds ``offmap_beam_loglik``, as in the paper's model.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import solve_triangular

from agents.measurement_model import GPMeasurementModel, PingLikelihood
from agents.particle_filter import weighted_mean_pose
from maps.predictor import MapPredictor

__all__ = ["CORRELATED_FORMS", "CorrelatedGPMeasurementModel", "default_error_correlation_m"]

_LOG_2PI = float(np.log(2.0 * np.pi))
CORRELATED_FORMS = ("shared", "per_particle")


def default_error_correlation_m(predictor: object) -> float:
    """Correlation length ℓ_e (m) of the model error of ``predictor``'s map.

    The map's calibrated ``error_correlation_m`` (``predictor.calibration``) when it has one;
    else the inducing-point spacing ``sqrt(area / S)`` of the map (features shorter than that
    cannot be represented, so that is the scale at which the unresolved terrain decorrelates);
    else 50 m.
    """
    cal = getattr(predictor, "calibration", None)
    ell = getattr(cal, "error_correlation_m", None)
    if ell is not None and math.isfinite(float(ell)) and float(ell) > 0:
        return float(ell)
    src = getattr(predictor, "covariance_source", None) or predictor
    S = getattr(src, "num_inducing", None)
    ext = getattr(predictor, "extent", None)
    if S and ext is not None:
        x0, x1, y0, y1 = (float(v) for v in ext)
        area = (x1 - x0) * (y1 - y0)
        if area > 0:
            return float(math.sqrt(area / float(S)))
    return 50.0


class CorrelatedGPMeasurementModel(GPMeasurementModel):
    """Joint-Gaussian ping likelihood with the map's error correlation (module docstring).

    Args (beyond :class:`agents.measurement_model.GPMeasurementModel`'s, which it shares):
        model_error_std: ``τ`` (m), std of the map's correlated model error; None: from the map
            (``sqrt(max(noise − Q_z, 0))`` of the predictor's learned noise, 0 if it has none).
        error_correlation_m: ``ℓ_e`` (m) of the model error and the along-track tempering;
            None: :func:`default_error_correlation_m`.
        form: ``"shared"`` (one correlation per ping at the reference footprints) or
            ``"per_particle"`` (exact, J times the cost).
        track_tempering: temper each update by the new map the swath has seen (module docstring).
        refresh_m: the shared correlation is rebuilt when the reference moved more than this
            (m) or turned more than ``refresh_m / ℓ_e`` rad; None: ``ℓ_e / 4``.

    The map's joint covariance comes from the predictor's ``predict_covariance(xy (..., n, 2)) ->
    (..., n, n)`` (the SVGP predictors have it: ``maps.compiled``, ``maps.raster`` built from a map,
    ``maps.ground_truth``). A predictor without it (a user's own) gets its marginal variances with an
    exponential correlation of length ``ℓ_e`` (``covariance_form`` says which: ``"map"`` or
    ``"exponential"``).
    Robust beam likelihoods are per-beam densities and do not combine with a joint Gaussian:
    ``beam_likelihood`` must be ``"gaussian"``.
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
        model_error_std: float | None = None,
        error_correlation_m: float | None = None,
        form: str = "shared",
        track_tempering: bool = True,
        refresh_m: float | None = None,
    ) -> None:
        if beam_likelihood != "gaussian":
            raise ValueError(f"the correlated likelihood is a joint Gaussian; beam_likelihood must be 'gaussian', "
                             f"got {beam_likelihood!r} (use likelihood='paper' for the robust per-beam densities)")
        super().__init__(predictor, measurement_noise_std, mount_xyz, mount_rpy, beams_per_ping,
                         include_map_noise, offmap_beam_loglik, depth_bias_std, beam_likelihood)
        # A predictor without joint covariances (a user's own map) gets its marginal variances with an
        # exponential correlation of length ℓ_e: documented, and visible in ``covariance_form``.
        self.covariance_form = "map" if callable(getattr(predictor, "predict_covariance", None)) else "exponential"
        if form not in CORRELATED_FORMS:
            raise ValueError(f"form must be one of {list(CORRELATED_FORMS)}, got {form!r}")
        self.form = form
        if model_error_std is None:
            noise = float(getattr(predictor, "noise", 0.0) or 0.0)
            tau2 = max(noise - self.measurement_noise_std ** 2, 0.0) if math.isfinite(noise) else 0.0
        else:
            t = float(model_error_std)
            if not (math.isfinite(t) and t >= 0):
                raise ValueError(f"model_error_std must be a finite std >= 0 (m) or None (from the map), got {t}")
            tau2 = t * t
        self.model_error_var = tau2
        ell = default_error_correlation_m(predictor) if error_correlation_m is None else float(error_correlation_m)
        if not (math.isfinite(ell) and ell > 0):
            raise ValueError(f"error_correlation_m must be a positive length (m) or None (from the map), got {ell}")
        self.error_correlation_m = ell
        self.track_tempering = bool(track_tempering)
        r = ell / 4.0 if refresh_m is None else float(refresh_m)
        if not (math.isfinite(r) and r >= 0):
            raise ValueError(f"refresh_m must be a distance >= 0 (m) or None, got {refresh_m}")
        self.refresh_m = r
        self._reference: NDArray[np.float64] | None = None
        self._ping_alpha: float | None = None
        self.n_covariance_builds = 0
        self.reset_track()

    # ------------------------------------------------------------ filter hooks
    def set_reference_pose(self, pose: ArrayLike) -> None:
        """Start a ping at the filter's estimate ``(6,)`` (map frame): the shared correlation is built
        there, and the along-track tempering α of the ping is fixed here, so that the filter may
        evaluate the ping more than once (progressive updates) with the same α."""
        p = np.asarray(pose, dtype=np.float64).reshape(-1)
        if p.shape == (6,) and np.all(np.isfinite(p)):
            self._reference = p.copy()
            self._ping_alpha = self._temper(self._reference)
        else:
            self._reference, self._ping_alpha = None, None

    def reset_track(self) -> None:
        """Forget the along-track history and the cached correlation (a new episode)."""
        self._last_xy: NDArray[np.float64] | None = None
        self._reference, self._ping_alpha = None, None
        self._chol_key: tuple[object, ...] | None = None
        self._chol_C: NDArray[np.float64] | None = None
        self._big: NDArray[np.float64] | None = None  # white-free covariance at the cached footprints
        self._rho_probe: float = 0.0
        self._corr_share: float = 0.0
        self._probe_m: float = 1.0
        self.last_temper = 1.0

    # ------------------------------------------------------------ likelihood
    def _error_covariance(self, xy: NDArray[np.float64], white: float) -> NDArray[np.float64]:
        """Total residual covariance ``(..., n, n)`` (m²) at footprints ``xy`` ``(..., n, 2)``."""
        n = xy.shape[-2]
        d = np.sqrt(np.sum((xy[..., :, None, :] - xy[..., None, :, :]) ** 2, axis=-1))
        rho = np.exp(-d / self.error_correlation_m)
        if self.covariance_form == "map":
            cov = np.asarray(self.predictor.predict_covariance(xy), dtype=np.float64)  # type: ignore[attr-defined]
        else:
            sd = np.sqrt(np.maximum(np.asarray(self.predictor.predict(xy)[1], dtype=np.float64), 0.0))
            cov = sd[..., :, None] * sd[..., None, :] * rho
        if self.model_error_var > 0:
            cov = cov + self.model_error_var * rho
        if self.depth_bias_std > 0:
            cov = cov + self.depth_bias_std ** 2
        return cov + white * np.eye(n)

    def _shared_cholesky(self, b: NDArray[np.float64], idx: NDArray[np.intp], ref: NDArray[np.float64],
                         white: float) -> NDArray[np.float64]:
        """Cholesky of the correlation matrix at the reference footprints (cached, module docstring).

        Two levels: the map's covariance at the footprints (``_big``, the expensive n·S² part,
        independent of the sonar noise) is rebuilt when the reference moved or turned or the beam
        set changed; a new noise knob alone (a FilterTuning policy changes it every ping) only
        refactorises it at the cached footprints.
        """
        beams_key = tuple(idx.tolist())
        key_static = (beams_key, white)
        geometry = False
        ck: Any = self._chol_key
        if ck is not None and self._chol_C is not None and self._big is not None and ck[0][0] == beams_key:
            kref = np.asarray(ck[1])
            moved = float(np.hypot(*(ref[:2] - kref[:2])))
            turned = abs(float(np.angle(np.exp(1j * (ref[5] - kref[5])))))
            geometry = moved <= self.refresh_m and turned * self.error_correlation_m <= max(self.refresh_m, 1e-9)
            if geometry and ck[0] == key_static:
                return self._chol_C
        n = idx.size
        sub = np.arange(0, n, 4)
        big: NDArray[np.float64]
        if geometry and self._big is not None:
            big, ref = self._big, np.asarray(ck[1])
        else:
            # The reference footprints and the same swath ``probe`` metres back along the track: the
            # cross block gives the correlation between consecutive pings' errors for the tempering.
            probe = self._probe_m
            back = ref.copy()
            back[:2] -= probe * np.array([math.cos(ref[5]), math.sin(ref[5])])
            # Every 4th beam is enough for the mean correlation and keeps the build at ~1.25 n points.
            here = self._georeference(ref[None], b[idx])[0, :, :2]
            there = self._georeference(back[None], b[idx[sub]])[0, :, :2]
            big = self._error_covariance(np.concatenate([here, there])[None], 0.0)[0]
            self._big = big
            self.n_covariance_builds += 1
        cov = big[:n, :n] + white * np.eye(n)
        sd = np.sqrt(np.diag(cov))
        sd_back = np.sqrt(np.diag(big[n:, n:]) + white)
        rho_b = big[sub, n + np.arange(sub.size)] / np.maximum(sd[sub] * sd_back, 1e-300)
        self._rho_probe = float(np.clip(np.mean(rho_b), 0.0, 1.0 - 1e-12))
        self._corr_share = float(np.clip(np.mean(1.0 - white / np.maximum(sd * sd, 1e-300)), 0.0, 1.0))
        self._sd_ref = sd
        self._half_logdet_D = float(np.log(sd).sum())
        C = cov / np.outer(sd, sd)
        L = _safe_cholesky(C)
        self._chol_inv_T = np.ascontiguousarray(solve_triangular(L, np.eye(L.shape[0]), lower=True).T)  # (L⁻¹)ᵀ
        self._half_logdet_C = float(np.log(np.diag(L)).sum())
        self._chol_key = (key_static, ref.copy())
        self._chol_C = L
        return L

    def _temper(self, ref: NDArray[np.float64]) -> float:
        """``α = (1 − ρ) / (1 + ρ)`` for the distance Δs the reference moved since the last update.

        ``ρ = c · (ρ_probe / c)^(Δs / probe)``: ``ρ_probe`` is the mean per-beam correlation of the
        total residual error between the swath at the reference and the same swath ``probe``
        metres back (exact, from the map's covariance and the model error), ``c`` the correlated
        share of the residual variance (all but the sonar's white noise, which is new every
        ping); the correlated part is carried to Δs as an exponential decay.
        """
        xy = ref[:2].copy()
        last, self._last_xy = self._last_xy, xy
        if not self.track_tempering or last is None:
            return 1.0
        ds = float(np.hypot(*(xy - last)))
        share = self._corr_share
        if share > 0 and self._rho_probe > 0:
            # Only the correlated share decays with distance; the sonar's white noise is new every ping.
            rho_c = min(self._rho_probe / share, 1.0)
            rho = share * rho_c ** (ds / self._probe_m)
        else:
            rho = 0.0
        if ds > 0.0:
            self._probe_m = min(max(ds, 0.1), self.error_correlation_m)  # the next build probes this step
        return (1.0 - rho) / (1.0 + rho)

    def log_likelihood(
        self,
        particles: ArrayLike,
        beams: ArrayLike,
        valid: ArrayLike | None = None,
        noise_inflation: float = 1.0,
    ) -> PingLikelihood:
        """Joint-Gaussian log-likelihood of one ping for ``(J, 6)`` particle poses (map frame).

        Args as :meth:`agents.measurement_model.GPMeasurementModel.log_likelihood`. The reference
        pose and α are those of the last :meth:`set_reference_pose` (the filter calls it before
        every update); without it every call is a new ping at the particles' mean.
        ``last_temper`` holds the update's α.
        """
        p, b, idx = self._checked_ping(particles, beams, valid)
        J, n = p.shape[0], idx.size
        if n == 0:
            e = np.empty((J, 0))
            return PingLikelihood(np.zeros(J), e, e, e, idx, True, np.zeros(J))
        if self._reference is not None and self._ping_alpha is not None:  # the filter started this ping
            ref, alpha = self._reference, self._ping_alpha
        else:  # called on its own: every call is a new ping at the particles' mean
            ref = weighted_mean_pose(p, np.ones(J))
            alpha = self._temper(ref)
        white = (self.measurement_noise_std ** 2) * float(noise_inflation)
        pts = self._georeference(p, b[idx])  # (J, n, 3)
        mu, var = self.predictor.predict(pts[..., :2], include_noise=self.include_map_noise)
        mu = np.asarray(mu, dtype=np.float64)
        var = np.maximum(np.asarray(var, dtype=np.float64), 0.0)
        offmap = self._offmap_fraction(pts, mu)
        r = pts[..., 2] - mu
        s2 = var + (self.model_error_var + self.depth_bias_std ** 2 + white)  # (J, n) marginal variances
        L = self._shared_cholesky(b, idx, ref, white)  # cached; also gives the correlated share for α
        if self.form == "shared" and np.isfinite(r).all() and np.isfinite(s2).all():
            # The common case, kept lean (the filter's hot path): u = D⁻¹ r, x = L⁻¹ u for all particles.
            u = r / self._sd_ref
            x = u @ self._chol_inv_T
            ll = -0.5 * np.einsum("ij,ij->i", x, x) - self._half_logdet_D - self._half_logdet_C \
                - 0.5 * n * _LOG_2PI
            self.last_temper = alpha
            nsq = np.einsum("ij,ij->i", r, r / s2) / n
            return PingLikelihood(alpha * ll, r, var, s2, idx, True, nsq, offmap)
        bad = ~(np.isfinite(r) & np.isfinite(s2))
        with np.errstate(invalid="ignore", divide="ignore"):
            q = r * r / s2
        good = np.count_nonzero(~bad, axis=1)
        nsq = np.where(good > 0, np.where(bad, 0.0, q).sum(axis=1) / np.maximum(good, 1), np.inf)
        if self.form == "per_particle":
            ll = self._loglik_per_particle(pts[..., :2], r, bad, white)
        else:
            ll = self._loglik_shared(L, r, bad)
        self.last_temper = alpha
        nbad = bad.sum(axis=1)
        off = np.where(nbad > 0, np.maximum(nbad, 1) * self.offmap_beam_loglik, 0.0)  # no 0 · (−inf)
        ll = np.where(good > 0, alpha * ll + off, off)
        return PingLikelihood(ll, r, var, s2, idx, not bad.any(), nsq, offmap)

    def _loglik_shared(self, L: NDArray[np.float64], r: NDArray[np.float64],
                       bad: NDArray[np.bool_]) -> NDArray[np.float64]:
        """``log N(r_j; 0, D C D)`` for every particle, ``D C D = Σ`` at the reference, shared
        (the beams a particle cannot predict are marginalised out of its Gaussian)."""
        n = r.shape[1]
        sd = self._sd_ref
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.where(bad, 0.0, r / sd)  # (J, n) whitened by the reference's marginal std
        logdet_d = np.where(bad, 0.0, np.log(sd)[None, :]).sum(axis=1)
        rows = bad.any(axis=1)
        ll = np.empty(r.shape[0])
        if (~rows).any():
            x = u[~rows] @ self._chol_inv_T  # (J', n) = (L⁻¹ uᵀ)ᵀ
            ll[~rows] = -0.5 * np.einsum("ij,ij->i", x, x) - self._half_logdet_C - logdet_d[~rows] \
                - 0.5 * n * _LOG_2PI
        if rows.any():
            C = L @ L.T
            Cm = np.where(bad[rows][:, :, None] | bad[rows][:, None, :], 0.0, C[None])
            Cm[:, np.arange(n), np.arange(n)] = np.where(bad[rows], 1.0, np.diag(C)[None, :])
            Lm = np.linalg.cholesky(Cm)
            x = np.linalg.solve(Lm, u[rows][:, :, None])[..., 0]  # triangular, batched
            m = np.count_nonzero(~bad[rows], axis=1)
            ll[rows] = -0.5 * np.einsum("ij,ij->i", x, x) - np.log(np.diagonal(Lm, axis1=1, axis2=2)).sum(axis=1) \
                - logdet_d[rows] - 0.5 * m * _LOG_2PI
        return ll

    def _loglik_per_particle(self, xy: NDArray[np.float64], r: NDArray[np.float64], bad: NDArray[np.bool_],
                             white: float) -> NDArray[np.float64]:
        """Exact ``log N(r_j; 0, Σ(X_j))`` with each particle's own footprints (J covariance builds)."""
        n = r.shape[1]
        xy_ok = np.where(bad[..., None], 0.0, xy)
        cov = self._error_covariance(xy_ok, white)  # (J, n, n)
        cov = np.where(bad[:, :, None] | bad[:, None, :], 0.0, cov)
        cov[:, np.arange(n), np.arange(n)] = np.where(bad, 1.0, np.diagonal(cov, axis1=1, axis2=2))
        Lj = np.linalg.cholesky(cov)
        x = np.linalg.solve(Lj, np.where(bad, 0.0, r)[:, :, None])[..., 0]
        m = np.count_nonzero(~bad, axis=1)
        return -0.5 * np.einsum("ij,ij->i", x, x) - np.log(np.diagonal(Lj, axis1=1, axis2=2)).sum(axis=1) \
            - 0.5 * m * _LOG_2PI


def _safe_cholesky(C: NDArray[np.float64]) -> NDArray[np.float64]:
    """Cholesky of a correlation matrix, with growing jitter if round-off made it indefinite.

    Not ``auvgp_env.uncertainty.cholesky.robust_cholesky``: its eigenvalue check costs ~15× the
    factorisation (117 against 8 µs at 32 beams), once per covariance build on the filter's path,
    and this matrix is positive definite by construction (Q_z > 0 on its diagonal).
    """
    n = C.shape[0]
    for jit in (0.0, 1e-10, 1e-8, 1e-6, 1e-4):
        try:
            return np.asarray(np.linalg.cholesky(C + jit * np.eye(n)), dtype=np.float64)
        except np.linalg.LinAlgError:
            continue
    return np.eye(n)  # cannot happen for Σ with Q_z > 0 on the diagonal; independent beams as the last resort

