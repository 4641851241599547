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
  exactly as a one-ping call would and runs all the dense pings through the dense kernel
  together (the marcher ones, pings of hundreds of beams, through the marcher together); see
  :func:`_cast_pings`.

Frames and units follow ``docs/architecture.md``: poses ``(E, 6)`` map frame (m, rad), odometry
``(E, 6)`` body frame (m/s, rad/s), beams ``(E, B, 3)`` sensor frame (m).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.dead_reckoning import DRNoise, propagate_poses
from auvgp_env.sim.geometry import rotation_matrix
from auvgp_env.sim.raycast import _DENSE_BUDGET
from auvgp_env.sim.sonar import Pings, SonarConfig, _beam_geometry
from auvgp_env.sim.terrain import Terrain
from auvgp_env.sim.vehicle import MIN_DEPTH

__all__ = ["kinematic_step_batch", "corrupt_step_batch", "simulate_pings_batch"]

# Largest (rays x samples) array one dense cast builds here (floats): pings are grouped in order
# up to it. Measured at 32 beams: 2**16 (0.5 MB temporaries, cache-resident) casts E = 256 pings
# in ~18 ms against ~30 ms for one 2**20 group; E = 64 costs the same at any budget.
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
    ray). A dense ping cast together with pings of more samples gets extra samples that repeat
    its rays' interval end; that end differs from the ping's own last sample only when
    ``t0 + kmax step`` rounds below ``t0 + span``, and those rare rays are recast with their
    ping's own ``kmax``, so every range is bitwise the one-ping cast's.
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
    kping = nsteps.reshape(E, B).max(axis=1).astype(np.int64)  # each ping's kmax, as its own cast finds it
    dense_ping = B * (kping + 1) <= _DENSE_BUDGET
    # Dense pings, grouped in order so that one group's (rays x samples) stays bounded.
    dp = np.nonzero(dense_ping)[0]
    start = 0
    while start < dp.size:
        stop, kmax = start + 1, int(kping[dp[start]])
        while stop < dp.size and (stop + 1 - start) * B * (max(kmax, int(kping[dp[stop]])) + 1) <= _DENSE_BATCH_BUDGET:
            kmax = max(kmax, int(kping[dp[stop]]))
            stop += 1
        pings = dp[start:stop]
        idx = (pings[:, None] * B + np.arange(B)).reshape(-1)
        out[idx] = terrain._raycast_dense(o[idx], d[idx], t0[idx], span[idx], step[idx], valid[idx], kmax)
        # Rays whose own ping stopped sampling short of their interval end (see the docstring).
        kown = np.repeat(kping[pings], B).astype(np.float64)
        short = _sampled_short(t0[idx], span[idx], step[idx], valid[idx], kown, kmax)
        for k in np.unique(kown[short]):  # rare: one recast per distinct ping kmax among them
            sel = idx[short & (kown == k)]
            out[sel] = terrain._raycast_dense(o[sel], d[sel], t0[sel], span[sel], step[sel], valid[sel], int(k))
        start = stop
    mp = np.nonzero(~dense_ping)[0]
    if mp.size:  # pings of many beams: the marcher, which is elementwise per ray
        idx = (mp[:, None] * B + np.arange(B)).reshape(-1)
        for s in range(0, idx.size, _MARCH_CHUNK):
            sel = idx[s:s + _MARCH_CHUNK]
            out[sel] = terrain._raycast_chunk(o[sel], d[sel], t0[sel].copy(), t1[sel].copy())
    return out



def _sampled_short(
    t0: NDArray[np.float64], span: NDArray[np.float64], step: NDArray[np.float64], valid: NDArray[np.bool_],
    kown: NDArray[np.float64], kmax: int,
) -> NDArray[np.bool_]:
    """Rays cast with ``kmax`` samples whose own ping's last sample ``t0 + kown step`` (as the dense
    kernel computes it) falls short of ``t0 + span``: the extra samples would add the interval end."""
    t0v = np.where(valid, t0, 0.0)
    return valid & (kown < kmax) & (t0v + kown * step < t0v + span)
