"""Trajectory figure of the paper's Fig. 6: GT (black), DR (red), PF (green), final PF covariance (blue) over the map mean.

Headless matplotlib (Agg). The map mean is drawn with ``maps.figures.DEPTH_CMAP`` (deeper =
darker) with a depth colourbar (m); axes are the map frame (x east, y north, m).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: figures are written to files only
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from numpy.typing import ArrayLike, NDArray  # noqa: E402

from maps.colormaps import DEPTH_CMAP  # noqa: E402

__all__ = ["covariance_ellipse", "figure_trajectory"]


def covariance_ellipse(mean_xy: ArrayLike, cov_xy: ArrayLike, n_sigma: float = 2.0, n: int = 100) -> NDArray[np.float64]:
    """``(n, 2)`` points of the ``n_sigma`` ellipse of a 2-D Gaussian (m, map frame).

    ``cov_xy`` ``(2, 2)`` must be symmetric; tiny negative eigenvalues (round-off) are clipped to 0.
    """
    mu = np.asarray(mean_xy, dtype=np.float64).reshape(2)
    c = np.asarray(cov_xy, dtype=np.float64)
    if c.shape != (2, 2) or not np.all(np.isfinite(c)):
        raise ValueError(f"cov_xy must be a finite (2, 2) covariance (m²), got shape {c.shape}")
    w, v = np.linalg.eigh(0.5 * (c + c.T))
    a = np.linspace(0.0, 2.0 * np.pi, int(n))
    circle = np.stack([np.cos(a), np.sin(a)], axis=1)
    return mu + float(n_sigma) * (circle * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def figure_trajectory(
    panels: Sequence[dict[str, Any]],
    gt_xy: ArrayLike,
    dr_xy: ArrayLike,
    margin_m: float = 60.0,
    n_sigma: float = 2.0,
    title: str = "",
) -> Figure:
    """One panel per map: its posterior mean under the GT, DR and PF trajectories.

    Args:
        panels: dicts with ``map_mean`` ``(ny, nx)`` (m), ``extent`` ``(xmin, xmax, ymin, ymax)``
            of that grid (m), ``pf_xy`` ``(T, 2)`` (m), ``final_cov`` ``(2, 2)`` (m²) and ``title``.
        gt_xy, dr_xy: ``(T, 2)`` ground-truth and dead-reckoned positions (m).
        margin_m: view = trajectories' bounding box + this margin (m).
        n_sigma: size of the final covariance ellipse (σ).
    All panels share one depth colour scale and one colourbar.
    """
    gt = np.asarray(gt_xy, dtype=np.float64)
    dr = np.asarray(dr_xy, dtype=np.float64)
    if not panels:
        raise ValueError("figure_trajectory needs at least one panel")
    allxy = np.concatenate([gt, dr] + [np.asarray(p["pf_xy"], dtype=np.float64) for p in panels])
    lo = allxy.min(axis=0) - margin_m
    hi = allxy.max(axis=0) + margin_m
    vals = np.concatenate([np.asarray(p["map_mean"], dtype=np.float64).reshape(-1) for p in panels])
    vals = vals[np.isfinite(vals)]
    vmin, vmax = (float(vals.min()), float(vals.max())) if vals.size else (0.0, 1.0)
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels) + 1.0, 5.0), dpi=80, squeeze=False)
    im: Any = None
    for ax, p in zip(axes[0], panels):
        im = ax.imshow(p["map_mean"], origin="lower", extent=tuple(p["extent"]), cmap=DEPTH_CMAP, vmin=vmin, vmax=vmax)
        ax.plot(gt[:, 0], gt[:, 1], color="k", lw=1.6, label="ground truth")
        ax.plot(dr[:, 0], dr[:, 1], color="tab:red", lw=1.3, label="dead reckoning")
        pf = np.asarray(p["pf_xy"], dtype=np.float64)
        ax.plot(pf[:, 0], pf[:, 1], color="limegreen", lw=1.3, label="SVGP-PF")
        e = covariance_ellipse(pf[-1], p["final_cov"], n_sigma)
        ax.plot(e[:, 0], e[:, 1], color="blue", lw=1.4, label=f"final PF {n_sigma:g}σ")
        ax.plot(*gt[0], "ko", ms=4)
        ax.plot(*pf[0], "o", color="limegreen", ms=4)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_title(p.get("title", ""), fontsize=9)
        ax.set_xlabel("x east (m)", fontsize=8)
        ax.set_ylabel("y north (m)", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].legend(loc="upper left", fontsize=7, framealpha=0.8)
    cb = fig.colorbar(im, ax=list(axes[0]), fraction=0.03, pad=0.02)
    cb.set_label("map posterior mean depth z (m)", fontsize=8)
    cb.ax.tick_params(labelsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig
