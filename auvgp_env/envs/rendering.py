"""Rendering of the auvgp environments: map mean, tracks and particles on a matplotlib canvas.

``"rgb_array"`` draws on a headless Agg canvas (no display, no pyplot) and returns a
``(H, W, 3)`` uint8 frame; ``"human"`` shows the same figure in a pyplot window when the backend
is interactive (on a headless Agg backend it only draws, so a training script never crashes).
The figure is built once per environment and only its artists are updated per frame.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from maps.colormaps import DEPTH_CMAP
from maps.predictor import MapPredictor

if TYPE_CHECKING:  # matplotlib itself loads only when a frame is first drawn
    from matplotlib.backends.backend_agg import FigureCanvasAgg

__all__ = ["TrackRenderer", "RENDER_MODES", "RENDER_FPS"]

RENDER_MODES = ["human", "rgb_array"]
RENDER_FPS = 10
_GRID = 120  # background resolution (nodes per side): one map query of 14 400 points per env


class TrackRenderer:
    """Draws the map mean (bathymetry colour map, colourbar in metres), ground-truth, dead-reckoning
    and estimated tracks, and the particles, in the map frame (x east, y north; metres).

    Args:
        predictor: the map (``predict(xy) -> (mean, var)``) whose mean is the background.
        extent: ``(xmin, xmax, ymin, ymax)`` of the map (m).
        mode: ``"rgb_array"`` or ``"human"``.
        title: figure title.
        size_px: ``(width, height)`` of the frame in pixels.
    """

    def __init__(
        self,
        predictor: MapPredictor,
        extent: tuple[float, float, float, float],
        mode: str,
        title: str = "",
        size_px: tuple[int, int] = (480, 400),
    ) -> None:
        if mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES} or None, got {mode!r}")
        self.mode = mode
        self.extent = (float(extent[0]), float(extent[1]), float(extent[2]), float(extent[3]))
        x0, x1, y0, y1 = self.extent
        gx, gy = np.meshgrid(np.linspace(x0, x1, _GRID), np.linspace(y0, y1, _GRID))
        mean, _ = predictor.predict(np.stack([gx, gy], axis=-1))
        self.background = np.asarray(mean, dtype=np.float64)
        dpi = 80
        figsize = (size_px[0] / dpi, size_px[1] / dpi)
        self._plt: Any = None  # the pyplot module in "human" mode
        self._agg: FigureCanvasAgg | None = None  # the canvas of an "rgb_array" frame
        if mode == "human":
            import matplotlib.pyplot as plt

            self._plt = plt
            self.fig = plt.figure(figsize=figsize, dpi=dpi)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=figsize, dpi=dpi)
            self._agg = FigureCanvasAgg(self.fig)
        ax = self.fig.add_subplot(1, 1, 1)
        self.ax = ax
        finite = np.isfinite(self.background)
        vmin = float(np.min(self.background[finite])) if finite.any() else -1.0
        vmax = float(np.max(self.background[finite])) if finite.any() else 0.0
        im = ax.imshow(self.background, origin="lower", extent=self.extent, cmap=DEPTH_CMAP,
                       vmin=vmin, vmax=vmax if vmax > vmin else vmin + 1.0, interpolation="bilinear")
        cb = self.fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
        cb.set_label("map mean depth z (m)")
        (self._particles,) = ax.plot([], [], ".", color="orange", ms=2, alpha=0.6, label="particles")
        (self._gt,) = ax.plot([], [], "-", color="black", lw=1.5, label="ground truth")
        (self._dr,) = ax.plot([], [], "--", color="red", lw=1.2, label="dead reckoning")
        (self._est,) = ax.plot([], [], "-", color="magenta", lw=1.2, label="estimate")
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        ax.set_title(title, fontsize=9)
        ax.legend(loc="upper right", fontsize=6, framealpha=0.6)
        self.fig.tight_layout()

    @staticmethod
    def _set(line: Any, xy: ArrayLike | None) -> None:
        a = np.empty((0, 2)) if xy is None else np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        line.set_data(a[:, 0], a[:, 1])

    def draw(
        self,
        gt: ArrayLike | None,
        dr: ArrayLike | None,
        estimate: ArrayLike | None,
        particles: ArrayLike | None = None,
        text: str = "",
    ) -> NDArray[np.uint8] | None:
        """Update the tracks ``(n, 2)`` xy (m) and particles; a frame for ``rgb_array``, None for ``human``."""
        self._set(self._gt, gt)
        self._set(self._dr, dr)
        self._set(self._est, estimate)
        self._set(self._particles, particles)
        if text:
            self.ax.set_title(text, fontsize=9)
        if self.mode == "human":
            self.fig.canvas.draw_idle()
            try:
                self._plt.pause(1.0 / RENDER_FPS)
            except Exception:  # noqa: BLE001 - a headless backend cannot show a window; drawing is enough
                self.fig.canvas.draw()
            return None
        assert self._agg is not None  # built with the "rgb_array" figure
        self._agg.draw()
        buf = np.asarray(self._agg.buffer_rgba())
        return np.ascontiguousarray(buf[..., :3], dtype=np.uint8)

    def close(self) -> None:
        """Release the figure."""
        if self._plt is not None:
            self._plt.close(self.fig)
        self.fig = None  # type: ignore[assignment]
