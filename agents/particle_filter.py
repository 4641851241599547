"""The SVGP particle filter (paper section IV, Algorithm 1), composed of swappable parts.

``ParticleFilter(motion_model, measurement_model, config, resampler)``: a predictor (any
:class:`agents.motion_model.MotionModel`, e.g. ``OdometryMotionModel``), an updater (any
:class:`agents.measurement_model.MeasurementModel`, e.g. ``GPMeasurementModel``) and a resampler
(:mod:`agents.resampling`), in the spirit of the ``particles`` SMC library and Stone Soup.
Its counters are an :class:`agents.diagnostics.FilterDiagnostics`.
Weights live in the log domain and are normalised with log-sum-exp. The filter is meant to be
stepped millions of times inside RL environments, so it never produces NaN and never diverges.
Everything is batched over particles and beams; the per-step Python overhead is a few dozen
numpy calls.

Failure handling, a small state machine (counters in :class:`agents.diagnostics.FilterDiagnostics`):

* **An update fails** (weights untouched, ``n_failed_updates`` + 1, ``last_failure`` says why)
  when 1) no particle has a finite likelihood, 2) even the best particle's RMS normalised
  innovation exceeds ``gate_sigma``, or 3) the ping is *off the map*: the prior-weighted
  fraction of particle-beam points outside the measurement model's ``extent`` (or answered
  with a non-finite prediction) exceeds ``offmap_threshold``, i.e. the map could only answer
  with its prior (``n_offmap_updates`` + 1). A ping with no valid beam is predict-only.
* **Re-spread** (TRACKING only): after ``respread_after`` consecutive failures of kind 1 or 2
  the particles' x, y, yaw are re-drawn around the estimate with ``respread_inflation`` × its
  std, at least ``respread_min_std`` and at most ``respread_max_std``, so repeated re-spreads
  cannot compound; when the extent is known the estimate and the particles are kept inside
  the extent ± ``extent_margin_m``. Off-map failures never re-spread (a wider cloud cannot make
  an off-map ping explainable; it would only drag the estimate towards the map).
* **LOST**: after ``lost_after`` failed updates in a row (of any kind) the filter is lost
  (``lost`` = 1, ``n_lost`` + 1): it stops re-spreading and falls back to dead reckoning (the
  cloud is only propagated by the odometry, so the estimate follows it), while every ping is
  still tried. The first successful update returns it to TRACKING (``lost`` = 0).

::

    TRACKING --fail x respread_after (kind 1, 2)--> re-spread --> TRACKING
    TRACKING --fail x lost_after (any kind)------> LOST (DR propagation, no re-spread)
    LOST     --one successful update-------------> TRACKING
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.diagnostics import FilterDiagnostics
from agents.filter_config import FilterConfig, check_filter_memory, filter_nbytes
from agents.measurement_model import MeasurementModel, PingLikelihood
from agents.motion_model import MotionModel
from agents.resampling import Resampler, get_resampler
from auvgp_env.sim.geometry import wrap_angle

__all__ = [
    "FilterConfig",
    "ParticleFilter",
    "weighted_mean_pose",
    "weighted_covariance",
    "ANGLE_DOFS",
    "ESTIMATED_DOFS",
    "filter_nbytes",
    "check_filter_memory",
]

ANGLE_DOFS = (3, 4, 5)  # roll, pitch, yaw
ESTIMATED_DOFS = (0, 1, 5)  # x, y, yaw: the rest come from the vehicle's sensors


def weighted_mean_pose(particles: ArrayLike, weights: ArrayLike) -> NDArray[np.float64]:
    """Weighted mean ``(6,)`` of ``(J, 6)`` poses: linear for x, y, z, circular for the angles (rad)."""
    p = np.asarray(particles, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    m = w @ p
    ang = p[:, 3:6]
    m[3:6] = np.arctan2(w @ np.sin(ang), w @ np.cos(ang))
    return m


def weighted_covariance(
    particles: ArrayLike, weights: ArrayLike, mean: ArrayLike | None = None
) -> NDArray[np.float64]:
    """Weighted ``(6, 6)`` covariance of ``(J, 6)`` poses, angle deviations wrapped to ``[-pi, pi)``."""
    p = np.asarray(particles, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    m = weighted_mean_pose(p, w) if mean is None else np.asarray(mean, dtype=np.float64)
    d = p - m
    d[:, 3:6] = wrap_angle(d[:, 3:6])
    return (d * w[:, None]).T @ d


def _logsumexp(a: NDArray[np.float64]) -> float:
    m = float(np.max(a))
    if not np.isfinite(m):
        return m
    return m + float(np.log(np.sum(np.exp(a - m))))


class ParticleFilter:
    """SVGP particle filter over 6-DoF poses ``[x, y, z, roll, pitch, yaw]`` (map frame).

    Args:
        motion_model: a :class:`agents.motion_model.MotionModel`
            (``propagate(particles, odometry, dt, rng, noise_scale, depth_attitude)``).
        measurement_model: a :class:`agents.measurement_model.MeasurementModel`
            (``log_likelihood(particles, beams, valid, noise_inflation) -> PingLikelihood``).
        config: static settings and initial knob values.
        resampler: overrides ``config.resampler`` with a name or ``f(weights, rng) -> indices``.
        seed: seed or Generator for every random draw of the filter.

    Runtime knobs (validated on set): ``process_noise_scale``, ``measurement_noise_inflation``,
    ``ess_threshold``, ``roughening_scale``. Call :meth:`reset` before stepping.
    """

    def __init__(
        self,
        motion_model: MotionModel,
        measurement_model: MeasurementModel,
        config: FilterConfig | None = None,
        resampler: str | Resampler | None = None,
        seed: int | np.random.Generator | None = None,
    ) -> None:
        self.motion_model = motion_model
        self.measurement_model = measurement_model
        self.config = config if config is not None else FilterConfig()
        self.resampler = get_resampler(resampler if resampler is not None else self.config.resampler)
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.n_particles = self.config.n_particles
        # The particle state alone (one beam); callers that know B check J x B first.
        check_filter_memory(self.n_particles, 1)
        self.process_noise_scale = self.config.process_noise_scale
        self.measurement_noise_inflation = self.config.measurement_noise_inflation
        self.ess_threshold = self.config.ess_threshold
        self.roughening_scale = self.config.roughening_scale
        self.diagnostics = FilterDiagnostics()
        self._particles = np.zeros((self.n_particles, 6))
        self._logw = np.full(self.n_particles, -np.log(self.n_particles))
        self._cache: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._initialised = False

    # ------------------------------------------------------------------ knobs
    @property
    def process_noise_scale(self) -> float:
        """Multiplier of the motion model's process-noise std (>= 0)."""
        return self._process_noise_scale

    @process_noise_scale.setter
    def process_noise_scale(self, value: float) -> None:
        v = float(value)
        if not np.isfinite(v) or v < 0:
            raise ValueError(f"process_noise_scale must be finite and >= 0, got {value}")
        self._process_noise_scale = v

    @property
    def measurement_noise_inflation(self) -> float:
        """Multiplier of the measurement noise variance Q_z (> 0)."""
        return self._measurement_noise_inflation

    @measurement_noise_inflation.setter
    def measurement_noise_inflation(self, value: float) -> None:
        v = float(value)
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"measurement_noise_inflation must be finite and > 0, got {value}")
        self._measurement_noise_inflation = v

    @property
    def ess_threshold(self) -> float:
        """Resample when ESS < ess_threshold * J; a fraction in (0, 1]."""
        return self._ess_threshold

    @ess_threshold.setter
    def ess_threshold(self, value: float) -> None:
        v = float(value)
        if not (0.0 < v <= 1.0):
            raise ValueError(f"ess_threshold must be a fraction of the particle count in (0, 1], got {value}")
        self._ess_threshold = v

    @property
    def roughening_scale(self) -> float:
        """Gordon's roughening constant K (>= 0; 0 = off)."""
        return self._roughening_scale

    @roughening_scale.setter
    def roughening_scale(self, value: float) -> None:
        v = float(value)
        if not np.isfinite(v) or v < 0:
            raise ValueError(f"roughening_scale must be finite and >= 0, got {value}")
        self._roughening_scale = v

    # ------------------------------------------------------------------ state
    @property
    def particles(self) -> NDArray[np.float64]:
        """``(J, 6)`` particle poses (a read-only view)."""
        v = self._particles.view()
        v.setflags(write=False)
        return v

    @property
    def log_weights(self) -> NDArray[np.float64]:
        """``(J,)`` normalised log-weights."""
        return self._logw.copy()

    @property
    def weights(self) -> NDArray[np.float64]:
        """``(J,)`` normalised weights."""
        return np.exp(self._logw)

    @property
    def ess(self) -> float:
        """Effective sample size of the current weights (particles)."""
        return _ess(self._logw)

    def _moments(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        if self._cache is None:
            w = np.exp(self._logw)
            m = weighted_mean_pose(self._particles, w)
            self._cache = (m, weighted_covariance(self._particles, w, m))
        return self._cache

    @property
    def estimate(self) -> NDArray[np.float64]:
        """Weighted mean pose ``(6,)`` (circular mean for the angles)."""
        return self._moments()[0].copy()

    @property
    def covariance(self) -> NDArray[np.float64]:
        """Weighted ``(6, 6)`` pose covariance (angle deviations wrapped)."""
        return self._moments()[1].copy()

    def _set(self, particles: NDArray[np.float64], logw: NDArray[np.float64] | None = None) -> None:
        self._particles = particles
        if logw is not None:
            self._logw = logw
        self._cache = None

    # ------------------------------------------------------------------ API
    def reset(
        self,
        mean: ArrayLike,
        spread: ArrayLike,
        seed: int | np.random.Generator | None = None,
    ) -> None:
        """Draw J particles around ``mean`` ``(6,)`` and reset weights and diagnostics.

        ``spread`` is either ``(6,)`` per-DoF stds (m, rad) or a ``(6, 6)`` covariance.
        ``seed`` (optional) reseeds the filter's generator.
        """
        if seed is not None:
            self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        m = np.asarray(mean, dtype=np.float64).reshape(-1)
        if m.shape != (6,) or not np.all(np.isfinite(m)):
            raise ValueError(f"initial mean must be 6 finite values [x, y, z, roll, pitch, yaw], got {m.tolist()}")
        s = np.asarray(spread, dtype=np.float64)
        J = self.n_particles
        if s.shape in ((6,), (1,), ()):
            s = np.broadcast_to(s.reshape(-1), (6,))
            if not np.all(np.isfinite(s)) or np.any(s < 0):
                raise ValueError(f"initial spread stds must be finite and >= 0, got {s.tolist()}")
            p = m + self.rng.standard_normal((J, 6)) * s
        elif s.shape == (6, 6):
            p = m + self.rng.standard_normal((J, 6)) @ _sqrt_psd(s, "initial covariance").T
        else:
            raise ValueError(f"initial spread must be (6,) stds or a (6, 6) covariance, got shape {s.shape}")
        p[:, 3:6] = wrap_angle(p[:, 3:6])
        self._set(p, np.full(J, -np.log(J)))
        self.diagnostics = FilterDiagnostics()
        track = getattr(self.measurement_model, "reset_track", None)
        if track is not None:  # an updater with along-track state starts a new track
            track()
        self._initialised = True

    def _check_ready(self) -> None:
        if not self._initialised:
            raise ValueError("ParticleFilter.reset(mean, spread) must be called before predict/update/step")

    def predict(self, odometry: ArrayLike, dt: float, depth_attitude: ArrayLike | None = None) -> None:
        """Move every particle by odometry ``(6,)`` over ``dt`` (s) (Algorithm 1, line 3)."""
        self._check_ready()
        p = self.motion_model.propagate(
            self._particles, odometry, dt, self.rng, noise_scale=self._process_noise_scale,
            depth_attitude=depth_attitude,
        )
        self._set(p)
        self.diagnostics.n_steps += 1
        self.diagnostics.n_lost_steps += self.diagnostics.lost

    def update(self, beams: ArrayLike, valid: ArrayLike | None = None) -> bool:
        """Weight the particles by one ping (lines 4-5), resample if ESS is low (lines 8-11).

        ``beams`` ``(B, 3)`` sensor frame (NaN allowed), ``valid`` ``(B,)``. Returns True if the
        ping was used. A ping with no valid beam is a predict-only step; a ping no particle can
        explain, or one off the map, leaves the weights untouched and counts as a failed update
        (see the module docstring for the re-spread and lost states).
        """
        self._check_ready()
        d = self.diagnostics
        hook = getattr(self.measurement_model, "set_reference_pose", None)
        if hook is not None:  # an updater that linearises at the estimate (the correlated likelihood)
            hook(weighted_mean_pose(self._particles, np.exp(self._logw)))  # the mean alone, no covariance
        lik = self.measurement_model.log_likelihood(
            self._particles, beams, valid, noise_inflation=self._measurement_noise_inflation
        )
        d.last_n_beams = lik.n_beams
        if lik.n_beams == 0:
            d.n_predict_only += 1
            d.last_update_ok = 0
            return False
        finite = np.isfinite(lik.loglik)
        failure, lw, lse = self._classify(lik, finite)
        if failure:
            self._fail(failure)
            return False
        logw = lw - lse
        w = np.exp(logw)
        ess = float(1.0 / np.dot(w, w))
        if self.config.progressive_ess > 0 and ess < self.config.progressive_ess * self.n_particles:
            # One update would collapse the cloud: apply the ping in stages instead.
            logw = self._progressive(np.where(finite, lik.loglik, -np.inf), beams, valid)
            w = np.exp(logw)
            ess = float(1.0 / np.dot(w, w))
        d.n_updates += 1
        d.consecutive_failures = 0
        d.failures_since_success = 0
        d.lost = 0
        d.last_update_ok = 1
        d.last_failure = 0
        d.last_log_likelihood = lse
        d.total_log_likelihood += lse
        self._beam_stats(lik, w, finite)
        self._set(self._particles, logw)
        d.last_ess = ess
        if ess < self._ess_threshold * self.n_particles:
            self.resample()
        return True

    def _classify(
        self, lik: PingLikelihood, finite: NDArray[np.bool_]
    ) -> tuple[int, NDArray[np.float64], float]:
        """``(failure code, unnormalised log-weights, their log-sum-exp)``; code 0 = usable ping."""
        empty = np.empty(0)
        frac = getattr(lik, "offmap_fraction", None)
        if frac is not None:
            f = min(1.0, float(np.exp(self._logw) @ np.asarray(frac, dtype=np.float64)))  # round-off
            self.diagnostics.last_offmap_fraction = f
            if f > self.config.offmap_threshold:
                return 3, empty, -np.inf
        if not finite.any():
            return 1, empty, -np.inf
        if np.isfinite(self.config.gate_sigma):
            nsq = lik.norm_sq
            if nsq is None:  # an updater that does not report it: derive it from the residuals
                with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                    q = lik.residual ** 2 / lik.total_var
                ok = np.isfinite(q)
                cnt = ok.sum(axis=1)
                nsq = np.where(cnt > 0, np.where(ok, q, 0.0).sum(axis=1) / np.maximum(cnt, 1), np.inf)
            nsq = nsq[finite]
            if not np.min(np.where(np.isfinite(nsq), nsq, np.inf)) <= self.config.gate_sigma ** 2:
                return 2, empty, -np.inf
        lw = self._logw + np.where(finite, lik.loglik, -np.inf)
        lse = _logsumexp(lw)
        if not np.isfinite(lse):
            return 1, empty, -np.inf  # every finite-likelihood particle had zero prior weight
        return 0, lw, lse

    def _fail(self, failure: int) -> None:
        """Count a failed update of kind ``failure`` and move the state machine (module docstring)."""
        d, c = self.diagnostics, self.config
        d.n_failed_updates += 1
        d.failures_since_success += 1
        d.last_update_ok = 0
        d.last_failure = failure
        if failure == 3:
            d.n_offmap_updates += 1
        else:
            d.consecutive_failures += 1
        if c.lost_after and d.failures_since_success >= c.lost_after and not d.lost:
            d.lost = 1
            d.n_lost += 1
        if not d.lost and c.respread_after and d.consecutive_failures >= c.respread_after:
            self.respread()

    def _beam_stats(self, lik: PingLikelihood, w: NDArray[np.float64], rows: NDArray[np.bool_]) -> None:
        """Posterior-weighted innovation statistics over the beams of the last ping."""
        d = self.diagnostics
        if lik.all_finite:  # the common case: plain means over the beams, no masking
            r = lik.residual
            mean = float(w @ r.mean(axis=1))
            dev = r - mean
            var = float(w @ np.einsum("jb,jb->j", dev, dev)) / r.shape[1]
            nis = float(w @ lik.norm_sq) if lik.norm_sq is not None else float(
                w @ np.mean(r * r / lik.total_var, axis=1))
            mvar = float(w @ lik.map_var.mean(axis=1))
        else:
            r = lik.residual[rows]
            ok = np.isfinite(r)
            wr = w[rows]
            wr = wr / wr.sum()
            cnt = np.maximum(ok.sum(axis=1), 1)
            r0 = np.where(ok, r, 0.0)
            mean = float(wr @ (r0.sum(axis=1) / cnt))
            var = float(wr @ (np.where(ok, (r - mean) ** 2, 0.0).sum(axis=1) / cnt))
            s2 = np.where(ok, lik.total_var[rows], 1.0)
            nis = float(wr @ (np.where(ok, r0 * r0 / s2, 0.0).sum(axis=1) / cnt))
            mvar = float(wr @ (np.where(ok, lik.map_var[rows], 0.0).sum(axis=1) / cnt))
        d.innovation_mean, d.innovation_std = mean, float(np.sqrt(max(var, 0.0)))
        d.normalized_innovation_rms, d.mean_map_variance = float(np.sqrt(max(nis, 0.0))), mvar

    def _progressive(self, ll: NDArray[np.float64], beams: ArrayLike, valid: ArrayLike | None) -> NDArray[np.float64]:
        """Apply one ping's log-likelihood ``ll`` ``(J,)`` in stages (``FilterConfig.progressive_ess``).

        Each stage takes the largest fraction β of what is left of the log-likelihood that keeps
        the ESS at ``progressive_ess · J`` (bisection), then resamples with a Gaussian jitter of
        the cloud's own x, y, yaw covariance times the regularised-PF bandwidth
        ``h = (4 / (J (d + 2)))^(1 / (d + 4))`` (d = 3), and evaluates the ping again at the moved
        particles. The stages' fractions add up to the whole ping. Returns the final log-weights
        (normalised); the particles are updated in place.
        """
        c, d = self.config, self.diagnostics
        target = c.progressive_ess * self.n_particles
        remaining = 1.0
        logw0 = self._logw
        lw = logw0
        for stage in range(c.progressive_max_stages):
            beta = remaining if stage == c.progressive_max_stages - 1 else _largest_fraction(logw0, ll, remaining, target)
            lw = logw0 + beta * ll
            lw = lw - _logsumexp(lw)
            remaining -= beta
            if remaining <= 1e-9:
                break
            self._set(self._particles, lw)
            self._regularised_resample()
            d.n_progressive_stages += 1
            lik = self.measurement_model.log_likelihood(
                self._particles, beams, valid, noise_inflation=self._measurement_noise_inflation)
            ll = np.where(np.isfinite(lik.loglik), lik.loglik, -np.inf)
            logw0 = self._logw
            lw = logw0
            if not np.isfinite(ll).any():  # the moved cloud explains nothing: keep what was applied
                break
        return lw

    def _regularised_resample(self) -> None:
        """Resample, then jitter x, y, yaw by ``h`` × the weighted cloud's covariance (regularised PF)."""
        dims = list(ESTIMATED_DOFS)
        _, P = self._moments()
        C = P[np.ix_(dims, dims)]
        J = self.n_particles
        h = (4.0 / (J * (len(dims) + 2))) ** (1.0 / (len(dims) + 4))
        L = _sqrt_psd(C if np.all(np.isfinite(C)) else np.zeros((3, 3)), "cloud covariance")
        idx = self.resampler(np.exp(self._logw), self.rng)
        p = self._particles[idx]
        p[:, dims] += self.rng.standard_normal((J, len(dims))) @ (h * L).T
        p[:, 5] = wrap_angle(p[:, 5])
        self._set(p, np.full(J, -np.log(J)))
        self.diagnostics.n_resamples += 1

    def resample(self) -> None:
        """Resample now with the configured scheme; weights reset to 1/J; optional roughening."""
        self._check_ready()
        w = np.exp(self._logw)
        idx = self.resampler(w, self.rng)
        p = self._particles[idx]
        if self._roughening_scale > 0:
            dims = list(ESTIMATED_DOFS)
            sub = p[:, dims]
            span = sub.max(axis=0) - sub.min(axis=0)
            span[2] = min(span[2], 2.0 * np.pi)
            std = self._roughening_scale * span * self.n_particles ** (-1.0 / len(dims))
            p[:, dims] += self.rng.standard_normal((self.n_particles, len(dims))) * std
            p[:, 5] = wrap_angle(p[:, 5])
        self._set(p, np.full(self.n_particles, -np.log(self.n_particles)))
        self.diagnostics.n_resamples += 1

    def respread(self) -> None:
        """Re-draw x, y, yaw around the estimate with the inflated covariance (recovery after failures).

        The std on each axis is ``respread_inflation`` × the estimate's, at least
        ``respread_min_std`` and at most ``respread_max_std`` (correlations kept); with a known
        map extent the estimate and the particles are kept inside the extent ± ``extent_margin_m``.
        """
        self._check_ready()
        c = self.config
        m, P = self._moments()
        dims = list(ESTIMATED_DOFS)
        C = P[np.ix_(dims, dims)] * c.respread_inflation ** 2
        if not np.all(np.isfinite(C)):
            C = np.zeros((3, 3))
        C = C + np.diag(np.square(c.respread_min_std))
        sd = np.sqrt(np.diag(C))
        shrink = np.minimum(1.0, np.asarray(c.respread_max_std) / sd)
        C = C * np.outer(shrink, shrink)  # the cap: scales each axis, keeps the correlations
        L = _sqrt_psd(C, "respread covariance")
        centre = m[dims].copy()
        box = self._box()
        if box is not None:
            centre[:2] = np.clip(centre[:2], box[0], box[1])
        p = self._particles.copy()
        p[:, dims] = centre + self.rng.standard_normal((self.n_particles, 3)) @ L.T
        if box is not None:
            p[:, :2] = np.clip(p[:, :2], box[0], box[1])
        p[:, 5] = wrap_angle(p[:, 5])
        self._set(p, np.full(self.n_particles, -np.log(self.n_particles)))
        self.diagnostics.n_respreads += 1
        self.diagnostics.consecutive_failures = 0

    def _box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """``(lower xy, upper xy)`` of the map extent ± ``extent_margin_m`` (m), or None if unknown."""
        ext = getattr(self.measurement_model, "extent", None)
        if ext is None:
            return None
        e = np.asarray(ext, dtype=np.float64).reshape(-1)
        if e.shape != (4,) or not np.all(np.isfinite(e)) or e[0] > e[1] or e[2] > e[3]:
            return None
        mg = self.config.extent_margin_m
        return np.array([e[0] - mg, e[2] - mg]), np.array([e[1] + mg, e[3] + mg])

    @property
    def lost(self) -> bool:
        """True while the filter is lost (dead-reckoning fallback; see the module docstring)."""
        return bool(self.diagnostics.lost)

    def step(
        self,
        odometry: ArrayLike,
        dt: float,
        beams: ArrayLike | None = None,
        valid: ArrayLike | None = None,
        depth_attitude: ArrayLike | None = None,
    ) -> bool:
        """:meth:`predict` then (if a ping is given) :meth:`update`; returns whether the ping was used."""
        self.predict(odometry, dt, depth_attitude)
        if beams is None:
            self.diagnostics.n_predict_only += 1
            self.diagnostics.last_update_ok = 0
            return False
        return self.update(beams, valid)


def _ess(logw: NDArray[np.float64]) -> float:
    """Effective sample size ``1 / Σ w²`` (particles) of normalised log-weights ``logw`` ``(J,)``."""
    w = np.exp(logw)
    return float(1.0 / np.dot(w, w))


def _largest_fraction(logw: NDArray[np.float64], ll: NDArray[np.float64], upper: float, target: float) -> float:
    """The largest β in (0, ``upper``] whose weights ``logw + β ll`` keep an ESS ≥ ``target`` (bisection;
    at least a small positive step, so that the stages always progress)."""
    def ess(beta: float) -> float:
        a = logw + beta * ll
        return _ess(a - _logsumexp(a))

    if ess(upper) >= target:
        return upper
    lo, hi = 0.0, upper
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if ess(mid) >= target:
            lo = mid
        else:
            hi = mid
    return max(lo, 1e-3 * upper)


def _sqrt_psd(C: NDArray[np.float64], name: str) -> NDArray[np.float64]:
    """A matrix square root ``L`` with ``L @ L.T = C`` for a symmetric PSD ``C`` ``(n, n)`` or a stack
    ``(..., n, n)`` of them (eigen-clipped; the batched filter uses the stack form)."""
    C = np.asarray(C, dtype=np.float64)
    if not np.all(np.isfinite(C)):
        raise ValueError(f"{name} must be finite")
    C = 0.5 * (C + np.swapaxes(C, -1, -2))
    vals, vecs = np.linalg.eigh(C)
    if np.any(vals.min(axis=-1) < -1e-9 * np.maximum(1.0, np.abs(vals.max(axis=-1)))):
        raise ValueError(f"{name} must be positive semi-definite (smallest eigenvalue {vals.min():.3g})")
    return vecs * np.sqrt(np.clip(vals, 0.0, None))[..., None, :]
