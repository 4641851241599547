"""``BatchedParticleFilter``: E independent SVGP particle filters stepped as one array program.

The vector environments (``auvgp_env.envs.*_vector``) run one filter per environment. Stepping E
:class:`agents.particle_filter.ParticleFilter` objects one after the other costs E times the
filter's Python overhead (a few hundred numpy calls per step); here every per-filter array gains a
leading E axis, so one step is one georeferencing of the ``(E, J, n)`` beam points, one map query,
one batched whitening and one log-sum-exp per row::

    bpf = BatchedParticleFilter([f0, f1, ...])   # E ParticleFilters: same predictor, config, models
    bpf.load(k)                                 # row k <- filters[k] (e.g. after its reset)
    bpf.predict(odometry (E, 6), dt (E,), depth_attitude (E, 3))
    used = bpf.update(beams (E, B, 3), valid (E, B))

**The same filters.** Row k evolves as ``filters[k]`` would under the same calls: its random draws
come from ``filters[k].rng`` in the same order and shapes (a loop over the rows draws them; the
arithmetic is batched), the resampling is :func:`agents.resampling.resample_rows` (row k equals
the single resampler exactly), and the correlated likelihood keeps, per row, the single model's
cache of the reference correlation, its along-track state and its tempering. Results agree with
the single filter to rounding (≤ 1e-9 is tested; batched ``matmul``/``einsum`` may sum in a
different order than the single filter's ``dot``).

**The common path is batched; the rare ones are delegated.** A row whose ping is not the common
case -- invalid or NaN beams (a beam set of its own), a map answer that is not finite, a failed
update (off the map, gated, nothing explains the ping) --
is written back into ``filters[k]``, updated there by :meth:`ParticleFilter.update` itself and read
back. Progressive updates are batched too (the same stages, bisection and regularised
resampling per row); a row whose re-evaluated ping turns non-finite mid-way is restored
(particles, weights, counters, generator state) and delegated. Those steps cost what a single filter costs, and they are counted in
``n_delegated_updates``. On the bundled maps with the baseline knobs no step of 1,200 needed it.
Measurement models other than the paper's Gaussian (:class:`~agents.measurement_model.GPMeasurementModel`
with ``beam_likelihood="gaussian"``) and the shared correlated one
(:class:`~agents.correlated_measurement_model.CorrelatedGPMeasurementModel`) are always delegated.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import solve_triangular

from agents import batched_kernels
from agents.correlated_measurement_model import CorrelatedGPMeasurementModel, _safe_cholesky
from agents.diagnostics import FilterDiagnostics
from agents.measurement_model import GPMeasurementModel, select_beams
from agents.motion_model import OdometryMotionModel
from agents.particle_filter import ESTIMATED_DOFS, ParticleFilter, _sqrt_psd
from agents.resampling import resample_rows
from auvgp_env.sim.dead_reckoning import propagate_poses
from auvgp_env.sim.geometry import rotation_matrix, wrap_angle
from auvgp_env.sim.se3 import so3_exp
from maps.raster import RasterPredictor

__all__ = ["BatchedDiagnostics", "BatchedParticleFilter", "batched_weighted_mean", "batched_weighted_covariance"]

_LOG_2PI = float(np.log(2.0 * np.pi))
_KNOBS = ("process_noise_scale", "measurement_noise_inflation", "ess_threshold", "roughening_scale")
_DIAG_FIELDS = tuple(f.name for f in fields(FilterDiagnostics))
_INT_FIELDS = frozenset(f.name for f in fields(FilterDiagnostics) if f.type in (int, "int"))


def batched_weighted_mean(particles: NDArray[np.float64], weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row-wise ``agents.particle_filter.weighted_mean_pose``: ``(E, 6)`` of ``(E, J, 6)`` poses and
    ``(E, J)`` weights (linear for x, y, z; circular for the angles, rad)."""
    w = weights / weights.sum(axis=1, keepdims=True)
    m = np.einsum("ej,ejk->ek", w, particles)
    ang = particles[..., 3:6]
    m[:, 3:6] = np.arctan2(np.einsum("ej,ejk->ek", w, np.sin(ang)), np.einsum("ej,ejk->ek", w, np.cos(ang)))
    return m


