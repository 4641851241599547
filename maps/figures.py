"""Map figures of the paper (Fig. 3 a–d and Fig. 4): headless matplotlib (Agg), colourbars with units.

Depths use ``DEPTH_CMAP`` (matplotlib's ``YlGnBu_r``: a sequential, near-monotone-lightness map
from deep navy to pale yellow), so deeper seabed (more negative z) reads darker. Errors and
variances use ``magma`` (perceptually uniform). Every panel is in the map frame (x east, y
north, m) with equal axes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: figures are written to files only
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.image import AxesImage  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from auvgp_env.fileio import atomic_write  # noqa: E402
from maps.colormaps import DEPTH_CMAP, ERROR_CMAP  # noqa: E402

__all__ = [
    "bin_points",
    "figure_maps",
    "figure_variances",
    "save_figure",
]



def bin_points(points: NDArray[np.float64], extent: Sequence[float], shape: tuple[int, int] = (250, 250)) -> NDArray[np.float64]:
    """Mean z (m) of ``points`` ``(N, 3)`` per cell of a ``shape = (ny, nx)`` grid over ``extent``; NaN where empty.

    A point cloud of millions of beams is drawn as this raster: the PNG stays small and the
    image shows exactly where the cloud has data.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3) = (x, y, z) in metres, got {p.shape}")
    x0, x1, y0, y1 = (float(v) for v in extent)
    ny, nx = int(shape[0]), int(shape[1])
    p = p[np.isfinite(p).all(axis=1)]
    i = np.floor((p[:, 0] - x0) / (x1 - x0) * nx).astype(np.intp)
    j = np.floor((p[:, 1] - y0) / (y1 - y0) * ny).astype(np.intp)
    ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
    c = j[ok] * nx + i[ok]
    s = np.bincount(c, weights=p[ok, 2], minlength=nx * ny)
    n = np.bincount(c, minlength=nx * ny)
    out = np.full(nx * ny, np.nan)
    out[n > 0] = s[n > 0] / n[n > 0]
    return out.reshape(ny, nx)


def _panel(fig: Figure, ax: Axes, img: NDArray[np.float64], extent: Sequence[float], title: str, cmap: str,
           vmin: float, vmax: float, label: str, log: bool = False) -> AxesImage:
    box = (float(extent[0]), float(extent[1]), float(extent[2]), float(extent[3]))
    if log:
        im = ax.imshow(img, origin="lower", extent=box, cmap=cmap, norm=LogNorm(vmin=vmin, vmax=vmax),
                       interpolation="nearest")
    else:
        im = ax.imshow(img, origin="lower", extent=box, cmap=cmap, vmin=vmin, vmax=vmax,
                       interpolation="nearest")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x east (m)", fontsize=8)
    ax.set_ylabel("y north (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.set_aspect("equal")
    cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    cb.set_label(label, fontsize=8)
    cb.ax.tick_params(labelsize=7)
    return im


def _range(*arrays: NDArray[np.float64]) -> tuple[float, float]:
    v = np.concatenate([np.asarray(a, dtype=np.float64).reshape(-1) for a in arrays])
    v = v[np.isfinite(v)]
    if v.size == 0:
        return 0.0, 1.0
    lo, hi = float(np.min(v)), float(np.max(v))
    return (lo, hi) if hi > lo else (lo - 0.5, hi + 0.5)


def figure_maps(
    gt_points: NDArray[np.float64],
    dr_points: NDArray[np.float64],
    ui_mean: NDArray[np.float64],
    error_map: NDArray[np.float64],
    extent: Sequence[float],
    title: str = "",
    bins: int = 250,
) -> Figure:
    """The paper's Fig. 3: a) GT bathymetry, b) DR point cloud (training beams), c) UI posterior mean, d) consistency error.

    Args:
        gt_points: ``(N, 3)`` ground-truth point cloud, all beams (m, map frame).
        dr_points: ``(M, 3)`` dead-reckoned training point cloud (m).
        ui_mean: ``(ny, nx)`` UI posterior mean on the evaluation grid over ``extent`` (m).
        error_map: ``(ny', nx')`` consistency error per cell (m), NaN where undefined (Table I
            passes the matched form: UI mean sampled at the GT soundings vs all GT soundings).
        extent: ``(xmin, xmax, ymin, ymax)`` (m).
    a)–c) share one depth colour scale.
    """
    gt_img = bin_points(gt_points, extent, (bins, bins))
    dr_img = bin_points(dr_points, extent, (bins, bins))
    vmin, vmax = _range(gt_img, dr_img, ui_mean)
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.9), dpi=80)
    _panel(fig, axes[0], gt_img, extent, "a) ground-truth bathymetry", DEPTH_CMAP, vmin, vmax, "depth z (m)")
    _panel(fig, axes[1], dr_img, extent, "b) DR point cloud (training beams)", DEPTH_CMAP, vmin, vmax, "depth z (m)")
    _panel(fig, axes[2], np.asarray(ui_mean), extent, "c) UI SVGP posterior mean", DEPTH_CMAP, vmin, vmax, "depth z (m)")
    elo, ehi = _range(error_map)
    _panel(fig, axes[3], np.asarray(error_map), extent, "d) consistency error (matched), UI mean vs GT", ERROR_CMAP, 0.0,
           max(ehi, 1e-6), "error (m)")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def figure_variances(var_di: NDArray[np.float64], var_ui: NDArray[np.float64], extent: Sequence[float],
                     centre_extent: Sequence[float] | None = None, title: str = "") -> Figure:
    """The paper's Fig. 4: DI (left) and UI (right) posterior variance (m²) on the grid, one shared scale.

    The scale is logarithmic (variances span orders of magnitude between the surveyed ring and
    the unseen centre). ``centre_extent`` ``(xmin, xmax, ymin, ymax)`` (m) outlines the unseen centre.
    """
    lo, hi = _range(var_di, var_ui)
    lo = max(lo, hi * 1e-6, 1e-12)  # log scale: no zero or negative variances
    hi = max(hi, lo * 10.0)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.9), dpi=80)
    for ax, v, name in ((axes[0], var_di, "DI"), (axes[1], var_ui, "UI")):
        _panel(fig, ax, np.clip(np.asarray(v, dtype=np.float64), lo, None), extent, f"{name} SVGP posterior variance",
               ERROR_CMAP, lo, hi, "variance (m², log scale)", log=True)
        if centre_extent is not None:
            x0, x1, y0, y1 = centre_extent
            ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="w", lw=0.8, ls="--")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: int = 80) -> Path:
    """Write ``fig`` to ``path`` atomically (PNG unless the suffix names another format) and close it.

    Figures go into an experiment's output folder tree, so missing folders are created and an
    older figure is replaced; a folder, device or other special file at ``path`` is refused.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fmt = p.suffix[1:].lower() or "png"
    try:
        atomic_write(p, lambda f: fig.savefig(f, dpi=dpi, format=fmt), force=True, what="figure")
    finally:
        plt.close(fig)
    return p
