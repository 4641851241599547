"""Straight survey lines of a mission, and the held-out-lines split behind map calibration.

A user has no ground truth, so a map's variance is checked on soundings it was not trained on:
whole straight *survey lines* held out of training (``auvgp train-map --holdout-lines K``), which
``auvgp calibrate-map`` (``maps.calibrate``) then scores. Missions store no line labels (the plan's
segment labels are only ``outer``/``centre``), so lines are found from the track itself:

* a ping is *turning* where the dead-reckoned heading rate ``|dψ/dt|`` exceeds ``turn_rate_rad_s``
  (0.02 rad/s by default: straight legs of the simulated surveys stay below 0.004 rad/s, turns
  reach 0.1 rad/s);
* a *line* is a maximal run of non-turning pings in one mission section, at least ``min_length_m``
  long (along the DR track); its id counts the lines in mission order from 0;
* turning pings and short runs belong to no line (``-1``) and always stay in training.

The DR heading is used, as a user would: the truth is not needed. Every K-th line (ids
``K−1, 2K−1, ...``) of the training section is held out.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.mission import SECTION_OUTER, Mission
from auvgp_env.uncertainty.inputs import UncertainInputs

__all__ = ["segment_lines", "mission_lines", "holdout_line_ids", "heldout_pings", "point_ping_index", "holdout_record",
           "pings_of_lines", "TURN_RATE_RAD_S", "MIN_LINE_LENGTH_M"]

TURN_RATE_RAD_S = 0.02
MIN_LINE_LENGTH_M = 50.0


def segment_lines(t: ArrayLike, xy: ArrayLike, yaw: ArrayLike, section: ArrayLike | None = None, *,
                  turn_rate_rad_s: float = TURN_RATE_RAD_S, min_length_m: float = MIN_LINE_LENGTH_M) -> NDArray[np.int64]:
    """Line id of every ping ``(T,)`` (−1: turning, short run): see the module docstring.

    Args:
        t: ``(T,)`` ping times (s), increasing.
        xy: ``(T, 2)`` track positions (m, map frame) for the line lengths.
        yaw: ``(T,)`` heading (rad).
        section: ``(T,)`` mission section codes; a line never crosses a section change. None: one section.
    """
    tt = np.asarray(t, dtype=np.float64).reshape(-1)
    p = np.asarray(xy, dtype=np.float64)
    psi = np.asarray(yaw, dtype=np.float64).reshape(-1)
    T = tt.size
    if p.shape != (T, 2) or psi.size != T:
        raise ValueError(f"segment_lines needs t (T,), xy (T, 2), yaw (T,): got {tt.shape}, {p.shape}, {psi.shape}")
    if not (np.isfinite(tt).all() and np.isfinite(p).all() and np.isfinite(psi).all()):
        raise ValueError("segment_lines: t, xy and yaw must be finite")
    if not (turn_rate_rad_s > 0 and min_length_m >= 0):
        raise ValueError(f"turn_rate_rad_s must be > 0 and min_length_m >= 0, got {turn_rate_rad_s}, {min_length_m}")
    sec = np.zeros(T, dtype=np.int64) if section is None else np.asarray(section).astype(np.int64).reshape(-1)
    if sec.size != T:
        raise ValueError(f"section must have {T} entries, got {sec.size}")
    if T < 2:
        return np.full(T, -1, dtype=np.int64)
    rate = np.gradient(np.unwrap(psi), tt)
    straight = np.abs(rate) <= turn_rate_rad_s
    new_run = np.r_[True, (straight[1:] != straight[:-1]) | (sec[1:] != sec[:-1])]
    run = np.cumsum(new_run) - 1
    step = np.r_[0.0, np.hypot(*np.diff(p, axis=0).T)]
    step[new_run] = 0.0  # a run's length starts at its first ping
    length = np.bincount(run, weights=step)
    is_line = np.bincount(run, weights=straight.astype(np.float64)) > 0  # runs are all straight or all turning
    is_line &= length >= min_length_m
    line_of_run = np.where(is_line, np.cumsum(is_line) - 1, -1)
    return line_of_run[run].astype(np.int64)


def mission_lines(mission: Mission, **kwargs: Any) -> NDArray[np.int64]:
    """:func:`segment_lines` of a mission's DR track (poses_dr x, y, yaw) and sections."""
    return segment_lines(mission.t, mission.poses_dr[:, :2], mission.poses_dr[:, 5], mission.section, **kwargs)


