"""``FilterConfig``: the static settings of :class:`agents.particle_filter.ParticleFilter`, validated,
and the filter's memory estimate (``filter_nbytes``, ``check_filter_memory``).

Kept apart from the filter so that the failure-handling settings (gate, re-spread bounds, off-map
threshold, lost state; described in :mod:`agents.particle_filter`) and their checks read in one place.
``agents.particle_filter`` re-exports all three.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from agents.resampling import get_resampler
from auvgp_env.limits import check_memory

__all__ = ["FilterConfig", "check_filter_memory", "filter_nbytes"]


@dataclass
class FilterConfig:
    """Static settings of :class:`ParticleFilter` (the runtime knobs start from these).

    Attributes:
        n_particles: J.
        resampler: ``residual`` (paper), ``systematic``, ``stratified`` or ``multinomial``.
        ess_threshold: resample when ESS < ``ess_threshold * J`` (fraction in (0, 1]).
        process_noise_scale: multiplies the motion model's process-noise std (>= 0).
        measurement_noise_inflation: multiplies ``Q_z`` (> 0).
        roughening_scale: K of Gordon's roughening, std ``K * range * J**(-1/3)`` on x, y, yaw
            after each resampling (0 = off).
        gate_sigma: an update fails when even the best particle's RMS normalised innovation
            (residual / sqrt(total variance), over the beams) exceeds this: a garbage ping or a
            filter that has lost the vehicle. ``inf`` disables the gate.
        respread_after: re-spread after this many consecutive failed updates (0 = never).
        respread_inflation: std multiplier of the estimate's covariance for the re-spread.
        respread_min_std: ``(3,)`` floor of the re-spread std on x, y (m) and yaw (rad).
        respread_max_std: ``(3,)`` cap of the re-spread std on x, y (m) and yaw (rad); with the
            floor it bounds every re-spread, so re-spreads do not compound.
        extent_margin_m: with a measurement model that knows its map ``extent``, re-spread
            particles (and the estimate they are drawn around) are kept inside the extent ±
            this margin (m).
        offmap_threshold: an update fails as off-map when the prior-weighted fraction of
            particle-beam points outside the map extent exceeds this fraction in [0, 1).
        lost_after: the filter reports lost after this many failed updates in a row and falls
            back to dead reckoning until an update succeeds (0 = never).
        progressive_ess: progressive (tempered) updates: when one ping would leave an ESS below
            ``progressive_ess * J``, it is applied in stages, each the largest fraction of the
            log-likelihood that keeps the ESS there, with a regularised resampling (Gaussian jitter
            of the cloud's own spread) and a new likelihood evaluation between stages; 0 = off
            (the paper's single update). Guards against collapsing on the nearest particle when
            the likelihood is much narrower than the cloud (a first ping, an exact map).
        progressive_max_stages: at most this many stages per ping (the last takes what is left).
    """

    n_particles: int = 100
    resampler: str = "residual"
    ess_threshold: float = 0.5
    process_noise_scale: float = 1.0
    measurement_noise_inflation: float = 1.0
    roughening_scale: float = 0.0
    gate_sigma: float = 10.0
    respread_after: int = 5
    respread_inflation: float = 3.0
    respread_min_std: tuple[float, float, float] = (5.0, 5.0, 0.05)
    respread_max_std: tuple[float, float, float] = (50.0, 50.0, 0.5)
    extent_margin_m: float = 50.0
    offmap_threshold: float = 0.5
    lost_after: int = 20
    progressive_ess: float = 0.0
    progressive_max_stages: int = 6

    def __post_init__(self) -> None:
        if int(self.n_particles) < 1:
            raise ValueError(f"n_particles must be >= 1, got {self.n_particles}")
        self.n_particles = int(self.n_particles)
        get_resampler(self.resampler)
        if not np.isfinite(self.gate_sigma) and self.gate_sigma != np.inf or self.gate_sigma <= 0:
            raise ValueError(f"gate_sigma must be > 0 (or inf to disable), got {self.gate_sigma}")
        if int(self.respread_after) < 0:
            raise ValueError(f"respread_after must be >= 0 (0 disables re-spreading), got {self.respread_after}")
        if not np.isfinite(self.respread_inflation) or self.respread_inflation <= 0:
            raise ValueError(f"respread_inflation must be finite and > 0, got {self.respread_inflation}")
        self.respread_min_std = _three_stds("respread_min_std", self.respread_min_std, 0.0)
        self.respread_max_std = _three_stds("respread_max_std", self.respread_max_std, 1e-12)
        if any(lo > hi for lo, hi in zip(self.respread_min_std, self.respread_max_std)):
            raise ValueError(f"respread_max_std {self.respread_max_std} must be >= respread_min_std "
                             f"{self.respread_min_std} on every axis (x m, y m, yaw rad)")
        mg = float(self.extent_margin_m)
        if not np.isfinite(mg) or mg < 0:
            raise ValueError(f"extent_margin_m must be a finite distance >= 0 (m), got {self.extent_margin_m}")
        self.extent_margin_m = mg
        ot = float(self.offmap_threshold)
        if not 0.0 <= ot < 1.0:
            raise ValueError(f"offmap_threshold must be a fraction of the beams in [0, 1), got {self.offmap_threshold}")
        self.offmap_threshold = ot
        if int(self.lost_after) < 0:
            raise ValueError(f"lost_after must be >= 0 failed updates (0 = never lost), got {self.lost_after}")
        self.lost_after = int(self.lost_after)
        pe = float(self.progressive_ess)
        if not 0.0 <= pe < 1.0:
            raise ValueError(f"progressive_ess must be a fraction in [0, 1) of the particles (0 = off), got {pe}")
        self.progressive_ess = pe
        if int(self.progressive_max_stages) < 1:
            raise ValueError(f"progressive_max_stages must be >= 1, got {self.progressive_max_stages}")
        self.progressive_max_stages = int(self.progressive_max_stages)


def _three_stds(name: str, value: ArrayLike, lo: float) -> tuple[float, float, float]:
    """``value`` as 3 finite stds >= ``lo`` (x m, y m, yaw rad), else a ValueError naming ``name``."""
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.any(a < lo):
        bound = "> 0" if lo > 0 else ">= 0"
        raise ValueError(f"{name} needs 3 finite stds {bound} (x m, y m, yaw rad), got {value!r}")
    return (float(a[0]), float(a[1]), float(a[2]))


# Peak bytes per (particle, beam) pair of one update: 162 measured with tracemalloc for the
# Gaussian likelihood on a grid map (georeferenced beams, xy, map mean/variance, residuals and
# their temporaries); 256 leaves room for the robust likelihoods. Per particle: the (J, 6) state,
# its proposal and resampling copies and the weights, about 8 x 6 float64.
_PAIR_BYTES = 256
_PARTICLE_BYTES = 8 * 6 * 8


def filter_nbytes(n_particles: float, n_beams: float, n_inducing: float = 0) -> float:
    """Estimated peak memory (bytes) of a filter step with J particles and B beams per update.

    ``n_inducing`` S > 0 adds the exact SVGP predictor's ``(J B, S)`` kernel block (float64, x 3).
    A float, so absurd requests are estimated rather than overflowed.
    """
    J, B, S = float(n_particles), float(n_beams), float(n_inducing)
    return J * _PARTICLE_BYTES + J * B * (_PAIR_BYTES + 3 * 8 * S)


def check_filter_memory(n_particles: float, n_beams: float, n_inducing: float = 0, limit: int | str | None = None,
                        flag: str = "--max-memory") -> None:
    """Refuse (``ResourceLimitError``) a filter whose step would exceed the memory limit (:mod:`auvgp_env.limits`)."""
    check_memory(filter_nbytes(n_particles, n_beams, n_inducing),
                 f"a particle filter of {n_particles:g} particles x {n_beams:g} beams per update", limit, flag)
