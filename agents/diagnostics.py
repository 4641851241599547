"""``FilterDiagnostics``: the particle filter's counters and last-update statistics.

Kept apart from :mod:`agents.particle_filter` so that consumers of the numbers (the FilterTuning
observation, ``run_localization``'s summary) need not know the filter's internals.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np
from numpy.typing import NDArray

__all__ = ["FilterDiagnostics"]


@dataclass
class FilterDiagnostics:
    """Counters and last-update statistics (all finite; 0 before the first update).

    Attributes:
        n_steps: calls to :meth:`ParticleFilter.step`/``predict``.
        n_updates: successful measurement updates.
        n_predict_only: steps whose ping had no valid beam (no update attempted).
        n_failed_updates: updates skipped because no particle explained the ping or it was off
            the map (all kinds of ``last_failure``).
        n_offmap_updates: failed updates whose ping the map could only answer with its prior
            (``last_failure`` 3; included in ``n_failed_updates``).
        n_respreads: re-spreads after ``respread_after`` consecutive failures.
        n_resamples: resampling events.
        consecutive_failures: current run of failed updates towards the next re-spread (kinds 1
            and 2; reset by a re-spread or a successful update).
        failures_since_success: failed updates of any kind since the last successful one.
        lost: 1 while the filter is lost (``lost_after`` failures in a row; dead-reckoning
            fallback until an update succeeds), else 0.
        n_lost: times the filter became lost.
        n_lost_steps: predict steps taken while lost.
        last_update_ok: 1 if the last ping was used, 0 otherwise.
        last_ess: ESS after the last update (before resampling), particles.
        last_log_likelihood: log marginal likelihood ``log sum_j w_j p(ping | r_j)`` of the last
            successful update (nats).
        total_log_likelihood: sum of those over the run (nats).
        last_n_beams: beams used in the last update.
        innovation_mean: posterior-weighted mean of beam residuals z_meas - mu (m).
        innovation_std: posterior-weighted std of the beam residuals (m).
        normalized_innovation_rms: posterior-weighted RMS of residual / sqrt(total variance);
            about 1 when the filter and the noise model are consistent.
        mean_map_variance: posterior-weighted mean map variance at the beams (m²).
        last_failure: 0 none, 1 no finite likelihood (NaN map answers), 2 gate exceeded,
            3 off the map (more than ``offmap_threshold`` of the beams outside the map extent).
        last_offmap_fraction: prior-weighted fraction of the last ping's particle-beam points
            outside the map extent (0 for a measurement model that does not report it).
        n_progressive_stages: extra stages of progressive updates (``FilterConfig.progressive_ess``),
            each a regularised resampling and a new likelihood evaluation.
    """

    n_steps: int = 0
    n_updates: int = 0
    n_predict_only: int = 0
    n_failed_updates: int = 0
    n_respreads: int = 0
    n_resamples: int = 0
    consecutive_failures: int = 0
    last_update_ok: int = 0
    last_ess: float = 0.0
    last_log_likelihood: float = 0.0
    total_log_likelihood: float = 0.0
    last_n_beams: int = 0
    innovation_mean: float = 0.0
    innovation_std: float = 0.0
    normalized_innovation_rms: float = 0.0
    mean_map_variance: float = 0.0
    last_failure: int = 0
    n_offmap_updates: int = 0
    failures_since_success: int = 0
    lost: int = 0
    n_lost: int = 0
    n_lost_steps: int = 0
    last_offmap_fraction: float = 0.0
    n_progressive_stages: int = 0

    def as_dict(self) -> dict[str, float]:
        """Plain dict of every field."""
        return asdict(self)

    def as_array(self) -> NDArray[np.float64]:
        """All fields as a float64 vector in declaration order (see :meth:`field_names`)."""
        return np.array([float(getattr(self, f.name)) for f in fields(self)], dtype=np.float64)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names matching :meth:`as_array`."""
        return tuple(f.name for f in fields(cls))