def holdout_line_ids(line_of_ping: ArrayLike, section: ArrayLike, every: int) -> NDArray[np.int64]:
    """Ids of the held-out lines: every ``every``-th line of the training section (ids K−1, 2K−1, ... in order)."""
    k = int(every)
    if k < 2:
        raise ValueError(f"--holdout-lines K must be >= 2 (hold out every K-th line; K=1 would leave nothing to "
                         f"train on), got {every}")
    lp = np.asarray(line_of_ping).reshape(-1)
    sec = np.asarray(section).reshape(-1)
    train_lines = np.unique(lp[(lp >= 0) & (sec == SECTION_OUTER)])
    if train_lines.size < k:
        raise ValueError(f"the training section has {train_lines.size} straight survey lines, fewer than K={k}: "
                         "nothing to hold out; use a smaller --holdout-lines")
    return train_lines[k - 1::k].astype(np.int64)


def pings_of_lines(line_of_ping: ArrayLike, line_ids: ArrayLike) -> NDArray[np.bool_]:
    """``(T,)`` mask of the pings on any of ``line_ids``."""
    return np.isin(np.asarray(line_of_ping).reshape(-1), np.asarray(line_ids, dtype=np.int64))


def heldout_pings(mission: Mission, every: int) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
    """``(line id of every ping (T,), held-out line ids, held-out ping mask (T,))`` of ``mission``:
    every ``every``-th straight line of its training section (:func:`holdout_line_ids`)."""
    lines = mission_lines(mission)
    held_ids = holdout_line_ids(lines, mission.section, every)
    return lines, held_ids, pings_of_lines(lines, held_ids)


def point_ping_index(points_metadata: dict[str, Any], n_points: int) -> tuple[NDArray[np.int64], Mission]:
    """Ping index of every point of a ``maps.points_io.load_points`` result, and its mission.

    Works for points loaded from a mission (its DR cloud of the training section) or from a UI
    dataset with ``mission=`` (the training section of that mission); the order is the one
    ``load_points`` returns. Anything else is a ``ValueError``: held-out lines need the mission.
    """
    kind = points_metadata.get("kind")
    if kind == "mission":
        mission = Mission.load(points_metadata["source"])
        _, ping, _ = mission.point_cloud(source="dr", subset="train", return_index=True)
    elif kind == "ui" and points_metadata.get("mission"):
        mission = Mission.load(points_metadata["mission"])
        ui = UncertainInputs.load(points_metadata["source"])
        train, _ = mission.split()
        ping = ui.ping_index[train[ui.ping_index]]
    else:
        raise ValueError("held-out survey lines need the mission: pass a mission .npz, or a UI dataset with "
                         "--mission (a point cloud has no track to find lines in)")
    ping = np.asarray(ping, dtype=np.int64)
    if ping.size != n_points:
        raise ValueError(f"internal: {ping.size} ping indices for {n_points} points (the files changed while read?)")
    return ping, mission


def holdout_record(mission: Mission, mission_path: str, line_of_ping: NDArray[np.int64],
                   held: NDArray[np.int64], every: int, n_train: int, n_held: int) -> dict[str, Any]:
    """The ``metadata["holdout"]`` record: which lines were held out, how they were found, and counts."""
    first = {int(i): int(np.flatnonzero(line_of_ping == i)[0]) for i in held}
    last = {int(i): int(np.flatnonzero(line_of_ping == i)[-1]) for i in held}
    return {
        "method": "heading", "turn_rate_rad_s": TURN_RATE_RAD_S, "min_length_m": MIN_LINE_LENGTH_M,
        "every": int(every), "line_ids": [int(i) for i in held],
        "ping_ranges": [[first[int(i)], last[int(i)]] for i in held],
        "n_lines_training_section": int(np.unique(line_of_ping[(line_of_ping >= 0)
                                                               & (mission.section == SECTION_OUTER)]).size),
        "mission": os.path.abspath(mission_path), "mission_n_pings": int(mission.n_pings),
        "n_train_points": int(n_train), "n_heldout_points": int(n_held),
    }
