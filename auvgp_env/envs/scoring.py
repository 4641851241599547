"""The reward's pose error and the checks of actions and observations against their Box spaces."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.geometry import wrap_angle

__all__ = ["pose_error", "pose_error_rows", "check_action", "clip_into", "clip_into_rows", "real_action_array"]


def pose_error(estimate_xy_yaw: ArrayLike, pose_gt: ArrayLike, heading_weight: float) -> tuple[float, float, float]:
    """``(position error (m), |heading error| (rad), reward)`` of an ``[x, y, yaw]`` estimate.

    ``reward = -(sqrt((x - x_gt)² + (y - y_gt)²) + heading_weight * |wrap(yaw - yaw_gt)|)``.
    """
    e = np.asarray(estimate_xy_yaw, dtype=np.float64)
    g = np.asarray(pose_gt, dtype=np.float64)
    # np.hypot, as pose_error_rows: math.hypot rounds differently on some CPUs (measured on 0.6 % of
    # inputs on an AVX-512 machine), and a vector env's rewards are the single env's bit for bit.
    ep = float(np.hypot(e[0] - g[0], e[1] - g[1]))
    eh = float(abs(wrap_angle(e[2] - g[5])))
    return ep, eh, -(ep + float(heading_weight) * eh)


def pose_error_rows(estimate_xy_yaw: NDArray[np.float64], pose_gt: NDArray[np.float64], position_cap: float,
                    heading_weight: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`pose_error` for E rows, with the envs' capped reward: ``(position error (E,) m,
    |heading error| (E,) rad, reward -(min(position error, position_cap) + heading_weight ·
    |heading error|) (E,) m)`` of ``[x, y, yaw]`` estimates ``(E, 3)`` against poses ``(E, 6)``.

    ``np.hypot`` here and in :func:`pose_error`, so a vector env's errors and rewards are the single
    env's bit for bit.
    """
    ep = np.hypot(estimate_xy_yaw[:, 0] - pose_gt[:, 0], estimate_xy_yaw[:, 1] - pose_gt[:, 1])
    eh = np.abs(wrap_angle(estimate_xy_yaw[:, 2] - pose_gt[:, 5]))
    return ep, eh, -(np.minimum(ep, position_cap) + heading_weight * eh)


def real_action_array(action: Any, want: str) -> NDArray[Any]:
    """``action`` as a real numeric array (bool, int or float), else a ValueError ``"<want>, got ..."``.

    None, strings, ragged sequences, complex and object arrays are refused here: complex used to be
    truncated (ComplexWarning) and None/objects reported as "NaN or inf".
    """
    if action is None or isinstance(action, (str, bytes)):
        raise ValueError(f"{want}, got {action!r}")
    try:
        raw = np.asarray(action)
    except (TypeError, ValueError) as exc:  # ragged nested sequences
        raise ValueError(f"{want}, got {action!r} ({exc})") from None
    if np.iscomplexobj(raw) or raw.dtype.kind not in "biuf":
        raise ValueError(f"{want}, got {raw.dtype} values {action!r}")
    return raw


def check_action(action: Any, n: int) -> tuple[NDArray[np.float64], int]:
    """Validate an action for a ``Box(-1, 1, (n,))`` space: ``(clipped float64 action, n clipped)``.

    None, strings, complex or object arrays, NaN/inf or a wrong shape are a ValueError naming
    what an action must be; out-of-bounds values are clipped and counted.
    """
    want = f"action must be {n} real numbers in [-1, 1] (an array of shape ({n},))"
    a = real_action_array(action, want).astype(np.float64).reshape(-1)
    if a.shape != (n,):
        raise ValueError(f"action must have shape ({n},), got {np.shape(action)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action contains NaN or inf: {a.tolist()}; actions must be finite numbers in [-1, 1]")
    c = np.clip(a, -1.0, 1.0)
    return c, int(np.count_nonzero(c != a))


def clip_into_rows(x: NDArray[Any], low: NDArray[Any], high: NDArray[Any]) -> tuple[NDArray[np.float32], NDArray[Any]]:
    """``x`` ``(..., n)`` as float32 inside ``[low, high]`` (NaN → 0 then clipped), and the count
    changed along the last axis (``(...)`` int64; a vector env's per-row clip counts)."""
    x64 = np.asarray(x, dtype=np.float64)
    bad = ~np.isfinite(x64)
    y0 = np.where(bad, 0.0, x64)
    y = np.clip(y0, low, high)
    out = y.astype(np.float32)
    # float32 rounding may step just outside a bound: pin it.
    out = np.minimum(np.maximum(out, low.astype(np.float32)), high.astype(np.float32))
    return out, np.count_nonzero(bad | (y != y0), axis=-1).astype(np.int64)


def clip_into(x: NDArray[Any], low: NDArray[Any], high: NDArray[Any]) -> tuple[NDArray[np.float32], int]:
    """``x`` as float32 inside ``[low, high]`` (NaN → 0 then clipped); returns it and the count changed."""
    out, n = clip_into_rows(x, low, high)
    return out, int(np.sum(n))
