"""One simulation step of E vehicles at once: kinematics, navigation-sensor noise, and one ping each.

The batched forms of :func:`auvgp_env.sim.vehicle.kinematic_step`,
:func:`auvgp_env.sim.dead_reckoning.corrupt_step` and :func:`auvgp_env.sim.sonar.simulate_pings`
that a vector environment steps its E episodes with (``ActiveLocalization``'s vector env). Row
``k`` of every output equals the single-vehicle function's output for vehicle ``k`` **bit for
bit** (tested in ``tests/test_vehicle_batch.py``), so a batched episode is the same episode:

* the geometry is the same elementwise float64 arithmetic, evaluated on ``(E, ...)`` arrays;
* every random draw comes from row ``k``'s own ``numpy.random.Generator`` (``rngs[k]``), with
  the call, shape and order the single function uses (a loop over vehicles for the draws only);
* the E pings are cast as **one** batched ray cast (``E·B`` rays). The terrain's ray caster picks
  a path per call (a dense small-batch path for one ping, a marcher for large batches; they
  agree to < 0.1 mm, not bitwise), so :func:`simulate_pings_batch` makes the choice per ping
  exactly as a one-ping call would, casts all the dense pings' rays together with the dense
  path's samples, values and root (each ray sampled only over its own interval: a ragged
  sample array, ~1.5x faster than the ``(rays, kmax)`` rectangle) and the marcher pings (pings
  of hundreds of beams) through the marcher together; see :func:`_cast_pings`.

Frames and units follow ``docs/architecture.md``: poses ``(E, 6)`` map frame (m, rad), odometry
``(E, 6)`` body frame (m/s, rad/s), beams ``(E, B, 3)`` sensor frame (m).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.dead_reckoning import DRNoise, propagate_poses
from auvgp_env.sim.geometry import rotation_matrix
from auvgp_env.sim.raycast import _DENSE_BUDGET, clip_fast
from auvgp_env.sim.sonar import Pings, SonarConfig, _beam_geometry
from auvgp_env.sim.terrain import Terrain
from auvgp_env.sim.vehicle import MIN_DEPTH

__all__ = ["kinematic_step_batch", "corrupt_step_batch", "simulate_pings_batch"]

# Samples per dense cast here: rays are cast in groups of about this many samples, so the
# temporaries (0.5 MB each) stay cache-resident; measured at 32 beams, one 2**20-sample group
# cast E = 256 pings ~1.7x slower than groups of 2**16.
_DENSE_BATCH_BUDGET = 1 << 16
# Rays per marcher call (the ray caster's own chunk).
_MARCH_CHUNK = 16384


def _poses(poses: ArrayLike, name: str = "poses") -> NDArray[np.float64]:
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 6:
        raise ValueError(f"{name} must have shape (E, 6) [x, y, z, roll, pitch, yaw], got {P.shape}")
    return P


def _rows(v: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    """``v`` as an ``(n,)`` float64 array (a scalar broadcasts), else a ValueError naming it."""
    a = np.asarray(v, dtype=np.float64)
    if a.ndim == 0:
        return np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{name} must be a scalar or have shape ({n},) (one per vehicle), got {a.shape}")
    return a


def _check_rngs(rngs: Sequence[np.random.Generator], n: int) -> None:
    if len(rngs) != n or not all(isinstance(g, np.random.Generator) for g in rngs):
        raise ValueError(f"rngs must be {n} numpy.random.Generator objects (one per vehicle, row order), "
                         f"got {len(rngs)} items")


def kinematic_step_batch(
    poses: ArrayLike,
    speed: ArrayLike,
    yaw_rate: ArrayLike,
    dt: float,
    terrain: Terrain,
    altitude: float,
    min_depth: float = MIN_DEPTH,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`auvgp_env.sim.vehicle.kinematic_step` for E vehicles: next poses ``(E, 6)`` and true odometry ``(E, 6)``.

    ``speed`` (m/s) and ``yaw_rate`` (rad/s) are ``(E,)`` or scalars, ``dt`` (s) and ``altitude``
    (m) shared. Each vehicle holds ``[speed, 0, w]`` and ``yaw_rate`` over ``dt``; the heave ``w``
    reaches ``altitude`` above the seabed below the horizontal end point (never above
    ``-min_depth``; off the terrain the depth is held). Roll and pitch are zero.
    """
    P = _poses(poses)
    n = P.shape[0]
    u = _rows(speed, n, "speed")
    r = _rows(yaw_rate, n, "yaw_rate")
    c, s = np.cos(P[:, 5]), np.sin(P[:, 5])
    xn, yn = P[:, 0] + c * u * dt, P[:, 1] + s * u * dt
    h = terrain.height(xn, yn)
    # altitude_hold_depth: min(h + altitude, -min_depth) over the terrain, the current z off it
    z_hold = np.where(np.isfinite(h), np.minimum(h + altitude, -min_depth), P[:, 2])
    w = (z_hold - P[:, 2]) / dt
    odo = np.zeros((n, 6))
    odo[:, 0] = u
    odo[:, 2] = w
    odo[:, 5] = r
    new = propagate_poses(P, odo, dt)
    new[:, 3:5] = 0.0
    return new, odo


