"""Tests of maps.figures and agents.figures: image sizes, colourbars with units, known-answer helpers."""

import matplotlib.image as mpimg
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.figures import covariance_ellipse, figure_trajectory
from maps.colormaps import DEPTH_CMAP
from maps.figures import bin_points, figure_maps, figure_variances, save_figure

EXT = (0.0, 200.0, 0.0, 100.0)


def _cloud(n=5000, seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.uniform([0, 0], [200, 100], (n, 2))
    return np.column_stack([xy, -40.0 + 10.0 * np.sin(xy[:, 0] / 30.0)])


def _colourbar_labels(fig):
    return [ax.get_ylabel() for ax in fig.axes if ax.get_label() == "<colorbar>"]


def test_figure_maps_four_panels_with_unit_colourbars(tmp_path):
    grid = np.full((20, 40), -40.0)
    err = np.abs(np.random.default_rng(1).normal(size=(20, 40)))
    fig = figure_maps(_cloud(), _cloud(seed=2), grid, err, EXT, title="t")
    assert len(fig.axes) == 8  # 4 panels + 4 colourbars
    assert _colourbar_labels(fig) == ["depth z (m)"] * 3 + ["error (m)"]
    w, h = fig.get_size_inches() * fig.dpi
    p = save_figure(fig, tmp_path / "sub" / "maps.png")
    img = mpimg.imread(p)
    assert img.shape[:2] == (round(h), round(w))  # saved at the figure's own dpi
    assert p.stat().st_size < 300_000


def test_figure_variances_two_panels_share_one_scale(tmp_path):
    a = np.linspace(0.01, 1, 200).reshape(10, 20)
    fig = figure_variances(a, 2 * a, EXT, centre_extent=(50, 150, 25, 75))
    assert len(fig.axes) == 4
    assert _colourbar_labels(fig) == ["variance (m², log scale)"] * 2
    ims = [ax.images[0] for ax in fig.axes if ax.images and ax.get_label() != "<colorbar>"]
    assert ims[0].get_clim() == ims[1].get_clim() == pytest.approx((0.01, 2.0))
    img = mpimg.imread(save_figure(fig, tmp_path / "v.png"))
    assert img.ndim == 3 and img.shape[2] in (3, 4)


def test_depth_colour_map_deeper_is_darker():
    import matplotlib

    cmap = matplotlib.colormaps[DEPTH_CMAP]
    lum = [np.dot(cmap(v)[:3], [0.2126, 0.7152, 0.0722]) for v in np.linspace(0, 1, 11)]
    assert np.all(np.diff(lum) > 0)  # low z (deep) -> dark, monotonically lighter towards shallow


def test_bin_points_known_answer():
    pts = np.array([[1.0, 1.0, -10.0], [1.5, 1.5, -20.0], [3.5, 0.5, -5.0], [9.0, 9.0, 1.0], [np.nan, 0, 0]])
    g = bin_points(pts, (0.0, 4.0, 0.0, 2.0), (2, 4))
    assert g[1, 1] == pytest.approx(-15.0)  # mean of the two points in cell (row y=1, column x=1)
    assert g[0, 3] == pytest.approx(-5.0)
    assert np.isnan(g).sum() == 6  # outside/NaN points are dropped, empty cells NaN
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        bin_points(np.zeros((3, 2)), EXT)


def test_trajectory_figure_panels_and_colourbar(tmp_path):
    t = np.linspace(0, 1, 50)[:, None]
    gt = np.hstack([100 * t, 50 * t])
    dr = gt + [5.0, -3.0]
    panels = [{"map_mean": np.full((30, 30), -30.0) - k, "extent": (-50, 150, -50, 100), "pf_xy": gt + 1.0,
               "final_cov": np.diag([4.0, 1.0]), "title": f"map {k}"} for k in range(2)]
    fig = figure_trajectory(panels, gt, dr)
    assert len(fig.axes) == 3  # two panels, one shared colourbar
    assert _colourbar_labels(fig) == ["map posterior mean depth z (m)"]
    ax = fig.axes[0]
    colours = [line.get_color() for line in ax.get_lines()]
    assert colours[:4] == ["k", "tab:red", "limegreen", "blue"]
    img = mpimg.imread(save_figure(fig, tmp_path / "traj.png"))
    w, h = fig.get_size_inches() * fig.dpi
    assert img.shape[:2] == (round(h), round(w))
    with pytest.raises(ValueError, match="at least one panel"):
        figure_trajectory([], gt, dr)


@given(
    sx=st.floats(0.1, 50.0), sy=st.floats(0.1, 50.0), rho=st.floats(-0.95, 0.95), k=st.floats(0.5, 4.0),
)
def test_covariance_ellipse_lies_on_the_mahalanobis_contour(sx, sy, rho, k):
    c = np.array([[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]])
    e = covariance_ellipse([3.0, -2.0], c, n_sigma=k, n=64)
    d = e - [3.0, -2.0]
    m = np.einsum("ni,ij,nj->n", d, np.linalg.inv(c), d)
    np.testing.assert_allclose(m, k * k, rtol=1e-6)  # exact up to eigen-decomposition round-off
