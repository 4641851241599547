"""Tests of auvgp_env.sim.planner: line spacing, lawnmower, outer-loops-then-centre survey, transects."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from auvgp_env.sim.planner import Plan, lawnmower, line_spacing_for, outer_loops_then_centre, swath_width, transect


def test_line_spacing_from_swath_and_overlap():
    # 120 deg swath at 20 m altitude: width = 2 * 20 * tan(60 deg) = 69.282 m; 20 % overlap keeps 80 %.
    assert swath_width(120.0, 20.0) == pytest.approx(40.0 * np.sqrt(3.0), rel=1e-12)
    assert line_spacing_for(120.0, 20.0, 0.2) == pytest.approx(0.8 * 40.0 * np.sqrt(3.0), rel=1e-12)
    assert line_spacing_for(90.0, 10.0, 0.0) == pytest.approx(20.0, rel=1e-12)


@pytest.mark.parametrize(
    "args, word",
    [((180.0, 20.0, 0.2), "swath"), ((0.0, 20.0, 0.2), "swath"), ((120.0, -1.0, 0.2), "altitude"),
     ((120.0, 20.0, 1.0), "overlap")],
)
def test_line_spacing_bad_input(args, word):
    with pytest.raises(ValueError, match=word):
        line_spacing_for(*args)


def test_lawnmower_axis_aligned():
    p = lawnmower((0, 100, 0, 50), 10.0, heading=0.0, margin=5.0)
    w = p.waypoints
    # Lines at y = 5, 15, ..., 45 (the 40 m inner height fits 5 lines exactly), alternating direction.
    ys = w[0::2, 1]
    np.testing.assert_allclose(ys, [5, 15, 25, 35, 45], atol=1e-9)
    np.testing.assert_allclose(w[0], [5, 5], atol=1e-9)
    np.testing.assert_allclose(w[1], [95, 5], atol=1e-9)
    np.testing.assert_allclose(w[2], [95, 15], atol=1e-9)
    assert set(p.labels.tolist()) == {"centre"}
    assert p.labels.shape == (w.shape[0] - 1,)


@given(
    heading=st.floats(-np.pi, np.pi),
    spacing=st.floats(3.0, 40.0),
    w=st.floats(50.0, 300.0),
    h=st.floats(50.0, 300.0),
)
def test_lawnmower_stays_inside_and_lines_are_spaced(heading, spacing, w, h):
    p = lawnmower((0, w, 0, h), spacing, heading=heading)
    pts = p.waypoints
    # Clipping to the rectangle is exact up to rounding (1e-6 m).
    assert np.all(pts[:, 0] >= -1e-6) and np.all(pts[:, 0] <= w + 1e-6)
    assert np.all(pts[:, 1] >= -1e-6) and np.all(pts[:, 1] <= h + 1e-6)
    n = np.array([-np.sin(heading), np.cos(heading)])
    offs = pts[0::2] @ n
    # Consecutive lines are exactly one spacing apart across track.
    np.testing.assert_allclose(np.abs(np.diff(offs)), spacing, rtol=1e-9, atol=1e-6)


def test_outer_loops_then_centre_labels_and_geometry():
    ext = (0.0, 600.0, 0.0, 500.0)
    p = outer_loops_then_centre(ext, 120.0, 20.0, overlap=0.2, centre_fraction=0.5)
    codes = p.codes
    # Outer segments first, then only centre segments: one transition.
    assert codes[0] == 0 and codes[-1] == 1
    assert np.count_nonzero(np.diff(codes) != 0) == 1
    centre_pts = p.waypoints[1:][codes == 1]
    margin = 0.5 * swath_width(120.0, 20.0)
    x0, x1, y0, y1 = margin, 600 - margin, margin, 500 - margin
    cx, cy, hx, hy = 300.0, 250.0, 0.25 * (x1 - x0), 0.25 * (y1 - y0)
    # Centre lawnmower lies inside the central rectangle (half the surveyed side).
    assert np.all(np.abs(centre_pts[:, 0] - cx) <= hx + 1e-9)
    assert np.all(np.abs(centre_pts[:, 1] - cy) <= hy + 1e-9)
    outer_pts = p.waypoints[1 : np.argmax(codes == 1)]
    # The first loop flies the rectangle inset by the margin.
    np.testing.assert_allclose(outer_pts[:4], [[x0, y0], [x1, y0], [x1, y1], [x0, y1]], atol=1e-9)
    assert np.all(p.segment_lengths > 0)


def test_outer_loops_bad_input():
    with pytest.raises(ValueError, match="centre_fraction"):
        outer_loops_then_centre((0, 500, 0, 500), 120.0, 20.0, centre_fraction=1.0)
    with pytest.raises(ValueError, match="too small"):
        outer_loops_then_centre((0, 50, 0, 50), 120.0, 20.0)


def test_transect_and_plan_validation():
    p = transect((10.0, 20.0), np.pi / 2, 100.0)
    np.testing.assert_allclose(p.waypoints, [[10, 20], [10, 120]], atol=1e-12)
    assert p.codes.tolist() == [1]
    with pytest.raises(ValueError, match="length"):
        transect((0, 0), 0.0, 0.0)
    with pytest.raises(ValueError, match="label"):
        Plan(np.zeros((3, 2)), np.array(["outer", "bogus"]))
    with pytest.raises(ValueError, match="one label per segment"):
        Plan(np.zeros((3, 2)), np.array(["outer"]))
    # Integer codes are accepted and mapped back to names.
    assert Plan(np.array([[0, 0], [1, 0], [1, 1]]), np.array([0, 1])).labels.tolist() == ["outer", "centre"]
