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
  of hundreds of beams) through the marcher together; see ``Terrain.raycast_pings`` (``auvgp_env.sim.raycast``).

Frames and units follow ``docs/architecture.md``: poses ``(E, 6)`` map frame (m, rad), odometry
``(E, 6)`` body frame (m/s, rad/s), beams ``(E, B, 3)`` sensor frame (m).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.dead_reckoning import DRNoise, propagate_poses
from auvgp_env.sim.geometry import rotation_matrix
from auvgp_env.sim.sonar import Pings, SonarConfig, _beam_geometry
from auvgp_env.sim.terrain import Terrain
from auvgp_env.sim.vehicle import MIN_DEPTH

__all__ = ["kinematic_step_batch", "corrupt_step_batch", "simulate_pings_batch"]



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
    ranges = terrain.raycast_pings(o, dirs.reshape(-1, 3), config.max_range, B).reshape(E, B)
    hit = np.isfinite(ranges)
    noise = (np.concatenate([g.standard_normal((1, B)) for g in rngs]) if E else np.zeros((0, B))) \
        * config.range_noise_std
    noisy = np.where(hit, np.maximum(np.where(hit, ranges, 0.0) + noise, 0.0), np.nan)
    valid = hit & (np.where(hit, noisy, np.inf) <= config.max_range)
    noisy = np.where(valid, noisy, np.nan)
    beams = noisy[..., None] * d_sensor[None, :, :]
    return Pings(beams=beams, ranges=noisy, valid=valid)
