"""The demo's own figures: DI vs UI posterior means with their consistency errors, and the environments' frames."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: figures are written to files only
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import ArrayLike, NDArray  # noqa: E402

from maps.colormaps import DEPTH_CMAP, ERROR_CMAP  # noqa: E402
from maps.figures import save_figure  # noqa: E402

__all__ = ["means_figure", "env_frames_figure"]


def _value_range(*arrs: ArrayLike) -> tuple[float, float]:
    """``(min, max)`` over the finite values of ``arrs`` (``(0, 1)`` when there are none)."""
    v = np.concatenate([np.asarray(a, dtype=np.float64).ravel() for a in arrs])
    v = v[np.isfinite(v)]
    return (float(v.min()), float(v.max())) if v.size else (0.0, 1.0)


def means_figure(grids: dict[str, NDArray[np.float64]], extent: Sequence[float], centre_extent: Sequence[float],
                 path: Path) -> Path:
    """DI and UI posterior means (shared depth scale) and both consistency-error maps (m).

    ``grids`` are those of ``auvgp_env.experiments.table1.evaluate_pair``; ``extent`` and
    ``centre_extent`` are ``(xmin, xmax, ymin, ymax)`` of the grid and the unseen centre (m, map frame).
    """
    dlo, dhi = _value_range(grids["truth"], grids["mean_di"], grids["mean_ui"])
    _, ehi = _value_range(grids["error_di"], grids["error_ui"])
    panels = [("true seabed on the evaluation grid", grids["truth"], DEPTH_CMAP, dlo, dhi, "depth z (m)"),
              ("DI SVGP posterior mean", grids["mean_di"], DEPTH_CMAP, dlo, dhi, "depth z (m)"),
              ("UI SVGP posterior mean", grids["mean_ui"], DEPTH_CMAP, dlo, dhi, "depth z (m)"),
              ("consistency error, DI mean vs GT", grids["error_di"], ERROR_CMAP, 0.0, max(ehi, 1e-6), "error (m)"),
              ("consistency error, UI mean vs GT", grids["error_ui"], ERROR_CMAP, 0.0, max(ehi, 1e-6), "error (m)")]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.0 * len(panels), 3.9), dpi=80)
    x0, x1, y0, y1 = (float(v) for v in centre_extent)
    for ax, (title, img, cmap, lo, hi, label) in zip(axes, panels):
        im = ax.imshow(np.asarray(img), origin="lower", extent=tuple(extent), cmap=cmap, vmin=lo, vmax=hi,
                       interpolation="nearest")
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="w", lw=0.8, ls="--")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x east (m)", fontsize=8)
        ax.set_ylabel("y north (m)", fontsize=8)
        ax.tick_params(labelsize=7)
        cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
        cb.set_label(label, fontsize=8)
        cb.ax.tick_params(labelsize=7)
    fig.suptitle("DI vs UI maps (dashed: the unseen centre)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def env_frames_figure(frames: Sequence[tuple[str, NDArray[np.uint8]]], path: Path) -> Path:
    """The last rendered frame (``(H, W, 3)`` RGB) of each environment side by side, titled."""
    fig, axes = plt.subplots(1, len(frames), figsize=(4.8 * len(frames), 4.2), dpi=80, squeeze=False)
    for ax, (title, img) in zip(axes[0], frames):
        ax.imshow(img)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    return save_figure(fig, path)
