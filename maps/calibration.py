"""Map calibration: how far to trust an SVGP map's posterior variance, measured on held-out soundings.

A trained map's latent posterior variance ``v(x)`` (m²) says how well the map knows the seabed at
``x``; on real surveys it is too small (spatially correlated dead-reckoning errors, a homoscedastic
noise model, an approximate posterior). :class:`MapCalibration` is the correction every predictor
applies to the latent variance it returns (``maps.svgp_map.SVGPMap.predict``,
``maps.compiled.CompiledPredictor``, ``maps.raster.RasterPredictor``, ``auvgp predict``)::

    v_cal(x)       = s · v(x) + τ²                                    (marginal, m²)
    C_cal(x_i,x_j) = s · C(x_i, x_j) + τ² · exp(−|x_i − x_j| / ℓ)     (joint; τ² I when ℓ is None)

with ``s = variance_scale`` (dimensionless), ``τ² = model_error_var_m2`` (m²) and
``ℓ = error_correlation_m`` (m). The likelihood noise is added on top, unchanged.

The statistics (:func:`zscores`, :func:`coverage_report`, :func:`residual_autocorrelation`) and
the fit (:func:`fit_calibration`) work on plain arrays of held-out soundings: z-score
``(z_obs − μ) / sqrt(v_cal + noise)``, its RMS and the fractions within 1σ and 2σ (0.683 and
0.954 for a calibrated Gaussian). The fit maximises the Gaussian likelihood of the held-out
residuals in ``s`` (and ``τ²`` when that helps by AIC) and estimates ``ℓ`` from the residuals'
empirical autocorrelation along the held-out lines. A user has no truth, so the soundings of
held-out *survey lines* (``maps.survey_lines``, ``auvgp train-map --holdout-lines``) stand in for it;
``auvgp calibrate-map`` (``maps.calibrate``) drives this module.

This module depends on numpy and scipy only (the predictors import it).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.optimize
from numpy.typing import ArrayLike, NDArray

__all__ = ["MapCalibration", "IDENTITY", "with_error_scale", "zscores", "coverage_report", "residual_autocorrelation",
           "fit_correlation_length", "fit_calibration", "MODEL_ERRORS", "COVERAGE_1SIGMA", "COVERAGE_2SIGMA"]

# Fractions of a standard normal within 1σ and 2σ: the targets of a calibrated map.
COVERAGE_1SIGMA = math.erf(1.0 / math.sqrt(2.0))
COVERAGE_2SIGMA = math.erf(2.0 / math.sqrt(2.0))
# The model-error choices of fit_calibration: "auto" adds τ² when AIC prefers it.
MODEL_ERRORS = ("auto", "none", "white", "correlated")
# Largest variance scale the fit will return: beyond it the map's variance is no guide at all.
_MAX_SCALE = 1e6


def _nonneg_finite(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"map calibration {name} must be a number, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and v >= 0):
        raise ValueError(f"map calibration {name} must be finite and >= 0, got {v}")
    return v


@dataclass(frozen=True)
class MapCalibration:
    """Variance correction of a map (see the module docstring); the identity by default.

    Attributes:
        variance_scale: ``s >= 0``, multiplies the latent posterior variance (dimensionless).
        model_error_var_m2: ``τ² >= 0`` (m²), an additive model-error variance.
        error_correlation_m: ``ℓ > 0`` (m), correlation length of the model-error term
            (exponential kernel) in :meth:`covariance`; ``None``: white (independent per point).
    """

    variance_scale: float = 1.0
    model_error_var_m2: float = 0.0
    error_correlation_m: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "variance_scale", _nonneg_finite("variance_scale", self.variance_scale))
        object.__setattr__(self, "model_error_var_m2", _nonneg_finite("model_error_var_m2", self.model_error_var_m2))
        if self.error_correlation_m is not None:
            ell = _nonneg_finite("error_correlation_m", self.error_correlation_m)
            if ell <= 0:
                raise ValueError("map calibration error_correlation_m must be > 0 m, or None for white model error")
            object.__setattr__(self, "error_correlation_m", ell)

    @property
    def is_identity(self) -> bool:
        """True when :meth:`variance` and :meth:`covariance` return their input unchanged."""
        return self.variance_scale == 1.0 and self.model_error_var_m2 == 0.0

    def scaled(self, factor: float) -> MapCalibration:
        """This calibration with the whole map error multiplied by ``factor`` (> 0): ``(k s, k τ², ℓ)``,
        so that :meth:`variance` and :meth:`covariance` return ``factor`` times theirs."""
        k = _nonneg_finite("error scale", factor)
        if k <= 0:
            raise ValueError(f"a map error scale must be > 0, got {k}")
        return MapCalibration(k * self.variance_scale, k * self.model_error_var_m2, self.error_correlation_m)

    def variance(self, var: ArrayLike) -> NDArray[np.float64]:
        """``s · var + τ²`` elementwise (m²), any shape; NaN stays NaN."""
        v = np.asarray(var, dtype=np.float64)
        if self.is_identity:
            return v
        return self.variance_scale * v + self.model_error_var_m2

    def covariance(self, cov: ArrayLike, xy: ArrayLike) -> NDArray[np.float64]:
        """``s · cov + τ² K`` for a latent covariance ``cov`` ``(..., n, n)`` (m²) at ``xy`` ``(..., n, 2)``
        (m, map frame); a stack of point sets is one call.

        ``K = exp(−|x_i − x_j| / ℓ)`` (``I`` when ``error_correlation_m`` is None): positive
        semi-definite, so a PSD ``cov`` stays PSD. Its diagonal equals :meth:`variance` of the diagonal.
        """
        c = np.asarray(cov, dtype=np.float64)
        p = np.asarray(xy, dtype=np.float64)
        if c.ndim < 2 or c.shape[-1] != c.shape[-2]:
            raise ValueError(f"covariance must be a square (n, n) matrix (m²), got shape {c.shape}")
        if p.shape != (*c.shape[:-1], 2):
            raise ValueError(f"xy must have shape {(*c.shape[:-1], 2)} (map-frame x, y in m) to match the covariance, "
                             f"got {p.shape}")
        if self.is_identity:
            return c
        out = self.variance_scale * c
        if self.model_error_var_m2 > 0:
            if self.error_correlation_m is None:
                n = c.shape[-1]
                out[..., np.arange(n), np.arange(n)] += self.model_error_var_m2
            else:
                d = np.sqrt(((p[..., :, None, :] - p[..., None, :, :]) ** 2).sum(-1))
                out += self.model_error_var_m2 * np.exp(-d / self.error_correlation_m)
        return out

    def to_json(self) -> dict[str, Any]:
        """The ``metadata["calibration"]`` fields (plain floats; ``error_correlation_m`` may be None)."""
        return {"variance_scale": self.variance_scale, "model_error_var_m2": self.model_error_var_m2,
                "error_correlation_m": self.error_correlation_m}

    @classmethod
    def from_metadata(cls, metadata: Mapping[str, Any]) -> MapCalibration:
        """The calibration in ``metadata["calibration"]``; :data:`IDENTITY` when absent or None.

        Other keys of that dict (e.g. the ``report`` ``auvgp calibrate-map`` writes) are ignored;
        a missing field takes its default. Bad values are a ``ValueError``.
        """
        if not isinstance(metadata, Mapping):
            raise ValueError(f"map metadata must be a mapping, got {type(metadata).__name__}")
        raw = metadata.get("calibration")
        if raw is None:
            return IDENTITY
        if not isinstance(raw, Mapping):
            raise ValueError(f"map metadata 'calibration' must be a dict with variance_scale, model_error_var_m2, "
                             f"error_correlation_m; got {type(raw).__name__}")
        try:
            return cls(variance_scale=raw.get("variance_scale", 1.0),
                       model_error_var_m2=raw.get("model_error_var_m2", 0.0),
                       error_correlation_m=raw.get("error_correlation_m"))
        except ValueError as exc:
            raise ValueError(f"map metadata 'calibration' is invalid: {exc}") from None


IDENTITY = MapCalibration()


# ---------------------------------------------------------------------------- statistics
def _checked(name: str, a: ArrayLike, n: int | None = None) -> NDArray[np.float64]:
    v = np.asarray(a, dtype=np.float64).reshape(-1)
    if n is not None and v.size != n:
        raise ValueError(f"{name} must have {n} entries to match the residuals, got {v.size}")
    return v


def zscores(z_obs: ArrayLike, mean: ArrayLike, var_latent: ArrayLike, noise: float,
            calibration: MapCalibration = IDENTITY) -> NDArray[np.float64]:
    """``(z_obs − μ) / sqrt(calibration.variance(v) + noise)`` per sounding (dimensionless).

    ``z_obs`` (m), ``mean`` μ (m) and the *latent* variance ``var_latent`` (m²) of the same
    length; ``noise`` the map's likelihood noise variance (m²). Non-finite inputs give NaN.
    """
    z = _checked("z_obs", z_obs)
    mu, v = _checked("mean", mean, z.size), _checked("var_latent", var_latent, z.size)
    total = calibration.variance(v) + float(noise)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray((z - mu) / np.sqrt(total), dtype=np.float64)


def coverage_report(z: ArrayLike) -> dict[str, float | int]:
    """``{"n", "z_rms", "z_mean", "within_1sigma", "within_2sigma"}`` of finite z-scores.

    A calibrated Gaussian map gives z_rms 1, within_1sigma 0.683, within_2sigma 0.954.
    No finite z-score is a ``ValueError``.
    """
    a = np.asarray(z, dtype=np.float64).reshape(-1)
    a = a[np.isfinite(a)]
    if a.size == 0:
        raise ValueError("no finite z-scores: the held-out soundings do not overlap the map or are all NaN")
    return {"n": int(a.size), "z_rms": float(np.sqrt(np.mean(a * a))), "z_mean": float(np.mean(a)),
            "within_1sigma": float(np.mean(np.abs(a) <= 1.0)), "within_2sigma": float(np.mean(np.abs(a) <= 2.0))}


def residual_autocorrelation(xy: ArrayLike, residual: ArrayLike, line_id: ArrayLike, *,
                             n_bins: int = 24, max_pairs_per_lag: int = 20000,
                             seed: int = 0) -> dict[str, NDArray[np.float64]]:
    """Empirical autocorrelation of residuals against horizontal distance, within each survey line.

    Points are taken in their given order (survey order: ping, then beam) within each line; pairs
    ``(i, i + o)`` of the same line at geometrically spaced index offsets ``o`` (at most
    ``max_pairs_per_lag`` random pairs per offset) are binned by their distance (m, log-spaced
    bins). → ``{"distance_m", "rho", "pairs"}`` per non-empty bin, with
    ``rho = Σ r_i r_j / Σ (r_i² + r_j²)/2`` (residuals not demeaned: a common offset of a line is
    part of the correlated error). Deterministic under ``seed``.
    """
    p = np.asarray(xy, dtype=np.float64)
    r = _checked("residual", residual)
    lid = np.asarray(line_id).reshape(-1)
    if p.shape != (r.size, 2) or lid.size != r.size:
        raise ValueError(f"xy must be ({r.size}, 2) and line_id ({r.size},) to match the residuals, "
                         f"got {p.shape} and {lid.shape}")
    ok = np.isfinite(r) & np.isfinite(p).all(1)
    p, r, lid = p[ok], r[ok], lid[ok]
    # Stable sort keeps the survey order inside a line.
    order = np.argsort(lid, kind="stable")
    p, r, lid = p[order], r[order], lid[order]
    n = r.size
    rng = np.random.default_rng(seed)
    offsets = np.unique(np.round(np.geomspace(1, max(n // 2, 1), 40)).astype(np.int64))
    ds, prods, sqs = [], [], []
    for o in offsets:  # a few dozen offsets, each vectorised over all pairs
        if o >= n:
            continue
        i = np.arange(n - o)
        if i.size > max_pairs_per_lag:
            i = rng.choice(i, size=max_pairs_per_lag, replace=False)
        j = i + o
        same = lid[i] == lid[j]
        i, j = i[same], j[same]
        ds.append(np.hypot(*(p[i] - p[j]).T))
        prods.append(r[i] * r[j])
        sqs.append(0.5 * (r[i] ** 2 + r[j] ** 2))
    if not ds or sum(d.size for d in ds) == 0:
        raise ValueError("no pairs of held-out soundings on a common line: need at least one line with 2 points")
    d, pr, sq = np.concatenate(ds), np.concatenate(prods), np.concatenate(sqs)
    pos = d > 0
    d, pr, sq = d[pos], pr[pos], sq[pos]
    if d.size == 0:
        raise ValueError("all pairs of held-out soundings are at the same position: no autocorrelation")
    edges = np.geomspace(d.min(), d.max() * (1 + 1e-9), int(n_bins) + 1)
    b = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, int(n_bins) - 1)
    cnt = np.bincount(b, minlength=n_bins).astype(np.float64)
    num = np.bincount(b, weights=pr, minlength=n_bins)
    den = np.bincount(b, weights=sq, minlength=n_bins)
    dmean = np.bincount(b, weights=d, minlength=n_bins)
    keep = (cnt > 0) & (den > 0)
    return {"distance_m": dmean[keep] / cnt[keep], "rho": num[keep] / den[keep], "pairs": cnt[keep]}


def fit_correlation_length(distance_m: ArrayLike, rho: ArrayLike, pairs: ArrayLike) -> tuple[float, float]:
    """Fit ``rho(d) ≈ a · exp(−d / ℓ)`` (pair-count weighted least squares) → ``(ℓ (m), a)``.

    ``a`` in (0, 1] is the correlated fraction of the residual variance (the rest is white,
    e.g. sounding noise). Bins with fewer than 10 pairs are ignored.
    """
    d, rh, w = (np.asarray(v, dtype=np.float64).reshape(-1) for v in (distance_m, rho, pairs))
    ok = (w >= 10) & np.isfinite(rh) & (d > 0)
    if ok.sum() < 2:
        raise ValueError("too few populated distance bins to fit a correlation length (need held-out lines with "
                         "more soundings)")
    d, rh, w = d[ok], rh[ok], w[ok]
    lo, hi = float(d.min()) / 10.0, float(d.max()) * 100.0

    def model(dd: NDArray[np.float64], log_ell: float, a: float) -> NDArray[np.float64]:
        return a * np.exp(-dd / np.exp(log_ell))

    a0 = float(np.clip(rh[0], 0.05, 1.0))
    cross = d[rh < a0 / math.e]
    ell0 = float(cross[0]) if cross.size else float(d.max())
    try:
        (log_ell, a), _ = scipy.optimize.curve_fit(
            model, d, rh, p0=(math.log(np.clip(ell0, lo, hi)), a0), sigma=1.0 / np.sqrt(w),
            bounds=((math.log(lo), 1e-6), (math.log(hi), 1.0)), maxfev=2000)
    except (RuntimeError, ValueError):  # no convergence: the crossing estimate
        return float(np.clip(ell0, lo, hi)), a0
    return float(math.exp(log_ell)), float(a)


def _nll(r2: NDArray[np.float64], v: NDArray[np.float64], noise: float, s: float, tau2: float) -> float:
    total = s * v + tau2 + noise
    return float(0.5 * np.sum(np.log(total) + r2 / total))


def _fit_scale(r2: NDArray[np.float64], v: NDArray[np.float64], noise: float, tau2: float) -> float:
    """ML variance scale s >= 0 for a fixed τ² (1-D, bounded; log-spaced bracket)."""
    res = scipy.optimize.minimize_scalar(lambda ls: _nll(r2, v, noise, math.exp(ls), tau2),
                                         bounds=(math.log(1e-6), math.log(_MAX_SCALE)), method="bounded",
                                         options={"xatol": 1e-6})
    return float(math.exp(res.x))


def fit_calibration(
    z_obs: ArrayLike, mean: ArrayLike, var_latent: ArrayLike, noise: float, *,
    xy: ArrayLike | None = None, line_id: ArrayLike | None = None,
    model_error: Literal["auto", "none", "white", "correlated"] = "auto",
) -> tuple[MapCalibration, dict[str, Any]]:
    """Fit a :class:`MapCalibration` on held-out soundings → ``(calibration, info)``.

    ``s`` (and ``τ²``) maximise the independent-Gaussian likelihood of the residuals
    ``z_obs − μ ~ N(0, s v + τ² + noise)``. ``model_error``: ``"none"`` fits ``s`` only;
    ``"white"``/``"correlated"`` fit ``s`` and ``τ²``; ``"auto"`` keeps ``τ²`` when it lowers the
    AIC. With ``τ² > 0`` and ``"correlated"`` or ``"auto"``, ``ℓ`` is fitted to the empirical
    autocorrelation of the residuals along the held-out lines (needs ``xy`` and ``line_id``;
    :func:`residual_autocorrelation`, :func:`fit_correlation_length`).

    ``info``: ``before``/``after`` coverage reports, the negative log-likelihoods, AICs, and the
    autocorrelation fit. Empty or non-finite data is a ``ValueError``.
    """
    if model_error not in MODEL_ERRORS:
        raise ValueError(f"model_error must be one of {MODEL_ERRORS}, got {model_error!r}")
    z = _checked("z_obs", z_obs)
    mu, v = _checked("mean", mean, z.size), _checked("var_latent", var_latent, z.size)
    nz = float(noise)
    if not (math.isfinite(nz) and nz >= 0):
        raise ValueError(f"noise must be a finite variance >= 0 (m²), got {noise}")
    ok = np.isfinite(z) & np.isfinite(mu) & np.isfinite(v)
    if not ok.any():
        raise ValueError("no finite held-out soundings to calibrate on (empty overlap with the map, or all NaN)")
    if (v[ok] < 0).any():
        raise ValueError("var_latent must be >= 0 (m²)")
    r2 = (z[ok] - mu[ok]) ** 2
    vv = v[ok]
    if nz == 0 and np.all(vv == 0):
        raise ValueError("the map has zero latent variance and zero noise: nothing to scale")
    before = coverage_report(zscores(z, mu, v, nz))
    s1 = _fit_scale(r2, vv, nz, 0.0)
    nll1 = _nll(r2, vv, nz, s1, 0.0)
    info: dict[str, Any] = {"before": before, "n": int(ok.sum()), "model_error": model_error,
                            "fits": {"scale_only": {"variance_scale": s1, "nll": nll1, "aic": 2 * 1 + 2 * nll1}}}
    cal = MapCalibration(variance_scale=s1)
    if model_error != "none":
        r2m = float(np.mean(r2))
        res = scipy.optimize.minimize(
            lambda p: _nll(r2, vv, nz, math.exp(p[0]), math.exp(p[1])),
            x0=np.array([math.log(max(s1 * 0.5, 1e-6)), math.log(max(0.5 * r2m, 1e-8))]),
            method="Nelder-Mead", options={"xatol": 1e-5, "fatol": 1e-6, "maxiter": 2000})
        s2, t2 = float(math.exp(res.x[0])), float(math.exp(res.x[1]))
        nll2 = _nll(r2, vv, nz, s2, t2)
        info["fits"]["scale_and_tau2"] = {"variance_scale": s2, "model_error_var_m2": t2, "nll": nll2,
                                          "aic": 2 * 2 + 2 * nll2}
        if model_error != "auto" or 2 * 2 + 2 * nll2 < 2 * 1 + 2 * nll1:
            ell = None
            if model_error in ("auto", "correlated"):
                if xy is None or line_id is None:
                    if model_error == "correlated":
                        raise ValueError("model_error='correlated' needs xy and line_id of the held-out soundings")
                else:
                    ac = residual_autocorrelation(np.asarray(xy, dtype=np.float64)[ok],
                                                  (z[ok] - mu[ok]), np.asarray(line_id).reshape(-1)[ok])
                    ell, amp = fit_correlation_length(ac["distance_m"], ac["rho"], ac["pairs"])
                    info["autocorrelation"] = {"distance_m": ac["distance_m"].tolist(), "rho": ac["rho"].tolist(),
                                               "pairs": ac["pairs"].tolist(), "correlation_m": ell,
                                               "correlated_fraction": amp}
            cal = MapCalibration(variance_scale=s2, model_error_var_m2=t2, error_correlation_m=ell)
    info["after"] = coverage_report(zscores(z, mu, v, nz, cal))
    info["calibration"] = cal.to_json()
    return cal, info


def with_error_scale(predictor: Any, factor: float) -> Any:
    """A shallow copy of ``predictor`` whose map error (calibrated variance and covariance) is
    ``factor`` times the original's; ``predictor`` itself is unchanged. ``factor == 1`` returns it.

    For a filter that flies where the map's calibration did not look: a calibration fitted on held-out
    survey *lines* measures the map's error where it was surveyed, and over unsurveyed terrain the
    error is larger (docs/particle-filter.md, "map error scale"). The means, grids and caches are
    shared with the original (nothing is recomputed). ``predictor`` must carry a ``calibration``
    (:class:`MapCalibration`: the compiled and raster predictors of an SVGP map); its
    ``covariance_source``, when it has one, gets the same scaled calibration.
    """
    k = float(factor)
    if k == 1.0:
        return predictor
    cal = getattr(predictor, "calibration", None)
    if not isinstance(cal, MapCalibration):
        raise ValueError(f"a map error scale needs a predictor that carries a map calibration (an SVGP map's "
                         f"'compiled' or 'raster' predictor); {type(predictor).__name__} has none: use "
                         f"map_error_scale=1")
    out = copy.copy(predictor)
    try:
        out.calibration = cal.scaled(k)
    except AttributeError:  # e.g. an SVGPMap, whose calibration is its file's metadata
        raise ValueError(f"a map error scale needs a predictor whose calibration can be set; build a 'compiled' or "
                         f"'raster' predictor of this {type(predictor).__name__} (maps.predictor.make_predictor)") from None
    src = getattr(predictor, "covariance_source", None)
    if src is not None:
        src_cal = getattr(src, "calibration", None)
        src_copy = copy.copy(src)
        src_copy.calibration = (src_cal if isinstance(src_cal, MapCalibration) else cal).scaled(k)
        out.covariance_source = src_copy
    return out