def corrupt_step_batch(
    odometry_true: ArrayLike, poses_true: ArrayLike, noise: DRNoise, rngs: Sequence[np.random.Generator],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`auvgp_env.sim.dead_reckoning.corrupt_step` for E vehicles: noisy odometry ``(E, 6)`` and ``[z, roll, pitch]`` ``(E, 3)``.

    ``odometry_true`` ``(E, 6)`` body frame, ``poses_true`` ``(E, 6)`` map frame at the step's
    end; row ``k`` draws its 9 normals (6 odometry, then depth, roll, pitch) from ``rngs[k]``
    with the single function's one ``standard_normal(9)`` call.
    """
    odo = _poses(odometry_true, "odometry_true")
    P = _poses(poses_true, "poses_true")
    if odo.shape != P.shape:
        raise ValueError(f"odometry_true {odo.shape} and poses_true {P.shape} must have the same number of rows")
    _check_rngs(rngs, P.shape[0])
    e = np.stack([g.standard_normal(9) for g in rngs]) if len(rngs) else np.zeros((0, 9))
    return odo + e[:, :6] * noise.odometry_std, P[:, 2:5] + e[:, 6:] * noise.sensor_std


def simulate_pings_batch(
    terrain: Terrain, poses: ArrayLike, config: SonarConfig, rngs: Sequence[np.random.Generator],
) -> Pings:
    """:func:`auvgp_env.sim.sonar.simulate_pings` of one ping from each of E poses, by one batched ray cast.

    ``poses`` ``(E, 6)`` true poses (map frame); ping ``k``'s range noise is drawn from
    ``rngs[k]`` (one ``standard_normal((1, B))`` call, as a one-pose ``simulate_pings`` draws it).
    Returns :class:`auvgp_env.sim.sonar.Pings` with leading axis E: ``beams`` ``(E, B, 3)``
    sensor frame (m), ``ranges`` ``(E, B)`` (m), ``valid`` ``(E, B)``; no-returns are NaN / False.
    """
    P = _poses(poses)
    if not np.all(np.isfinite(P)):
        raise ValueError("poses must be finite (no NaN/inf)")
    E, B = P.shape[0], config.n_beams
    _check_rngs(rngs, E)
    d_sensor, d_body, mount = _beam_geometry(config)
    R = rotation_matrix(P[:, 3], P[:, 4], P[:, 5])
    origin = P[:, :3] + R @ mount
    dirs = np.einsum("tij,bj->tbi", R, d_body)
    o = np.broadcast_to(origin[:, None, :], dirs.shape).reshape(-1, 3)
    ranges = _cast_pings(terrain, o, dirs.reshape(-1, 3), config.max_range, B).reshape(E, B)
    hit = np.isfinite(ranges)
    noise = (np.concatenate([g.standard_normal((1, B)) for g in rngs]) if E else np.zeros((0, B))) \
        * config.range_noise_std
    noisy = np.where(hit, np.maximum(np.where(hit, ranges, 0.0) + noise, 0.0), np.nan)
    valid = hit & (np.where(hit, noisy, np.inf) <= config.max_range)
    noisy = np.where(valid, noisy, np.nan)
    beams = noisy[..., None] * d_sensor[None, :, :]
    return Pings(beams=beams, ranges=noisy, valid=valid)


def _cast_pings(
    terrain: Terrain, o: NDArray[np.float64], d: NDArray[np.float64], max_range: float, B: int,
) -> NDArray[np.float64]:
    """Ranges ``(E·B,)`` (m, NaN = miss) of E pings of B rays each, each ping as ``terrain.raycast`` casts it alone.

    ``Terrain.raycast`` on one ping normalises the directions, clips each ray to the slab where a
    hit is possible, and takes its dense path when ``B * (kmax + 1) <= _DENSE_BUDGET`` (``kmax``
    the ping's largest sample count), else the marcher. The same decision is made per ping here
    (the ray caster's private kernels are called directly for that; they are elementwise per
    ray). Dense pings go through :func:`_cast_dense` together, marcher pings through the marcher
    together, so every range is bitwise the one-ping cast's.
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
    t0, t1 = terrain._clip_interval(o, d, rmax)
    valid = t1 >= t0
    span = np.maximum(t1 - t0, 0.0)
    step = terrain._march_step(d, span)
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
            out[r] = _cast_dense(terrain, o[r], d[r], t0[r], span[r], step[r], kend[start:stop])
            start = stop
    mp = np.flatnonzero(~dense)
    if mp.size:  # pings of many beams: the marcher, which is elementwise per ray
        for s in range(0, mp.size, _MARCH_CHUNK):
            sel = mp[s:s + _MARCH_CHUNK]
            out[sel] = terrain._raycast_chunk(o[sel], d[sel], t0[sel].copy(), t1[sel].copy())
    return out


def _cast_dense(
    terrain: Terrain, o: NDArray[np.float64], d: NDArray[np.float64], t0: NDArray[np.float64],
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
    gx, gy = terrain._x, terrain._y
    px = clip_fast(o[:, 0][ray] + t * d[:, 0][ray], gx[0], gx[-1])
    py = clip_fast(o[:, 1][ray] + t * d[:, 1][ray], gy[0], gy[-1])
    f = (o[:, 2][ray] + t * d[:, 2][ray]) - terrain._height_inside(px, py)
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
        out[h] = terrain._refine_cell(o[h], d[h], t[j - 1], t[j], f[j - 1], f[j])
    return out
