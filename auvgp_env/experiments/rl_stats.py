"""Statistics of the RL tables: paired differences with 95 % CIs, IQM with bootstrap CIs.

* Paired difference of two policies over the same episodes: mean of ``a_i - b_i`` with the
  Student-t 95 % half-width (``maps.metrics.mean_ci95``) and the paired t-test's two-sided p.
* IQM (interquartile mean, Agarwal et al. 2021, the rliable statistic): the mean of the middle
  50 % of the values (``scipy.stats.trim_mean(x, 0.25)``), with a percentile bootstrap 95 % CI
  over episodes (``n_boot`` resamples, seeded, vectorised).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats

from maps.metrics import mean_ci95

__all__ = ["iqm", "iqm_bootstrap_ci", "paired_difference"]


def _finite(values: ArrayLike, what: str) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0 or not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be a non-empty array of finite values, got {v.size} values")
    return v


def iqm(values: ArrayLike) -> float:
    """Interquartile mean: the mean of the values between the 25th and 75th percentile (trimmed 25 % each side)."""
    return float(stats.trim_mean(_finite(values, "values"), 0.25))


def iqm_bootstrap_ci(values: ArrayLike, n_boot: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """``(iqm, low, high)``: the IQM and its percentile-bootstrap 95 % interval (resampling episodes)."""
    v = _finite(values, "values")
    if n_boot < 1:
        raise ValueError(f"n_boot must be >= 1, got {n_boot}")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, v.size, size=(int(n_boot), v.size))
    boots = stats.trim_mean(v[idx], 0.25, axis=1)
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return iqm(v), float(lo), float(hi)


def paired_difference(a: ArrayLike, b: ArrayLike) -> dict[str, float]:
    """Mean of ``a - b`` over paired episodes, its 95 % half-width and the paired t-test's p (NaN for n < 2)."""
    x, y = _finite(a, "a"), _finite(b, "b")
    if x.shape != y.shape:
        raise ValueError(f"paired values need the same episodes: {x.size} against {y.size}")
    d = x - y
    mean, half = mean_ci95(d)
    if d.size < 2:
        p = float("nan")
    elif np.all(d == d[0]):
        p = 1.0 if d[0] == 0 else 0.0  # no spread: the t statistic is 0/0 or ±inf
    else:
        p = float(stats.ttest_rel(x, y).pvalue)
    return {"mean": mean, "half_width": half, "p": p, "n": float(d.size)}
