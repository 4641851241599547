"""Batched ray casting against a bilinear height grid: the MBES simulator's geometry kernel.

:class:`RayCaster` holds the ray-casting methods of :class:`auvgp_env.sim.terrain.Terrain`
(a mixin: the terrain provides the grid and the bilinear height; the method is described in
:meth:`RayCaster.raycast`). :func:`clip_fast` is the clip both use on hot paths.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["RayCaster", "clip_fast"]

# Rays are processed in chunks of this many so temporaries stay cache/memory friendly. Each chunk picks
# its path (dense or marcher), so raycast_pings equals the one-ping raycast bit for bit only for pings of
# at most RAY_CHUNK beams (any real MBES); public so that the tests' portability check can set it.
RAY_CHUNK = 16384
# Samples evaluated per ray per marching iteration (vectorised over rays *and* these steps).
_MARCH_BLOCK = 4
# Conservative-skipping iterations before marching, and their safety factor (< 1).
_SKIP_ITERS = 8
_SKIP_SAFETY = 0.95
# Root refinement stops once the bracket is shorter than this (m) ...
_REFINE_TOL_M = 1e-4
# ... or after this many Illinois (modified regula falsi) iterations.
_REFINE_MAX_ITER = 40
# Largest (rays x samples) array the dense small-batch path may build (floats). One 32-beam
# ping needs ~32 x 200 at 200 m range on 2 m cells; survey chunks (~1e6) go to the marcher,
# which stops each ray at its first crossing instead of sampling the whole slab.
_DENSE_BUDGET = 1 << 16
# Samples per dense cast here: rays are cast in groups of about this many samples, so the
# temporaries (0.5 MB each) stay cache-resident; measured at 32 beams, one 2**20-sample group
# cast E = 256 pings ~1.7x slower than groups of 2**16.
_DENSE_BATCH_BUDGET = 1 << 16
# Rays per marcher call (the ray caster's own chunk).
MARCH_CHUNK = 16384

# Brackets found so far: ray indices and (t_lo, t_hi, f_lo, f_hi) per batch of rays.
_Hits = tuple[list[NDArray[np.intp]], list[tuple[NDArray[np.float64], ...]]]


def clip_fast(a: NDArray[np.float64], lo: float, hi: float) -> NDArray[np.float64]:
    """``np.clip`` for large arrays; two ufuncs for small ones, where np.clip's Python
    wrapper (several us per call) dominates one-ping (32-ray) casts. Measured crossover
    ~2-4k elements."""
    if a.size > 2048:
        return np.clip(a, lo, hi)
    return np.minimum(np.maximum(a, lo), hi)


class RayCaster:
    """Ray-casting methods over a uniform height grid (mixed into :class:`auvgp_env.sim.terrain.Terrain`).

    The grid attributes below are set by the terrain's constructor.
    """

    _x: NDArray[np.float64]  # (nx,) cell-centre x (m)
    _y: NDArray[np.float64]  # (ny,) cell-centre y (m)
    _dx: float  # cell size (m)
    _dy: float
    _zflat: NDArray[np.float64]  # heights (m), row-major flat
    _slope_bound: float  # upper bound of |grad h| (m/m)
    _slab_lo: NDArray[np.float64]  # (3,) lower corner of the box where a hit is possible (m)
    _slab_hi: NDArray[np.float64]
    _inv_cell: NDArray[np.float64]  # (2,) 1 / cell size (1/m)
    _cell_hi: NDArray[np.float64]  # (2,) largest lower-left node index per axis (float)

    def _height_inside(self, xa: NDArray[np.float64], ya: NDArray[np.float64]) -> NDArray[np.float64]:
        """Bilinear height (m) at points inside the extent; provided by the grid class."""
        raise NotImplementedError

    def raycast(
        self,
        origins: ArrayLike,
        directions: ArrayLike,
        max_range: float | ArrayLike,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Cast rays against the seabed in the map frame.

        Parameters
        ----------
        origins:
            ``(N, 3)`` ray start points (m, map frame). They may lie outside the extent.
        directions:
            ``(N, 3)`` ray directions (any non-zero length; normalised internally).
        max_range:
            Longest range (m) a ray may travel; a float or an ``(N,)`` array.

        Returns
        -------
        points, ranges:
            ``(N, 3)`` first intersection with the bilinear seabed (m, map frame) and ``(N,)``
            distance from the origin (m). Rays that miss (leave the extent, exceed
            ``max_range``, never reach the seabed, start below the seabed, or enter the grid
            from the side below the seabed) give NaN in both.

        Method: each ray is first clipped to the slab where a hit is possible (the xy extent,
        ``[0, max_range]`` and the terrain's z range), advanced by conservative skips (the gap
        to the seabed divided by an upper bound of its closing rate from the grid's maximum
        slope, so no crossing is jumped), then marched in steps of at most half a cell
        horizontally; the first sign change of ``ray_z - height`` is refined by Illinois
        regula falsi to a bracket below 0.1 mm. Features narrower than half a cell that a ray
        enters and leaves between two samples can be missed. Small batches (one ping) take a
        dense path with an exact in-cell root instead (``_cast``); both agree to < 0.1 mm.
        """
        o = np.asarray(origins, dtype=np.float64)
        d = np.asarray(directions, dtype=np.float64)
        if o.ndim != 2 or o.shape[1] != 3:
            raise ValueError(f"raycast origins must have shape (N, 3), got {o.shape}")
        if d.shape != o.shape:
            raise ValueError(
                f"raycast directions must have the same shape as origins {o.shape}, got {d.shape}"
            )
        # Validation uses array methods, not np.all/np.any wrappers: on one 32-beam ping the
        # fixed per-call cost is what matters.
        if not (np.isfinite(o).all() and np.isfinite(d).all()):
            raise ValueError("raycast origins and directions must be finite (no NaN/inf)")
        norm = np.sqrt(np.einsum("ij,ij->i", d, d))
        if (norm == 0.0).any():
            raise ValueError(
                f"raycast got {int(np.count_nonzero(norm == 0.0))} zero-length direction(s); "
                "every ray needs a non-zero direction"
            )
        n = o.shape[0]
        rmax: float | NDArray[np.float64]
        if np.ndim(max_range) == 0:
            rmax = float(max_range)  # type: ignore[arg-type]
            bad = not (np.isfinite(rmax) and rmax >= 0.0)
        else:
            rmax = np.broadcast_to(np.asarray(max_range, dtype=np.float64), (n,))
            bad = not (np.isfinite(rmax).all() and (rmax >= 0.0).all())
        if bad:
            raise ValueError("raycast max_range must be finite and >= 0 (m)")
        d = d / norm[:, None]

        if n <= RAY_CHUNK:
            ranges = self._cast(o, d, rmax)
        else:
            ranges = np.empty(n)
            for s in range(0, n, RAY_CHUNK):
                e = min(n, s + RAY_CHUNK)
                rc = rmax if isinstance(rmax, float) else rmax[s:e]
                ranges[s:e] = self._cast(o[s:e], d[s:e], rc)
        # Misses are NaN in ranges, hence in points (origins and directions are finite).
        points = o + ranges[:, None] * d
        return points, ranges

    def _cast(
        self, o: NDArray[np.float64], d: NDArray[np.float64], rmax: float | NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Ranges (m, NaN = miss) of at most ``RAY_CHUNK`` unit rays; picks the path.

        Small batches (rays x half-cell steps within the slab <= ``_DENSE_BUDGET`` = 65536,
        e.g. one ping of a few hundred beams) skip the skipping and the Python marching loop:
        every ray is sampled at all its half-cell steps in one vectorised lookup, the first
        sign change is found with argmax, and the root is solved exactly in its cell (the
        bilinear height along a ray is quadratic inside a cell). Both paths use the same
        samples' spacing and agree to < 0.1 mm; the dense one costs ~3x less for one 32-beam
        ping, the marcher wins beyond ~1e5 samples because it stops at each first crossing.
        """
        t0, t1 = self._clip_interval(o, d, rmax)
        valid = t1 >= t0
        span = np.maximum(t1 - t0, 0.0)
        step = self._march_step(d, span)
        nsteps = np.ceil(span / step)
        kmax = int(nsteps.max()) if nsteps.size else 0
        # Small batches (one ping): sample the whole slab at once, no Python loop over
        # steps. Large ones: march, which stops each ray at its first crossing.
        if o.shape[0] * (kmax + 1) <= _DENSE_BUDGET:
            return self._raycast_dense(o, d, t0, span, step, valid, kmax)
        return self._raycast_chunk(o, d, t0, t1)

    def _clip_interval(
        self, o: NDArray[np.float64], d: NDArray[np.float64], rmax: float | NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Parametric interval ``[t0, t1]`` where each ray is inside the xy extent, the z range and range."""
        lo, hi = self._slab_lo, self._slab_hi
        if o.shape[0] > 256:
            # Large batches: one contiguous column per slab is ~4x faster than strided
            # (N, 3) arithmetic.
            t0 = np.zeros(o.shape[0])
            t1 = np.full(o.shape[0], rmax) if isinstance(rmax, float) else rmax.copy()
            for k in range(3):  # three slabs, not a loop over rays
                dk = np.ascontiguousarray(d[:, k])
                ok = np.ascontiguousarray(o[:, k])
                moving = np.abs(dk) > 1e-12
                inv = np.divide(1.0, dk, out=np.zeros_like(dk), where=moving)
                ta = (lo[k] - ok) * inv
                tb = (hi[k] - ok) * inv
                outside = ~moving & ((ok < lo[k]) | (ok > hi[k]))
                tnear = np.where(moving, np.minimum(ta, tb), np.where(outside, np.inf, -np.inf))
                tfar = np.where(moving, np.maximum(ta, tb), np.where(outside, -np.inf, np.inf))
                np.maximum(t0, tnear, out=t0)
                np.minimum(t1, tfar, out=t1)
            return t0, t1
        # Small batches: all three slabs at once as (N, 3) arrays (fewer numpy calls).
        # Unit directions: |d_k| < 1e-12 moves < 1e-8 m over 10 km, i.e. parallel.
        moving = np.abs(d) > 1e-12
        inv = np.divide(1.0, d, out=np.zeros_like(d), where=moving)
        ta = (lo - o) * inv
        tb = (hi - o) * inv
        # A ray parallel to a slab is inside it for all t, or never.
        outside = ~moving & ((o < lo) | (o > hi))
        tnear = np.where(moving, np.minimum(ta, tb), np.where(outside, np.inf, -np.inf))
        tfar = np.where(moving, np.maximum(ta, tb), np.where(outside, -np.inf, np.inf))
        t0 = np.maximum(tnear.max(axis=1), 0.0)
        t1 = np.minimum(tfar.min(axis=1), rmax)
        return t0, t1

    def _march_step(
        self, d: NDArray[np.float64], span: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Parametric step (m) so consecutive samples are at most half a cell apart horizontally."""
        hstep = 0.5 * min(self._dx, self._dy)
        hspeed = np.hypot(d[:, 0], d[:, 1])
        # hspeed == 0 gives a huge finite step, capped by the span (a vertical ray needs
        # one step: its f is linear in t).
        step = hstep / np.maximum(hspeed, 1e-300)
        return np.minimum(step, np.maximum(span, 1e-12))

    def _f(self, o: NDArray[np.float64], d: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
        """``ray_z - height`` at parameter ``t`` (broadcast (n,) or (n, k)); xy clamped into the grid."""
        if t.ndim == 2:
            ox, oy, oz = o[:, 0:1], o[:, 1:2], o[:, 2:3]
            dx, dy, dz = d[:, 0:1], d[:, 1:2], d[:, 2:3]
        else:
            ox, oy, oz = o[:, 0], o[:, 1], o[:, 2]
            dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        px = clip_fast(ox + t * dx, self._x[0], self._x[-1])
        py = clip_fast(oy + t * dy, self._y[0], self._y[-1])
        return (oz + t * dz) - self._height_inside(px, py)

    def _raycast_chunk(
        self,
        o: NDArray[np.float64],
        d: NDArray[np.float64],
        t0: NDArray[np.float64],
        t1: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """Marching path: ranges (m, NaN = miss) of unit rays clipped to ``[t0, t1]``."""
        n = o.shape[0]
        out = np.full(n, np.nan)
        cand = np.nonzero(t1 >= t0)[0]
        if cand.size == 0:
            return out
        o, d, t0, t1 = o[cand], d[cand], t0[cand], t1[cand]

        hspeed = np.hypot(d[:, 0], d[:, 1])
        step = self._march_step(d, t1 - t0)

        f0 = self._f(o, d, t0)
        # Start exactly on the seabed: hit at t0. Start below it: no valid return.
        on = f0 == 0.0
        out[cand[on]] = t0[on]
        hits: _Hits = ([], [])
        hit_ids, brackets = hits

        # Conservative skipping: the gap f = ray_z - height closes at most at rate
        # L * hspeed - dz (L bounds the seabed slope), so advancing by f / rate can never
        # jump past the first crossing. Rays for which the gap cannot close never hit.
        rate = self._slope_bound * hspeed - d[:, 2]
        live = np.nonzero((f0 > 0.0) & (rate > 0.0))[0]
        self._skip_ahead(o, d, t0, t1, f0, rate, step, live, hits)
        self._march(o, d, t0, t1, f0, live, hits)
        if not hit_ids:
            return out
        ids = np.concatenate(hit_ids)
        lo_t = np.concatenate([b[0] for b in brackets])
        hi_t = np.concatenate([b[1] for b in brackets])
        lo_f = np.concatenate([b[2] for b in brackets])
        hi_f = np.concatenate([b[3] for b in brackets])
        out[cand[ids]] = self._refine(o[ids], d[ids], lo_t, hi_t, lo_f, hi_f)
        return out

    def _skip_ahead(
        self,
        o: NDArray[np.float64],
        d: NDArray[np.float64],
        t0: NDArray[np.float64],
        t1: NDArray[np.float64],
        f0: NDArray[np.float64],
        rate: NDArray[np.float64],
        step: NDArray[np.float64],
        live: NDArray[np.intp],
        hits: _Hits,
    ) -> None:
        """Conservative skips of the ``live`` rays: advances ``t0``/``f0`` in place, records brackets in ``hits``."""
        hit_ids, brackets = hits
        skip = live
        for _ in range(_SKIP_ITERS):
            if skip.size == 0:
                break
            adv = _SKIP_SAFETY * f0[skip] / rate[skip]
            # Stop skipping once it gains less than one marching step.
            worth = adv > step[skip]
            skip, adv = skip[worth], adv[worth]
            if skip.size == 0:
                break
            tn = np.minimum(t0[skip] + adv, t1[skip])
            fn = self._f(o[skip], d[skip], tn)
            crossed = fn <= 0.0  # only by rounding; keep the bracket so nothing is lost
            if crossed.any():
                c = skip[crossed]
                hit_ids.append(c)
                brackets.append((t0[c], tn[crossed], f0[c], fn[crossed]))
            t0[skip] = tn
            f0[skip] = fn
            skip = skip[~crossed & (tn < t1[skip])]

    def _march(
        self,
        o: NDArray[np.float64],
        d: NDArray[np.float64],
        t0: NDArray[np.float64],
        t1: NDArray[np.float64],
        f0: NDArray[np.float64],
        live: NDArray[np.intp],
        hits: _Hits,
    ) -> None:
        """March the ``live`` rays not yet bracketed in steps of half a cell; records brackets in ``hits``."""
        hit_ids, brackets = hits
        # Re-derive the march for the shortened intervals (the step only depends on span
        # for rays with no horizontal motion).
        span = t1 - t0
        step = self._march_step(d, span)
        nsteps = np.ceil(span / step).astype(np.int64)
        done_early = np.zeros(o.shape[0], dtype=bool)
        for c in hit_ids:
            done_early[c] = True
        keep = np.zeros(o.shape[0], dtype=bool)
        keep[live] = True
        active = np.nonzero(keep & ~done_early & (f0 > 0.0) & (nsteps > 0))[0]
        t_prev = t0[active]
        f_prev = f0[active]
        k0 = 1
        ks = np.arange(_MARCH_BLOCK, dtype=np.float64)
        while active.size:
            a_o, a_d = o[active], d[active]
            kk = k0 + ks[None, :]
            t = np.minimum(t0[active, None] + kk * step[active, None], t1[active, None])
            f = self._f(a_o, a_d, t)
            below = f <= 0.0
            anyb = below.any(axis=1)
            first = np.argmax(below, axis=1)
            if anyb.any():
                r = np.nonzero(anyb)[0]
                c = first[r]
                tp = np.where(c > 0, t[r, np.maximum(c - 1, 0)], t_prev[r])
                fp = np.where(c > 0, f[r, np.maximum(c - 1, 0)], f_prev[r])
                hit_ids.append(active[r])
                brackets.append((tp, t[r, c], fp, f[r, c]))
            # Keep rays that have neither hit nor reached the end of their interval.
            done = anyb | (k0 + _MARCH_BLOCK - 1 >= nsteps[active])
            keep = ~done
            t_prev = t[keep, -1]
            f_prev = f[keep, -1]
            active = active[keep]
            k0 += _MARCH_BLOCK

    def _raycast_dense(
        self,
        o: NDArray[np.float64],
        d: NDArray[np.float64],
        t0: NDArray[np.float64],
        span: NDArray[np.float64],
        step: NDArray[np.float64],
        valid: NDArray[np.bool_],
        kmax: int,
    ) -> NDArray[np.float64]:
        """Small-batch path: sample every ray at all its half-cell steps in one lookup.

        Same samples as the marcher without skipping (``t0 + k step``, the last one at the
        interval's end): the first sign change of ``ray_z - height`` per ray is found with
        argmax over an ``(N, kmax + 1)`` array, then solved exactly by :meth:`_refine_cell`.
        All rays go through every stage (misses are masked at the end), which costs less
        than subsetting for the few dozen rays of one ping.
        """
        n = o.shape[0]
        # Empty intervals may start at +-inf; park them at t = 0 so no inf * 0 arises.
        t0 = np.where(valid, t0, 0.0)
        ks = np.arange(kmax + 1, dtype=np.float64)
        # Samples past a ray's own step count repeat its end, so add no new sign change.
        t = np.minimum(t0[:, None] + ks * step[:, None], (t0 + span)[:, None])
        f = self._f(o, d, t)
        f0 = f[:, 0]
        # Start exactly on the seabed: hit at t0. Start below it: no valid return.
        out = np.where(valid & (f0 == 0.0), t0, np.nan)
        if kmax == 0:
            return out
        below = f[:, 1:] <= 0.0
        first = np.argmax(below, axis=1)
        rows = np.arange(n)
        hit = valid & (f0 > 0.0) & below[rows, first]
        if not hit.any():
            return out
        c1 = first + 1
        root = self._refine_cell(o, d, t[rows, first], t[rows, c1], f[rows, first], f[rows, c1])
        return np.where(hit, root, out)

    def raycast_pings(self, o: NDArray[np.float64], d: NDArray[np.float64], max_range: float,
                      B: int) -> NDArray[np.float64]:
        """Ranges ``(E·B,)`` (m, NaN = miss) of E pings of B rays each (origins ``o`` and directions
        ``d`` ``(E·B, 3)``, map frame), each ping exactly as :meth:`raycast` casts it alone.

        ``raycast`` on one ping normalises the directions, clips each ray to the slab where a hit
        is possible, and takes its dense path when ``B * (kmax + 1) <= _DENSE_BUDGET`` (``kmax`` the
        ping's largest sample count), else the marcher. The same choice is made per ping here
        (both paths are elementwise per ray); the dense pings are cast together on a ragged sample
        array, the marcher pings through the marcher together, so every range is bitwise the
        one-ping cast's (a vector env's pings equal its single envs') for pings of at most ``RAY_CHUNK`` beams.
        """
        n = o.shape[0]
        E = n // B if B else 0
        out = np.full(n, np.nan)
        if n == 0:
            return out
        if not np.isfinite(d).all():
            raise ValueError("ray directions must be finite")
        norm = np.sqrt(np.einsum("ij,ij->i", d, d))
        d = d / norm[:, None]
        rmax = float(max_range)
        t0, t1 = self._clip_interval(o, d, rmax)
        valid = t1 >= t0
        span = np.maximum(t1 - t0, 0.0)
        step = self._march_step(d, span)
        nsteps = np.ceil(span / step)
        kping = nsteps.reshape(E, B).max(axis=1)  # each ping's kmax, as its own cast finds it
        dense = np.repeat(B * (kping + 1) <= _DENSE_BUDGET, B)
        rays = np.flatnonzero(dense & valid)  # invalid rays (empty interval) miss: NaN
        if rays.size:
            # The one-ping dense cast samples k = 0..kmax; samples past a ray's own nsteps + 1 all
            # repeat its interval end (t0 + k step >= t0 + span there), so they add no crossing.
            kend = np.minimum(np.repeat(kping, B)[rays], nsteps[rays] + 1.0).astype(np.int64)
            cum = np.cumsum(kend + 1)
            start = 0
            while start < rays.size:  # groups of rays of about _DENSE_BATCH_BUDGET samples (cache-sized)
                base = cum[start - 1] if start else 0
                stop = max(int(np.searchsorted(cum, base + _DENSE_BATCH_BUDGET, side="right")), start + 1)
                r = rays[start:stop]
                out[r] = self._raycast_dense_ragged(o[r], d[r], t0[r], span[r], step[r], kend[start:stop])
                start = stop
        mp = np.flatnonzero(~dense)
        if mp.size:  # pings of many beams: the marcher, which is elementwise per ray
            for s in range(0, mp.size, MARCH_CHUNK):
                sel = mp[s:s + MARCH_CHUNK]
                out[sel] = self._raycast_chunk(o[sel], d[sel], t0[sel].copy(), t1[sel].copy())
        return out

    def _raycast_dense_ragged(
            self, o: NDArray[np.float64], d: NDArray[np.float64], t0: NDArray[np.float64],
            span: NDArray[np.float64], step: NDArray[np.float64], kend: NDArray[np.int64],
        ) -> NDArray[np.float64]:
        """The ray caster's dense path (``RayCaster._raycast_dense``) on rays with non-empty intervals,
        each sampled only at its own ``k = 0..kend`` (a ragged, flat sample array instead of the
        ``(N, kmax + 1)`` rectangle): the same sample parameters ``min(t0 + k step, t0 + span)``, the
        same ``ray_z - height`` values (``RayCaster._f``), the same first sign change and the same
        in-cell root (``RayCaster._refine_cell``), so the same ranges (m, NaN = miss) bit for bit.
        """
        n = o.shape[0]
        out = np.full(n, np.nan)
        cnt = kend + 1
        first = np.cumsum(cnt) - cnt  # flat index of each ray's sample 0
        S = int(cnt.sum())
        ray = np.repeat(np.arange(n), cnt)
        k = (np.arange(S) - first[ray]).astype(np.float64)
        t = np.minimum(t0[ray] + k * step[ray], (t0 + span)[ray])
        # RayCaster._f (ray_z - height, xy clamped into the grid) with per-sample columns gathered
        # one by one: gathering (S, 3) rows of o and d cost as much as the height lookup itself.
        gx, gy = self._x, self._y
        px = clip_fast(o[:, 0][ray] + t * d[:, 0][ray], gx[0], gx[-1])
        py = clip_fast(o[:, 1][ray] + t * d[:, 1][ray], gy[0], gy[-1])
        f = (o[:, 2][ray] + t * d[:, 2][ray]) - self._height_inside(px, py)
        f0 = f[first]
        on = f0 == 0.0  # starts exactly on the seabed: hit at t0
        out[on] = t0[on]
        # First sample k >= 1 at or below the seabed, per ray (S where none).
        cand = np.where((f <= 0.0) & (k >= 1.0), np.arange(S), S)
        c = np.minimum.reduceat(cand, first)
        hit = (f0 > 0.0) & (c < S)
        if hit.any():
            j = c[hit]
            h = np.flatnonzero(hit)
            out[h] = self._refine_cell(o[h], d[h], t[j - 1], t[j], f[j - 1], f[j])
        return out

    def _refine_cell(
        self,
        o: NDArray[np.float64],
        d: NDArray[np.float64],
        ta: NDArray[np.float64],
        tb: NDArray[np.float64],
        fa: NDArray[np.float64],
        fb: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """Exact first root ``t`` (m) of ``ray_z - height`` in brackets at most half a cell long.

        A bracket ``[ta, tb]`` with ``f(ta) > 0 >= f(tb)`` spans at most half a cell in x and
        in y, so it crosses at most one x and one y grid line: it splits there into three
        pieces (some empty), each inside one cell, where the bilinear height along the ray
        is a quadratic in ``t``. All three quadratics are solved in closed form at once
        (``(M, 3)`` arrays; fixed cost, no iteration) and the earliest root is kept.
        """
        m = ta.size
        nx = self._x.size
        org = self._slab_lo[:2]
        inv_cell = self._inv_cell
        oxy, dxy = o[:, None, :2], d[:, None, :2]
        pq = d[:, :2] * inv_cell  # cells per metre along the ray, (M, 2)
        ua = (o[:, :2] + ta[:, None] * d[:, :2] - org) * inv_cell
        # Next grid line in the direction of motion; it is strictly ahead (a ray on a line
        # at ta, moving down, reaches the next one a whole cell later, past the bracket).
        line = np.where(pq > 0.0, np.floor(ua) + 1.0, np.ceil(ua) - 1.0)
        # |pq| <= 1e-12 cells/m: the next line is > 1e12 m away (also keeps denormals out).
        tl = np.divide(line - ua, pq, out=np.full((m, 2), np.inf), where=np.abs(pq) > 1e-12)
        T = np.empty((m, 4))
        T[:, 0] = ta
        T[:, 3] = tb
        np.minimum(tl + ta[:, None], tb[:, None], out=T[:, 1:3])
        T[:, 1:3].sort(axis=1)
        a = T[:, :3]
        L = T[:, 1:] - a  # (M, 3) piece lengths, >= 0
        # Each piece's cell, from its midpoint (strictly inside one cell for a non-empty
        # piece); then that cell's interpolant along the ray: f(a + s) = c0 + c1 s + c2 s^2.
        uva = (oxy + a[:, :, None] * dxy - org) * inv_cell  # (M, 3, 2)
        ij = np.floor(uva + (0.5 * L)[:, :, None] * pq[:, None, :])
        np.minimum(np.maximum(ij, 0.0, out=ij), self._cell_hi, out=ij)
        uv = uva - ij
        idx = (ij[..., 1] * nx + ij[..., 0]).astype(np.intp)
        zf = self._zflat
        z00 = zf[idx]
        z10 = zf[idx + 1]
        z01 = zf[idx + nx]
        C = zf[idx + (nx + 1)] - z10 - z01 + z00
        A = z10 - z00
        B = z01 - z00
        u, v = uv[..., 0], uv[..., 1]
        p, q = pq[:, 0:1], pq[:, 1:2]
        c0 = (o[:, 2:3] + a * d[:, 2:3]) - (z00 + A * u + v * (B + C * u))
        c1 = d[:, 2:3] - (A * p + B * q + C * (u * q + v * p))
        c2 = -C * (p * q)
        # Stable quadratic roots (Numerical Recipes form). The sign change on [ta, tb]
        # guarantees a real root in some piece; the earliest root in range is the crossing.
        sq = np.sqrt(np.maximum(c1 * c1 - 4.0 * c2 * c0, 0.0))
        qq = -0.5 * (c1 + np.copysign(sq, c1))
        R = np.full((m, 3, 2), np.inf)
        # Roots beyond 1e12 m are irrelevant; skipping them also avoids overflow.
        aq = np.abs(qq)
        np.divide(c0, qq, out=R[..., 0], where=np.abs(c0) < 1e12 * aq)
        np.divide(qq, c2, out=R[..., 1], where=aq < 1e12 * np.abs(c2))
        tol = (1e-9 * (1.0 + L))[..., None]
        R[(R < -tol) | (R > L[..., None] + tol)] = np.inf
        R = R.min(axis=2) + a  # (M, 3) root t per piece, inf where none
        r = R.min(axis=1)
        # No root in any piece (only by rounding on degenerate pieces): the bracket's secant.
        # (Rays the caller masks out may carry any bracket: divide only proper ones.)
        w = np.divide(fa, fa - fb, out=np.zeros(m), where=(fa > 0.0) & (fb <= 0.0))
        sec = ta + (tb - ta) * w
        r = np.where(r <= tb + 1.0, r, sec)
        return np.minimum(np.maximum(r, ta), tb)

    def _refine(
        self,
        o: NDArray[np.float64],
        d: NDArray[np.float64],
        lo_t: NDArray[np.float64],
        hi_t: NDArray[np.float64],
        lo_f: NDArray[np.float64],
        hi_f: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """Illinois regula falsi on brackets with ``f(lo) > 0 >= f(hi)``; returns the root ``t`` (m)."""
        lo_t, hi_t, lo_f, hi_f = lo_t.copy(), hi_t.copy(), lo_f.copy(), hi_f.copy()
        res = hi_t.copy()
        exact = hi_f == 0.0
        act = np.nonzero(~exact & (hi_t - lo_t > _REFINE_TOL_M))[0]
        # Brackets already tight: take the secant point.
        tight = np.nonzero(~exact & (hi_t - lo_t <= _REFINE_TOL_M))[0]
        if tight.size:
            w = lo_f[tight] / (lo_f[tight] - hi_f[tight])
            res[tight] = lo_t[tight] + w * (hi_t[tight] - lo_t[tight])
        side = np.zeros(lo_t.size, dtype=np.int8)  # which end was kept last time (Illinois)
        for _ in range(_REFINE_MAX_ITER):
            if act.size == 0:
                break
            a, b, fa, fb = lo_t[act], hi_t[act], lo_f[act], hi_f[act]
            w = fa / (fa - fb)
            tm = a + w * (b - a)
            # Guard against a stalled secant by never stepping onto the bracket ends.
            tm = np.clip(tm, a + 0.01 * (b - a), b - 0.01 * (b - a))
            fm = self._f(o[act], d[act], tm)
            pos = fm > 0.0
            # |f| below 1e-7 m: vertically on the seabed to well under the 1 mm target.
            zero = np.abs(fm) <= 1e-7
            sd = side[act]
            # f(tm) > 0: the root is in [tm, b]; if b was kept last time too, halve fb (Illinois).
            new_lo_t = np.where(pos, tm, a)
            new_lo_f = np.where(pos, fm, np.where(sd == -1, 0.5 * fa, fa))
            new_hi_t = np.where(pos, b, tm)
            new_hi_f = np.where(pos, np.where(sd == 1, 0.5 * fb, fb), fm)
            side[act] = np.where(pos, 1, -1)
            lo_t[act], lo_f[act], hi_t[act], hi_f[act] = new_lo_t, new_lo_f, new_hi_t, new_hi_f
            res[act[zero]] = tm[zero]
            width = new_hi_t - new_lo_t
            conv = ~zero & (width <= _REFINE_TOL_M)
            if conv.any():
                c = act[conv]
                w = lo_f[c] / (lo_f[c] - hi_f[c])
                res[c] = lo_t[c] + w * (hi_t[c] - lo_t[c])
            act = act[~zero & ~conv]
        if act.size:  # not converged within the budget: best secant estimate of the bracket
            w = lo_f[act] / (lo_f[act] - hi_f[act])
            res[act] = lo_t[act] + w * (hi_t[act] - lo_t[act])
        return res
