"""Waypoint plans in the map frame: lawnmower surveys, the paper's "outer loops then centre" survey, transects.

A :class:`Plan` is a polyline of waypoints ``(K, 2)`` (m, map frame) whose ``K-1`` segments each
carry a label, ``"outer"`` (training section of the survey) or ``"centre"`` (validation section),
so that a mission can be split as in Section V of the paper: the SVGP is trained on the outer
loops and its predictions are validated on the unseen centre.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

# A rectangle (xmin, xmax, ymin, ymax) (m, map frame), or an (x, y) pair: numbers, not any array-like,
# so messages can print them as given.
Extent = Sequence[float] | NDArray[np.float64]

__all__ = [
    "LABELS",
    "Plan",
    "lawnmower",
    "line_spacing_for",
    "swath_width",
    "outer_loops_then_centre",
    "transect",
]

# Section code of each label: the value stored in Mission.section.
LABELS: dict[str, int] = {"outer": 0, "centre": 1}


@dataclass(frozen=True)
class Plan:
    """Waypoints ``(K, 2)`` (m, map frame) and one label per segment ``(K-1,)`` (``"outer"``/``"centre"``)."""

    waypoints: NDArray[np.float64]
    labels: NDArray[np.str_]

    def __post_init__(self) -> None:
        w = np.array(self.waypoints, dtype=np.float64, copy=True)
        if w.ndim != 2 or w.shape[1] != 2 or w.shape[0] < 2:
            raise ValueError(f"plan waypoints must have shape (K, 2) with K >= 2, got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise ValueError("plan waypoints must be finite (m)")
        lab = np.asarray(self.labels)
        if lab.dtype.kind in "iu":
            inv = {v: k for k, v in LABELS.items()}
            bad = set(np.unique(lab).tolist()) - set(inv)
            if bad:
                raise ValueError(f"unknown plan label codes {sorted(bad)}; use {LABELS}")
            lab = np.array([inv[int(c)] for c in lab])
        lab = np.asarray(lab, dtype=str)
        if lab.shape != (w.shape[0] - 1,):
            raise ValueError(f"plan needs one label per segment: {w.shape[0] - 1}, got shape {lab.shape}")
        bad = set(np.unique(lab).tolist()) - set(LABELS)
        if bad:
            raise ValueError(f"unknown plan labels {sorted(bad)}; use one of {sorted(LABELS)}")
        w.setflags(write=False)
        lab.setflags(write=False)
        object.__setattr__(self, "waypoints", w)
        object.__setattr__(self, "labels", lab)

    @property
    def codes(self) -> NDArray[np.int8]:
        """Segment labels as section codes ``(K-1,)`` int8 (0 = outer/training, 1 = centre/validation)."""
        return np.array([LABELS[s] for s in self.labels], dtype=np.int8)

    @property
    def segment_lengths(self) -> NDArray[np.float64]:
        """Length of each segment ``(K-1,)`` (m)."""
        return np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1)

    @property
    def length(self) -> float:
        """Total path length (m), corners not rounded."""
        return float(self.segment_lengths.sum())

    def concatenate(self, other: Plan, connector_label: str = "outer") -> Plan:
        """This plan followed by ``other``, joined by a straight connector segment labelled ``connector_label``."""
        w = np.concatenate([self.waypoints, other.waypoints])
        lab = np.concatenate([self.labels, [connector_label], other.labels])
        return Plan(w, lab)


def _check_extent(extent: Extent) -> tuple[float, float, float, float]:
    e = np.asarray(extent, dtype=np.float64).reshape(-1)
    if e.size != 4 or not np.all(np.isfinite(e)) or e[1] <= e[0] or e[3] <= e[2]:
        raise ValueError(f"extent must be finite (xmin, xmax, ymin, ymax) with xmin < xmax and ymin < ymax, got {e}")
    return float(e[0]), float(e[1]), float(e[2]), float(e[3])


def swath_width(swath_deg: float, altitude_m: float) -> float:
    """Across-track width (m) a flat seabed ``altitude_m`` below the sonar sees with a ``swath_deg`` fan."""
    if not (0.0 < swath_deg < 180.0):
        raise ValueError(f"swath_deg must be in (0, 180) degrees, got {swath_deg}")
    if not (altitude_m > 0 and np.isfinite(altitude_m)):
        raise ValueError(f"altitude_m must be a positive altitude above the seabed (m), got {altitude_m}")
    return float(2.0 * altitude_m * np.tan(np.deg2rad(swath_deg) / 2.0))


def line_spacing_for(swath_deg: float, altitude_m: float, overlap: float) -> float:
    """Distance (m) between survey lines so neighbouring swaths overlap by ``overlap`` (fraction of the swath width).

    ``spacing = swath_width * (1 - overlap)`` with ``swath_width = 2 * altitude * tan(swath / 2)``.
    """
    if not (0.0 <= overlap < 1.0):
        raise ValueError(f"overlap must be a fraction in [0, 1), got {overlap}")
    return swath_width(swath_deg, altitude_m) * (1.0 - overlap)


def lawnmower(
    extent: Extent,
    line_spacing: float,
    heading: float = 0.0,
    margin: float = 0.0,
    label: str = "centre",
) -> Plan:
    """Boustrophedon survey of a rectangle: parallel lines ``line_spacing`` (m) apart at ``heading`` (rad, ENU yaw).

    Lines are clipped to the extent shrunk by ``margin`` (m), centred across it, and flown in
    alternating directions; the connectors between lines are straight. Every segment gets ``label``.
    """
    xmin, xmax, ymin, ymax = _check_extent(extent)
    if not (line_spacing > 0 and np.isfinite(line_spacing)):
        raise ValueError(f"line_spacing must be positive (m), got {line_spacing}")
    if not (margin >= 0 and np.isfinite(margin)):
        raise ValueError(f"margin must be >= 0 (m), got {margin}")
    xmin, xmax, ymin, ymax = xmin + margin, xmax - margin, ymin + margin, ymax - margin
    if xmax <= xmin or ymax <= ymin:
        raise ValueError(f"margin {margin} m leaves nothing of the extent {extent}; use a smaller margin")
    d = np.array([np.cos(heading), np.sin(heading)])
    n = np.array([-d[1], d[0]])
    corners = np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]])
    c = corners @ n
    cmin, cmax = float(c.min()), float(c.max())
    n_lines = int(np.floor((cmax - cmin) / line_spacing + 1e-9)) + 1
    offsets = cmin + 0.5 * ((cmax - cmin) - (n_lines - 1) * line_spacing) + line_spacing * np.arange(n_lines)
    # Slab clipping of each line {offset * n + s * d} against the rectangle.
    base = offsets[:, None] * n[None, :]
    lo = np.full(n_lines, -np.inf)
    hi = np.full(n_lines, np.inf)
    for axis, (a, b) in enumerate([(xmin, xmax), (ymin, ymax)]):
        if abs(d[axis]) < 1e-12:
            inside = (base[:, axis] >= a - 1e-9) & (base[:, axis] <= b + 1e-9)
            lo = np.where(inside, lo, np.inf)
            continue
        s1 = (a - base[:, axis]) / d[axis]
        s2 = (b - base[:, axis]) / d[axis]
        lo = np.maximum(lo, np.minimum(s1, s2))
        hi = np.minimum(hi, np.maximum(s1, s2))
    keep = hi - lo > 1e-6
    base, lo, hi = base[keep], lo[keep], hi[keep]
    if base.shape[0] == 0:
        raise ValueError("lawnmower produced no lines; check the extent and line_spacing")
    start = base + lo[:, None] * d
    end = base + hi[:, None] * d
    flip = (np.arange(base.shape[0]) % 2) == 1
    a = np.where(flip[:, None], end, start)
    b = np.where(flip[:, None], start, end)
    w = np.stack([a, b], axis=1).reshape(-1, 2)
    return Plan(w, np.full(w.shape[0] - 1, label))


def _dedupe(w: NDArray[np.float64], labels: list[str]) -> tuple[NDArray[np.float64], list[str]]:
    """Drop zero-length segments (repeated waypoints)."""
    seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
    keep_seg = seg > 1e-9
    keep_pt = np.concatenate([[True], keep_seg])
    return w[keep_pt], [lab for lab, k in zip(labels, keep_seg) if k]


def outer_loops_then_centre(
    extent: Extent,
    swath_deg: float,
    altitude_m: float,
    overlap: float = 0.2,
    centre_fraction: float = 0.5,
    margin: float | None = None,
) -> Plan:
    """The survey of the paper: concentric rectangular loops over the outer ring, then a lawnmower over the centre.

    Args:
        extent: survey area ``(xmin, xmax, ymin, ymax)`` (m, map frame).
        swath_deg: sonar swath (degrees); with ``altitude_m`` (m) and ``overlap`` it sets the line spacing
            (:func:`line_spacing_for`).
        centre_fraction: side of the central (validation) rectangle as a fraction of the side of the
            rectangle the outermost loop flies, in ``(0, 1)``.
        margin: distance (m) of the outermost loop inside the extent; default half the swath width,
            so the outer swath edge reaches the extent's edge on a flat seabed.

    The outer ring is flown as a rectangular spiral (one loop per line spacing, stepping inwards)
    labelled ``"outer"``; the centre rectangle is then covered by a lawnmower labelled ``"centre"``.
    The transit from the last loop to the first centre line is labelled ``"outer"``.
    """
    xmin, xmax, ymin, ymax = _check_extent(extent)
    if not (0.0 < centre_fraction < 1.0):
        raise ValueError(f"centre_fraction must be in (0, 1), got {centre_fraction}")
    spacing = line_spacing_for(swath_deg, altitude_m, overlap)
    width = swath_width(swath_deg, altitude_m)
    if margin is None:
        margin = 0.5 * width
    x0, x1, y0, y1 = xmin + margin, xmax - margin, ymin + margin, ymax - margin
    if x1 <= x0 or y1 <= y0:
        raise ValueError(
            f"the survey extent {extent} is too small for a {width:.1f} m swath (margin {margin:.1f} m); "
            "use a larger area or a lower altitude"
        )
    wx, wy = x1 - x0, y1 - y0
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    ring = 0.5 * (1.0 - centre_fraction) * min(wx, wy)  # width of the outer ring (m)
    # Loops at offsets 0, s, 2s, ... cover the ring out to (n-1) s + width/2 inwards.
    n_loops = max(1, int(np.ceil((ring - 0.5 * width) / spacing - 1e-9)) + 1)
    n_loops = min(n_loops, max(1, int(np.floor((min(wx, wy) / 2) / spacing))))
    # Start on the west side one spacing north of the south-west corner so the first loop closes.
    pts: list[tuple[float, float]] = [(x0, y0 + min(spacing, 0.5 * wy))]
    for i in range(n_loops):  # a handful of loops: waypoint construction, not a hot path
        o = i * spacing
        o_next = o + spacing
        pts += [(x0 + o, y0 + o), (x1 - o, y0 + o), (x1 - o, y1 - o), (x0 + o, y1 - o)]
        if i == n_loops - 1:
            pts.append((x0 + o, y0 + o))  # close the last loop, then transit to the centre
        else:
            pts.append((x0 + o, y0 + o_next))
    w_outer = np.asarray(pts)
    labels = ["outer"] * (len(pts) - 1)
    hx = 0.5 * centre_fraction * wx
    hy = 0.5 * centre_fraction * wy
    centre = lawnmower((cx - hx, cx + hx, cy - hy, cy + hy), spacing, heading=0.0, margin=0.0, label="centre")
    w = np.concatenate([w_outer, centre.waypoints])
    labels = labels + ["outer"] + list(centre.labels)
    w, labels = _dedupe(w, labels)
    return Plan(w, np.asarray(labels))


def transect(start_xy: Sequence[float] | NDArray[np.float64], heading: float, length_m: float, label: str = "centre") -> Plan:
    """A straight line of ``length_m`` (m) from ``start_xy`` (m, map frame) at ``heading`` (rad, ENU yaw)."""
    s = np.asarray(start_xy, dtype=np.float64).reshape(-1)
    if s.size != 2 or not np.all(np.isfinite(s)):
        raise ValueError(f"start_xy must be a finite (x, y) pair (m), got {start_xy}")
    if not (length_m > 0 and np.isfinite(length_m)):
        raise ValueError(f"transect length_m must be positive (m), got {length_m}")
    e = s + length_m * np.array([np.cos(heading), np.sin(heading)])
    return Plan(np.stack([s, e]), np.array([label]))