def batched_weighted_covariance(particles: NDArray[np.float64], weights: NDArray[np.float64],
                                mean: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row-wise ``weighted_covariance``: ``(E, 6, 6)``, angle deviations wrapped to ``[-pi, pi)``."""
    w = weights / weights.sum(axis=1, keepdims=True)
    d = particles - mean[:, None, :]
    d[..., 3:6] = wrap_angle(d[..., 3:6])
    return np.einsum("ej,eja,ejb->eab", w, d, d)


def _row_logsumexp(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``particle_filter._logsumexp`` of every row of ``(R, J)`` (``-inf`` rows stay ``-inf``)."""
    m = np.max(a, axis=1)
    ok = np.isfinite(m)
    safe = np.where(ok, m, 0.0)
    with np.errstate(divide="ignore"):
        out = safe + np.log(np.sum(np.exp(a - safe[:, None]), axis=1))
    return np.where(ok, out, m)


class BatchedDiagnostics:
    """:class:`agents.diagnostics.FilterDiagnostics`' fields as ``(E,)`` arrays (int64 or float64).

    ``row(k)`` is row k as a ``FilterDiagnostics``; ``set_row(k, d)`` writes one back.
    """

    def __init__(self, n: int) -> None:
        for name in _DIAG_FIELDS:
            setattr(self, name, np.zeros(n, dtype=np.int64 if name in _INT_FIELDS else np.float64))

    def __getattr__(self, name: str) -> NDArray[Any]:  # typed access for mypy; fields are set in __init__
        raise AttributeError(name)

    def row(self, k: int) -> FilterDiagnostics:
        """Row ``k`` as a :class:`FilterDiagnostics` (Python ints and floats)."""
        values: dict[str, Any] = {n: (int if n in _INT_FIELDS else float)(getattr(self, n)[k]) for n in _DIAG_FIELDS}
        return FilterDiagnostics(**values)

    def set_row(self, k: int, d: FilterDiagnostics) -> None:
        """Write ``d`` into row ``k``."""
        for n in _DIAG_FIELDS:
            getattr(self, n)[k] = getattr(d, n)


class BatchedParticleFilter:
    """E particle filters of the same make, stepped together (module docstring).

    Args:
        filters: the E :class:`ParticleFilter` objects (built alike: the same ``FilterConfig``,
            an :class:`OdometryMotionModel` with the same noise, measurement models of the same
            class and settings over the same predictor). They stay the owners of each row's random
            generator and are the delegates for the rare paths; call :meth:`load` after resetting one.

    Knobs are ``(E,)`` arrays (``process_noise_scale``, ``measurement_noise_inflation``,
    ``ess_threshold``, ``roughening_scale``), set with :meth:`set_knobs`.
    """

    def __init__(self, filters: Sequence[ParticleFilter]) -> None:
        self.filters = list(filters)
        if not self.filters:
            raise ValueError("BatchedParticleFilter needs at least one ParticleFilter")
        f0 = self.filters[0]
        for f in self.filters[1:]:
            if f.config != f0.config or type(f.measurement_model) is not type(f0.measurement_model) \
                    or getattr(f.measurement_model, "predictor", None) is not getattr(f0.measurement_model, "predictor", None):
                raise ValueError("every filter of a BatchedParticleFilter needs the same FilterConfig and the same "
                                 "kind of measurement model over the same predictor (build them with one factory)")
        E, J = len(self.filters), f0.n_particles
        self.n_envs, self.n_particles, self.config = E, J, f0.config
        self.particles = np.zeros((E, J, 6))
        self.log_weights = np.full((E, J), -np.log(J))
        knob = lambda name: np.array([getattr(f, name) for f in self.filters], dtype=np.float64)  # noqa: E731
        self.process_noise_scale = knob("process_noise_scale")
        self.measurement_noise_inflation = knob("measurement_noise_inflation")
        self.ess_threshold = knob("ess_threshold")
        self.roughening_scale = knob("roughening_scale")
        self.diagnostics = BatchedDiagnostics(E)
        self.rngs: list[np.random.Generator] = [f.rng for f in self.filters]
        self.n_delegated_updates = np.zeros(E, dtype=np.int64)
        mm, mo = f0.measurement_model, f0.motion_model
        self._batched_motion = type(mo) is OdometryMotionModel and all(
            np.array_equal(f.motion_model.process_noise_std, mo.process_noise_std)  # type: ignore[attr-defined]
            and np.array_equal(f.motion_model.attitude_noise_std, mo.attitude_noise_std)  # type: ignore[attr-defined]
            for f in self.filters)
        self._correlated = isinstance(mm, CorrelatedGPMeasurementModel) and mm.form == "shared"
        self._paper = (type(mm) is GPMeasurementModel and mm.beam_likelihood == "gaussian"
                       and mm.depth_bias_std == 0.0)
        self._resampler = f0.resampler
        # The compiled kernels (numba, the ``fast`` extra) where they apply; ``use_kernels=False``
        # forces the numpy path (the same results, ~8x slower at E = 64).
        self.use_kernels = batched_kernels.HAVE_NUMBA
        self._raster = type(getattr(mm, "predictor", None)) is RasterPredictor
        self._cache: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        if self._correlated:
            self._init_correlated_state(E)
        for k in range(E):
            self.load(k)

    # ------------------------------------------------------------------ rows <-> filters
    def _init_correlated_state(self, E: int) -> None:
        self._has_last = np.zeros(E, dtype=bool)
        self._last_xy = np.zeros((E, 2))
        self._probe_m = np.ones(E)
        self._rho_probe = np.zeros(E)
        self._corr_share = np.zeros(E)
        self._last_temper = np.ones(E)
        self._n_builds = np.zeros(E, dtype=np.int64)
        self._cache_ok = np.zeros(E, dtype=bool)  # row holds a cache for the common beam set
        self._cache_white = np.full(E, np.nan)
        self._cache_ref = np.zeros((E, 6))
        self._cache_idx: tuple[int, ...] = ()
        self._L = self._inv_T = self._big = np.zeros((E, 0, 0))
        self._sd_ref = np.zeros((E, 0))
        self._hld_D = np.zeros(E)
        self._hld_C = np.zeros(E)

    def _ensure_cache_size(self, idx: tuple[int, ...]) -> None:
        """Size the per-row caches for the fast path's beam set ``idx``. A row whose truth is its
        model's own cache (``_cache_ok`` False) brings it in when it is for ``idx``; a row that held
        a batch cache for another beam set loses it, as the single model would rebuild."""
        if idx == self._cache_idx:
            return
        n, E, m = len(idx), self.n_envs, len(idx) + len(range(0, len(idx), 4))
        held_by_model = ~self._cache_ok
        self._cache_idx = idx
        self._L, self._inv_T = np.zeros((E, n, n)), np.zeros((E, n, n))
        self._sd_ref, self._big = np.ones((E, n)), np.zeros((E, m, m))
        self._cache_ok[:] = False
        for k in np.flatnonzero(held_by_model):
            self._load_cache(int(k), self.filters[k].measurement_model)  # type: ignore[arg-type]

    def load(self, k: int) -> None:
        """Copy ``filters[k]``'s state (particles, weights, knobs, counters, generator and the
        correlated model's track state) into row ``k``: call it after resetting that filter."""
        f = self.filters[k]
        self.particles[k] = f._particles
        self.log_weights[k] = f._logw
        for name in _KNOBS:
            getattr(self, name)[k] = getattr(f, name)
        self.diagnostics.set_row(k, f.diagnostics)
        self.rngs[k] = f.rng
        self._cache = None
        if self._correlated:
            self._load_model(k, f.measurement_model)  # type: ignore[arg-type]

    def _load_model(self, k: int, mm: CorrelatedGPMeasurementModel) -> None:
        self._has_last[k] = mm._last_xy is not None
        if mm._last_xy is not None:
            self._last_xy[k] = mm._last_xy
        self._probe_m[k], self._rho_probe[k], self._corr_share[k] = mm._probe_m, mm._rho_probe, mm._corr_share
        self._last_temper[k], self._n_builds[k] = mm.last_temper, mm.n_covariance_builds
        self._load_cache(k, mm)

    def _load_cache(self, k: int, mm: CorrelatedGPMeasurementModel) -> None:
        """Row ``k``'s reference correlation from its model, if that cache is for the batch's beam set
        (else the model keeps it: ``sync`` leaves a model cache alone where ``_cache_ok`` is False)."""
        key: Any = mm._chol_key
        self._cache_ok[k] = False
        if key is None or mm._chol_C is None or mm._big is None or tuple(key[0][0]) != self._cache_idx:
            return
        self._cache_ok[k] = True
        self._cache_white[k] = key[0][1]
        self._cache_ref[k] = np.asarray(key[1])
        self._L[k], self._inv_T[k], self._sd_ref[k] = mm._chol_C, mm._chol_inv_T, mm._sd_ref
        self._hld_D[k], self._hld_C[k] = mm._half_logdet_D, mm._half_logdet_C
        self._big[k] = mm._big

    def sync(self, k: int) -> ParticleFilter:
        """Write row ``k`` back into ``filters[k]`` (state, knobs, counters, model state) and return it."""
        f = self.filters[k]
        f._set(self.particles[k].copy(), self.log_weights[k].copy())
        for name in _KNOBS:
            setattr(f, name, float(getattr(self, name)[k]))
        f.diagnostics = self.diagnostics.row(k)
        f.rng = self.rngs[k]
        if self._correlated:
            mm: CorrelatedGPMeasurementModel = f.measurement_model  # type: ignore[assignment]
            mm._last_xy = self._last_xy[k].copy() if self._has_last[k] else None
            mm._probe_m, mm._rho_probe = float(self._probe_m[k]), float(self._rho_probe[k])
            mm._corr_share, mm.last_temper = float(self._corr_share[k]), float(self._last_temper[k])
            mm.n_covariance_builds = int(self._n_builds[k])
            if self._cache_ok[k]:  # else the model's own cache (another beam set, or none) is the right one
                mm._chol_key = ((self._cache_idx, float(self._cache_white[k])), self._cache_ref[k].copy())
                mm._chol_C, mm._chol_inv_T = self._L[k].copy(), self._inv_T[k].copy()
                mm._sd_ref = self._sd_ref[k].copy()
                mm._half_logdet_D, mm._half_logdet_C = float(self._hld_D[k]), float(self._hld_C[k])
                mm._big = self._big[k].copy()
        return f

    def set_knobs(self, rows: NDArray[np.bool_] | None = None, **knobs: ArrayLike) -> None:
        """Set knob arrays (``(E,)`` or broadcastable) on ``rows`` (all by default); validated like
        :class:`ParticleFilter`'s setters (ValueError naming the knob and the bad rows)."""
        sel = slice(None) if rows is None else np.asarray(rows, dtype=bool)
        for name, value in knobs.items():
            if name not in _KNOBS:
                raise ValueError(f"unknown knob {name!r}; the knobs are {list(_KNOBS)}")
            arr = getattr(self, name)
            v = np.broadcast_to(np.asarray(value, dtype=np.float64), arr.shape)[sel]
            bad = ~np.isfinite(v) | (v < 0)
            if name == "measurement_noise_inflation":
                bad |= v <= 0
            if name == "ess_threshold":
                bad = ~((v > 0) & (v <= 1))
            if bad.any():
                need = {"ess_threshold": "in (0, 1]", "measurement_noise_inflation": "finite and > 0"}.get(
                    name, "finite and >= 0")
                raise ValueError(f"{name} must be {need}, got {v[bad][:4].tolist()}")
            arr[sel] = v

    # ------------------------------------------------------------------ moments
    def _moments(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        if self._cache is None and self.use_kernels:
            self._cache = batched_kernels.weighted_moments(self.particles, self.log_weights)
        if self._cache is None:
            w = np.exp(self.log_weights)
            m = batched_weighted_mean(self.particles, w)
            self._cache = (m, batched_weighted_covariance(self.particles, w, m))
        return self._cache

    @property
    def estimate(self) -> NDArray[np.float64]:
        """``(E, 6)`` weighted-mean poses (map frame; circular mean for the angles)."""
        return self._moments()[0].copy()

    @property
    def covariance(self) -> NDArray[np.float64]:
        """``(E, 6, 6)`` weighted pose covariances (angle deviations wrapped)."""
        return self._moments()[1].copy()

    @property
    def weights(self) -> NDArray[np.float64]:
        """``(E, J)`` normalised weights."""
        return np.exp(self.log_weights)

    def _rows(self, rows: ArrayLike | None) -> NDArray[np.intp]:
        if rows is None:
            return np.arange(self.n_envs)
        r = np.asarray(rows)
        if r.dtype == bool:
            if r.shape != (self.n_envs,):
                raise ValueError(f"rows must be a ({self.n_envs},) bool mask, got shape {r.shape}")
            return np.flatnonzero(r)
        return r.astype(np.intp).reshape(-1)

    # ------------------------------------------------------------------ predict
    def predict(self, odometry: ArrayLike, dt: ArrayLike, depth_attitude: ArrayLike | None = None,
                rows: ArrayLike | None = None) -> None:
        """Move every particle of ``rows`` by its row's odometry ``(E, 6)`` over ``dt`` ``(E,)`` (s),
        depth/roll/pitch from ``depth_attitude`` ``(E, 3)`` where finite (``ParticleFilter.predict``)."""
        idx = self._rows(rows)
        if idx.size == 0:
            return
        odo = np.asarray(odometry, dtype=np.float64).reshape(self.n_envs, 6)[idx]
        dts = np.asarray(dt, dtype=np.float64).reshape(self.n_envs)[idx]
        if not (np.all(np.isfinite(odo)) and np.all(np.isfinite(dts)) and np.all(dts >= 0)):
            bad = idx[~(np.isfinite(odo).all(axis=1) & np.isfinite(dts) & (dts >= 0))]
            raise ValueError(f"odometry must be finite and dt a finite step >= 0 (s); rows {bad.tolist()} are not")
        da = None if depth_attitude is None else np.asarray(depth_attitude, dtype=np.float64).reshape(self.n_envs, 3)[idx]
        if not self._batched_motion:
            for i, k in enumerate(idx):
                f = self.sync(k)
                f.predict(odo[i], float(dts[i]), None if da is None else da[i])
                self.load(k)
            return
        mo: OdometryMotionModel = self.filters[0].motion_model  # type: ignore[assignment]
        J = self.n_particles
        if self.use_kernels:
            out = batched_kernels.propagate(self.particles[idx], so3_exp(odo[:, 3:] * dts[:, None]),
                                            odo[:, :3] * dts[:, None])
        else:
            out = propagate_poses(self.particles[idx], odo[:, None, :], dts[:, None])
        std = mo.process_noise_std[None, :] * (self.process_noise_scale[idx] * np.sqrt(dts))[:, None]  # (R, 6)
        nz = std > 0
        if (nz == nz[:1]).all():  # the common case: the same noisy states in every row
            cols = np.flatnonzero(nz[0])
            if cols.size:
                draws = np.stack([self.rngs[k].standard_normal((J, cols.size)) for k in idx])
                out[:, :, cols] += draws * std[:, None, cols]
        else:
            noise = np.zeros_like(out)
            for i, k in enumerate(idx):  # each row's own generator, in the single filter's order
                if nz[i].any():
                    noise[i][:, nz[i]] = self.rngs[k].standard_normal((J, int(nz[i].sum()))) * std[i, nz[i]]
            out += noise
        if da is not None:
            fin = np.isfinite(da).all(axis=1)
            if fin.any():
                att = np.stack([self.rngs[k].standard_normal((J, 3)) for k in idx[fin]])
                out[fin, :, 2:5] = da[fin][:, None, :] + att * mo.attitude_noise_std
        out[..., 3:6] = wrap_angle(out[..., 3:6])
        self.particles[idx] = out
        self._cache = None
        d = self.diagnostics
        d.n_steps[idx] += 1
        d.n_lost_steps[idx] += d.lost[idx]

    # ------------------------------------------------------------------ update
    def update(self, beams: ArrayLike, valid: ArrayLike | None = None, rows: ArrayLike | None = None) -> NDArray[np.bool_]:
        """Weight ``rows`` by their pings ``beams`` ``(E, B, 3)`` (sensor frame) with ``valid`` ``(E, B)``,
        resample where the ESS is low; returns ``(E,)`` whether each row's ping was used
        (``ParticleFilter.update`` per row)."""
        idx = self._rows(rows)
        used = np.zeros(self.n_envs, dtype=bool)
        if idx.size == 0:
            return used
        b = np.asarray(beams, dtype=np.float64)
        if b.ndim != 3 or b.shape[0] != self.n_envs or b.shape[2] != 3:
            raise ValueError(f"beams must have shape (E={self.n_envs}, B, 3) in the sensor frame, got {b.shape}")
        v = np.ones(b.shape[:2], dtype=bool) if valid is None else np.asarray(valid).reshape(b.shape[:2])
        ok = (v > 0.5 if v.dtype != bool else v) & np.all(np.isfinite(b), axis=2)
        mm = self.filters[0].measurement_model
        if not (self._correlated or self._paper):
            for k in idx:
                used[k] = self._delegate(k, b[k], v[k])
            return used
        # The common beam set: every beam valid (the set select_beams keeps then is the same for all rows).
        common = ok[idx].all(axis=1)
        sel = select_beams(np.ones(b.shape[1], dtype=bool), mm.beams_per_ping)  # type: ignore[attr-defined]
        fast = idx[common] if sel.size > 0 else idx[:0]
        for k in idx[~common] if sel.size > 0 else idx:
            used[k] = self._delegate(k, b[k], v[k])
        if fast.size:
            done = self._update_fast(fast, b[fast][:, sel], tuple(sel.tolist()))
            used[fast[done]] = True
            for k in fast[~done]:  # a rare path found on the way: the single filter does this ping
                used[k] = self._delegate(k, b[k], v[k])
        return used

    def _delegate(self, k: int, beams: NDArray[np.float64], valid: NDArray[Any]) -> bool:
        f = self.sync(k)
        ok = f.update(beams, valid)
        self.load(k)
        self.n_delegated_updates[k] += 1
        return ok

    def _georeference(self, poses: NDArray[np.float64], beams: NDArray[np.float64]) -> NDArray[np.float64]:
        """Beams ``(R, n, 3)`` (sensor frame) into poses ``(R, J, 6)``: ``(R, J, n, 3)`` map frame
        (the measurement model's ``_georeference`` row by row)."""
        mm: GPMeasurementModel = self.filters[0].measurement_model  # type: ignore[assignment]
        body = beams @ mm._R_mount_T + mm.mount_xyz  # (R, n, 3)
        R = rotation_matrix(poses[..., 3], poses[..., 4], poses[..., 5])  # (R, J, 3, 3)
        return np.matmul(body[:, None], R.transpose(0, 1, 3, 2)) + poses[..., None, :3]

    def _update_fast(self, rows: NDArray[np.intp], b: NDArray[np.float64], sel: tuple[int, ...]) -> NDArray[np.bool_]:
        """The common path for ``rows`` (all beams valid, ``b`` ``(R, n, 3)``): returns which rows it
        completed; the others are left untouched for delegation."""
        mm: GPMeasurementModel = self.filters[0].measurement_model  # type: ignore[assignment]
        c, J, n = self.config, self.n_particles, len(sel)
        P, LW = self.particles[rows], self.log_weights[rows]
        white = (mm.measurement_noise_std ** 2) * self.measurement_noise_inflation[rows]  # (R,)
        alpha = np.ones(rows.size)
        chol: tuple[NDArray[Any], ...] = ()
        if self._correlated:
            cm: CorrelatedGPMeasurementModel = mm  # type: ignore[assignment]
            s2_add = cm.model_error_var + cm.depth_bias_std ** 2 + white
            ref = batched_weighted_mean(P, np.exp(LW))
            alpha, temper_state = self._temper(rows, ref)
            chol = self._shared_cholesky(rows, b, ref, white, sel, temper_state[1])
            sd, inv_T = chol[0], chol[1]
        else:
            s2_add = white
            sd, inv_T = np.ones((rows.size, n)), np.zeros((rows.size, 0, 0))  # no whitening: never read
        hD = chol[2] if self._correlated else np.zeros(rows.size)
        hC = chol[3] if self._correlated else np.zeros(rows.size)
        quad, qs, s_r, s_rr, s_var, frac, finite_all = self._ping_sums(P, b, sd, inv_T, s2_add)
        ll = self._loglik(quad, n, alpha, hD, hC)
        nsq = qs / n
        finite_all &= np.isfinite(ll).all(axis=1)
        w0 = np.exp(LW)
        f_off = np.minimum(1.0, np.einsum("rj,rj->r", w0, frac))
        gate_ok = np.ones(rows.size, dtype=bool)
        if np.isfinite(c.gate_sigma):
            gate_ok = np.min(np.where(np.isfinite(nsq), nsq, np.inf), axis=1) <= c.gate_sigma ** 2
        with np.errstate(invalid="ignore"):
            lw = LW + np.where(np.isfinite(ll), ll, -np.inf)
        lse = _row_logsumexp(lw)
        logw = lw - lse[:, None]
        w = np.exp(logw)
        ess = 1.0 / np.einsum("rj,rj->r", w, w)
        done = finite_all & (f_off <= c.offmap_threshold) & gate_ok & np.isfinite(lse)
        if c.progressive_ess > 0:
            prog = np.flatnonzero(done & (ess < c.progressive_ess * J))
            if prog.size:  # one update would collapse these clouds: the ping in stages
                ok, logw_p = self._progressive(rows[prog], np.where(np.isfinite(ll[prog]), ll[prog], -np.inf),
                                               b[prog], sd[prog], inv_T[prog], s2_add[prog], alpha[prog],
                                               hD[prog], hC[prog])
                done[prog[~ok]] = False  # restored: the row's own filter does this ping
                logw[prog[ok]] = logw_p[ok]
                w[prog[ok]] = np.exp(logw_p[ok])
                ess[prog[ok]] = 1.0 / np.einsum("rj,rj->r", w[prog[ok]], w[prog[ok]])
        if self._correlated:
            self._commit_correlated(rows, done, temper_state, chol, alpha)
        R = rows[done]
        if R.size == 0:
            return done
        d = self.diagnostics
        d.last_n_beams[R] = n
        d.last_offmap_fraction[R] = f_off[done]
        d.n_updates[R] += 1
        d.consecutive_failures[R] = 0
        d.failures_since_success[R] = 0
        d.lost[R] = 0
        d.last_update_ok[R] = 1
        d.last_failure[R] = 0
        d.last_log_likelihood[R] = lse[done]
        d.total_log_likelihood[R] += lse[done]
        # The single filter's beam statistics from per-particle sums: the weighted mean residual m,
        # Σ_b (r - m)² = Σ r² - 2 m Σ r + n m² (same value to rounding; no (R, J, n) pass needed).
        wd = w[done]
        mean = np.einsum("rj,rj->r", wd, s_r[done] / n)
        dev2 = s_rr[done] - 2.0 * mean[:, None] * s_r[done] + n * mean[:, None] ** 2
        vr = np.einsum("rj,rj->r", wd, dev2) / n
        nis = np.einsum("rj,rj->r", wd, nsq[done])
        d.innovation_mean[R], d.innovation_std[R] = mean, np.sqrt(np.maximum(vr, 0.0))
        d.normalized_innovation_rms[R] = np.sqrt(np.maximum(nis, 0.0))
        d.mean_map_variance[R] = np.einsum("rj,rj->r", wd, s_var[done] / n)
        self.log_weights[R] = logw[done]
        d.last_ess[R] = ess[done]
        self._cache = None
        low = ess[done] < self.ess_threshold[R] * J
        if low.any():
            self._resample(R[low])
        return done

    def _ping_sums(self, P: NDArray[np.float64], b: NDArray[np.float64], sd: NDArray[np.float64],
                   inv_T: NDArray[np.float64], s2_add: NDArray[np.float64]) -> tuple[Any, ...]:
        """``(quadratic form, Σ r²/s², Σ r, Σ r², Σ var, off-map fraction)`` per particle of ``P``
        ``(R, J, 6)`` for pings ``b`` ``(R, n, 3)``, and whether each row was finite (kernel or numpy)."""
        mm: GPMeasurementModel = self.filters[0].measurement_model  # type: ignore[assignment]
        if not (self.use_kernels and self._raster):
            return self._ping_sums_numpy(P, b, sd, inv_T, s2_add)
        body = b @ mm._R_mount_T + mm.mount_xyz  # (R, n, 3)
        ext = np.array(mm.extent if mm.extent is not None else (-np.inf, np.inf, -np.inf, np.inf))
        out = batched_kernels.raster_ping(P, body, mm.predictor, ext, sd, inv_T, s2_add, self._correlated,
                                          mm.include_map_noise)
        self._count_queries(mm.predictor, P.shape[0] * P.shape[1] * b.shape[1])
        return (*(out[..., i] for i in range(6)), ~(out[..., 6] > 0).any(axis=1))

    def _loglik(self, quad: NDArray[np.float64], n: int, alpha: NDArray[np.float64], hD: NDArray[np.float64],
                hC: NDArray[np.float64]) -> NDArray[np.float64]:
        """Per-particle log-likelihood ``(R, J)`` of the ping from its quadratic form (model's formula)."""
        with np.errstate(invalid="ignore", over="ignore"):
            if self._correlated:
                return alpha[:, None] * (-0.5 * quad - hD[:, None] - hC[:, None] - 0.5 * n * _LOG_2PI)
            return -0.5 * (quad + n * _LOG_2PI)

    def _progressive(self, rows: NDArray[np.intp], ll: NDArray[np.float64], b: NDArray[np.float64],
                     sd: NDArray[np.float64], inv_T: NDArray[np.float64], s2_add: NDArray[np.float64],
                     alpha: NDArray[np.float64], hD: NDArray[np.float64],
                     hC: NDArray[np.float64]) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
        """``ParticleFilter._progressive`` for ``rows`` at once: ``(completed (R,), final log-weights
        (R, J))``; particles updated in place. A row whose re-evaluated ping is not finite is
        restored (particles, weights, counters, generator) and reported not completed."""
        c, d, J, n = self.config, self.diagnostics, self.n_particles, b.shape[1]
        snap = (self.particles[rows].copy(), self.log_weights[rows].copy(), d.n_resamples[rows].copy(),
                d.n_progressive_stages[rows].copy(), [self.rngs[k].bit_generator.state for k in rows])
        target = c.progressive_ess * J
        remaining = np.ones(rows.size)
        logw0 = self.log_weights[rows].copy()
        lw = logw0.copy()
        active = np.ones(rows.size, dtype=bool)  # rows still taking stages
        ok = np.ones(rows.size, dtype=bool)
        for stage in range(c.progressive_max_stages):
            a = np.flatnonzero(active)
            if a.size == 0:
                break
            last = stage == c.progressive_max_stages - 1
            beta = remaining[a] if last else _largest_fractions(logw0[a], ll[a], remaining[a], target)
            step = logw0[a] + beta[:, None] * ll[a]
            lw[a] = step - _row_logsumexp(step)[:, None]
            remaining[a] -= beta
            more = remaining[a] > 1e-9
            active[a[~more]] = False
            a = a[more]
            if a.size == 0:
                break
            R = rows[a]
            self.log_weights[R] = lw[a]
            self._cache = None
            self._regularised_resample(R)
            d.n_progressive_stages[R] += 1
            quad, *_, fin = self._ping_sums(self.particles[R], b[a], sd[a], inv_T[a], s2_add[a])
            lla = self._loglik(quad, n, alpha[a], hD[a], hC[a])
            fin &= np.isfinite(lla).all(axis=1)
            ok[a[~fin]] = False
            active[a[~fin]] = False
            ll[a] = np.where(np.isfinite(lla), lla, -np.inf)
            logw0[a] = self.log_weights[R]
            lw[a] = logw0[a]
        bad = np.flatnonzero(~ok)
        for i in bad:  # rare: put the row back as it was, for its own filter to redo the ping
            k = rows[i]
            self.particles[k], self.log_weights[k] = snap[0][i], snap[1][i]
            d.n_resamples[k], d.n_progressive_stages[k] = snap[2][i], snap[3][i]
            self.rngs[k].bit_generator.state = snap[4][i]
        self._cache = None
        return ok, lw

    def _regularised_resample(self, rows: NDArray[np.intp]) -> None:
        """``ParticleFilter._regularised_resample`` for ``rows``: resample, then jitter x, y, yaw by the
        regularised-PF bandwidth times each row's weighted cloud covariance."""
        dims = list(ESTIMATED_DOFS)
        J = self.n_particles
        Pc: NDArray[np.float64]
        if self.use_kernels:
            _, Pc = batched_kernels.weighted_moments(self.particles[rows], self.log_weights[rows])
        else:
            w = np.exp(self.log_weights[rows])
            Pc = batched_weighted_covariance(self.particles[rows], w, batched_weighted_mean(self.particles[rows], w))
        C = Pc[:, dims][:, :, dims]
        finite = np.asarray(np.isfinite(C).all(axis=(1, 2)), dtype=bool)
        C = np.where(finite[:, None, None], C, 0.0)
        h = (4.0 / (J * (len(dims) + 2))) ** (1.0 / (len(dims) + 4))
        L = _sqrt_psd(C, "cloud covariance")
        rngs = [self.rngs[k] for k in rows]
        anc = resample_rows(self._resampler, np.exp(self.log_weights[rows]), rngs)
        p = np.take_along_axis(self.particles[rows], anc[:, :, None], axis=1)
        jit = np.stack([g.standard_normal((J, len(dims))) for g in rngs])
        p[:, :, dims] += np.matmul(jit, (h * L).transpose(0, 2, 1))
        p[:, :, 5] = wrap_angle(p[:, :, 5])
        self.particles[rows] = p
        self.log_weights[rows] = -np.log(J)
        self.diagnostics.n_resamples[rows] += 1
        self._cache = None

    @staticmethod
    def _count_queries(predictor: Any, n: int) -> None:
        """The predictor's query counter, as its own ``predict`` would have counted (the kernel read
        the grids directly)."""
        if hasattr(predictor, "n_queries"):
            predictor.n_queries += n

    def _ping_sums_numpy(self, P: NDArray[np.float64], b: NDArray[np.float64], sd: NDArray[np.float64],
                         inv_T: NDArray[np.float64], s2_add: NDArray[np.float64]) -> tuple[Any, ...]:
        """The numpy twin of :func:`agents.batched_kernels.raster_ping` for any predictor:
        ``(quadratic form, Σ r²/s², Σ r, Σ r², Σ var, off-map fraction)`` per particle and whether
        every row was finite."""
        mm: GPMeasurementModel = self.filters[0].measurement_model  # type: ignore[assignment]
        pts = self._georeference(P, b)  # (R, J, n, 3)
        mu, var = mm.predictor.predict(pts[..., :2], include_noise=mm.include_map_noise)
        mu = np.asarray(mu, dtype=np.float64)
        var = np.maximum(np.asarray(var, dtype=np.float64), 0.0)
        offmap = ~np.isfinite(mu)
        if mm.extent is not None:
            x0, x1, y0, y1 = mm.extent
            x, y = pts[..., 0], pts[..., 1]
            offmap |= (x < x0) | (x > x1) | (y < y0) | (y > y1)
        r = pts[..., 2] - mu
        s2 = var + s2_add[:, None, None]
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            if self._correlated:
                x = np.matmul(r / sd[:, None, :], inv_T)
                quad = np.einsum("rjb,rjb->rj", x, x)
                qs = np.einsum("rjb,rjb->rj", r, r / s2)
            else:
                qs = (r * r / s2).sum(axis=2)
                quad = qs + np.log(s2).sum(axis=2)
        finite = np.isfinite(r).all(axis=(1, 2)) & np.isfinite(s2).all(axis=(1, 2))
        return quad, qs, r.sum(axis=2), (r * r).sum(axis=2), var.sum(axis=2), offmap.mean(axis=2), finite

    # ------------------------------------------------------------------ correlated likelihood
    def _temper(self, rows: NDArray[np.intp], ref: NDArray[np.float64]) -> tuple[NDArray[np.float64], tuple[Any, ...]]:
        """α per row and the new along-track state (``CorrelatedGPMeasurementModel._temper``, uncommitted)."""
        cm: CorrelatedGPMeasurementModel = self.filters[0].measurement_model  # type: ignore[assignment]
        xy = ref[:, :2]
        had = self._has_last[rows]
        ds = np.hypot(xy[:, 0] - self._last_xy[rows, 0], xy[:, 1] - self._last_xy[rows, 1])
        share, rp, probe = self._corr_share[rows], self._rho_probe[rows], self._probe_m[rows]
        on = (share > 0) & (rp > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            rho_c = np.minimum(np.where(on, rp / np.where(on, share, 1.0), 0.0), 1.0)
            rho = np.where(on, share * rho_c ** (ds / probe), 0.0)
        active = had & cm.track_tempering
        alpha = np.where(active, (1.0 - rho) / (1.0 + rho), 1.0)
        new_probe = np.where(active & (ds > 0.0), np.minimum(np.maximum(ds, 0.1), cm.error_correlation_m), probe)
        return alpha, (xy.copy(), new_probe)

    def _shared_cholesky(self, rows: NDArray[np.intp], b: NDArray[np.float64], ref: NDArray[np.float64],
                         white: NDArray[np.float64], sel: tuple[int, ...],
                         probe_m: NDArray[np.float64]) -> tuple[NDArray[Any], ...]:
        """Per row ``(sd_ref (R, n), (L⁻¹)ᵀ (R, n, n), ½ log det D, ½ log det C, L, refactorised mask,
        rebuilt mask, rho_probe, corr_share, cache reference, white, big)``: the single model's
        two-level cache (``CorrelatedGPMeasurementModel._shared_cholesky``), uncommitted. The map
        covariance ``big`` is rebuilt where the reference moved or turned (or no cache); the
        factorisation is redone where that happened or the noise knob changed."""
        cm: CorrelatedGPMeasurementModel = self.filters[0].measurement_model  # type: ignore[assignment]
        self._ensure_cache_size(sel)
        n = len(sel)
        sub = np.arange(0, n, 4)
        kref = self._cache_ref[rows]
        moved = np.hypot(ref[:, 0] - kref[:, 0], ref[:, 1] - kref[:, 1])
        turned = np.abs(np.angle(np.exp(1j * (ref[:, 5] - kref[:, 5]))))
        geometry = self._cache_ok[rows] & (moved <= cm.refresh_m) \
            & (turned * cm.error_correlation_m <= max(cm.refresh_m, 1e-9))
        keep = geometry & (self._cache_white[rows] == white)
        # Gathers by an index array are copies already. L and big are read back only where
        # refactorised / rebuilt, so only those rows are filled (no (E, m, m) copy per ping).
        sd, inv_T = self._sd_ref[rows], self._inv_T[rows]
        hD, hC = self._hld_D[rows], self._hld_C[rows]
        rho_probe, share = self._rho_probe[rows], self._corr_share[rows]
        L = np.empty((rows.size, n, n))
        big = np.empty((rows.size, *self._big.shape[1:]))
        cref = np.where(geometry[:, None], kref, ref)
        build = np.flatnonzero(~geometry)
        reuse = np.flatnonzero(geometry & ~keep)  # a new noise knob at the cached footprints
        if reuse.size:
            big[reuse] = self._big[rows[reuse]]
        if build.size:
            # The single model's probe length for this build is the one its _temper just set.
            probe = probe_m[build]
            rb = ref[build]
            back = rb.copy()
            back[:, 0] -= probe * np.cos(rb[:, 5])
            back[:, 1] -= probe * np.sin(rb[:, 5])
            here = self._georeference(rb[:, None, :], b[build])[:, 0, :, :2]
            there = self._georeference(back[:, None, :], b[build][:, sub])[:, 0, :, :2]
            big[build] = cm._error_covariance(np.concatenate([here, there], axis=1), 0.0)
        fac = np.flatnonzero(~keep)
        if fac.size:
            bg, wb = big[fac], white[fac]
            eye = np.eye(n)
            cov = bg[:, :n, :n] + wb[:, None, None] * eye
            sdb = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
            sd_back = np.sqrt(np.diagonal(bg[:, n:, n:], axis1=1, axis2=2) + wb[:, None])
            rho_b = bg[:, sub, n + np.arange(sub.size)] / np.maximum(sdb[:, sub] * sd_back, 1e-300)
            rho_probe[fac] = np.clip(np.mean(rho_b, axis=1), 0.0, 1.0 - 1e-12)
            share[fac] = np.clip(np.mean(1.0 - wb[:, None] / np.maximum(sdb * sdb, 1e-300), axis=1), 0.0, 1.0)
            C = cov / (sdb[:, :, None] * sdb[:, None, :])
            try:
                Lb = np.linalg.cholesky(C)
            except np.linalg.LinAlgError:  # round-off: the single model's jittered factorisation, row by row
                Lb = np.stack([_safe_cholesky(Ci) for Ci in C])
            sd[fac] = sdb
            hD[fac] = np.log(sdb).sum(axis=1)
            L[fac] = Lb
            inv_T[fac] = solve_triangular(Lb, np.broadcast_to(eye, Lb.shape), lower=True).transpose(0, 2, 1)
            hC[fac] = np.log(np.diagonal(Lb, axis1=1, axis2=2)).sum(axis=1)
        return sd, inv_T, hD, hC, L, ~keep, ~geometry, rho_probe, share, cref, white.copy(), big

    def _commit_correlated(self, rows: NDArray[np.intp], done: NDArray[np.bool_], temper_state: tuple[Any, ...],
                           chol: tuple[NDArray[Any], ...], alpha: NDArray[np.float64]) -> None:
        """Store the along-track state and the new caches of the rows the fast path completed."""
        R = rows[done]
        xy, probe = temper_state
        self._has_last[R] = True
        self._last_xy[R] = xy[done]
        self._probe_m[R] = probe[done]
        self._last_temper[R] = alpha[done]
        sd, inv_T, hD, hC, L, fac, built, rho_probe, share, cref, white, big = chol
        nf = done & fac
        F = rows[nf]
        if F.size:
            self._sd_ref[F], self._inv_T[F], self._L[F] = sd[nf], inv_T[nf], L[nf]
            self._hld_D[F], self._hld_C[F] = hD[nf], hC[nf]
            self._rho_probe[F], self._corr_share[F] = rho_probe[nf], share[nf]
            self._cache_ref[F], self._cache_white[F] = cref[nf], white[nf]
            self._cache_ok[F] = True
        nb = done & built
        B = rows[nb]
        if B.size:
            self._big[B] = big[nb]
            self._n_builds[B] += 1

    # ------------------------------------------------------------------ resampling
    def _resample(self, rows: NDArray[np.intp]) -> None:
        """``ParticleFilter.resample`` for ``rows`` (row-wise resampler, then roughening where on)."""
        J = self.n_particles
        rngs = [self.rngs[k] for k in rows]
        anc = resample_rows(self._resampler, np.exp(self.log_weights[rows]), rngs)
        p = np.take_along_axis(self.particles[rows], anc[:, :, None], axis=1)
        rough = self.roughening_scale[rows]
        on = rough > 0
        if on.any():
            dims = list(ESTIMATED_DOFS)
            sub = p[on][:, :, dims]
            span = sub.max(axis=1) - sub.min(axis=1)
            span[:, 2] = np.minimum(span[:, 2], 2.0 * np.pi)
            std = rough[on][:, None] * span * J ** (-1.0 / len(dims))
            noise = np.stack([rngs[i].standard_normal((J, len(dims))) for i in np.flatnonzero(on)])
            q = p[on]
            q[:, :, dims] += noise * std[:, None, :]
            q[:, :, 5] = wrap_angle(q[:, :, 5])
            p[on] = q
        self.particles[rows] = p
        self.log_weights[rows] = -np.log(J)
        self.diagnostics.n_resamples[rows] += 1
        self._cache = None


def _largest_fractions(logw: NDArray[np.float64], ll: NDArray[np.float64], upper: NDArray[np.float64],
                       target: float) -> NDArray[np.float64]:
    """``particle_filter._largest_fraction`` for every row: the largest β in (0, upper] whose weights
    ``logw + β ll`` keep the ESS ≥ ``target`` (the same 30-step bisection, all rows together)."""
    def ess(beta: NDArray[np.float64]) -> NDArray[np.float64]:
        a = logw + beta[:, None] * ll
        w = np.exp(a - _row_logsumexp(a)[:, None])
        return 1.0 / np.einsum("rj,rj->r", w, w)

    whole = ess(upper) >= target
    lo, hi = np.zeros_like(upper), upper.copy()
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        up = ess(mid) >= target
        lo = np.where(up, mid, lo)
        hi = np.where(up, hi, mid)
    return np.where(whole, upper, np.maximum(lo, 1e-3 * upper))
