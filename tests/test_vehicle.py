"""Tests of auvgp_env.sim.vehicle: path following, speed and turn-rate bounds, depth/altitude modes, odometry."""

import numpy as np
import pytest

from auvgp_env.sim.dead_reckoning import integrate_odometry
from auvgp_env.sim.geometry import wrap_angle
from auvgp_env.sim.planner import Plan, lawnmower, outer_loops_then_centre
from auvgp_env.sim.terrain import Terrain
from auvgp_env.sim.vehicle import MIN_DEPTH, VehicleConfig, altitude_hold_depth, cap_depth, follow_plan, kinematic_step


def _tilted(slope_x=0.05, z0=-40.0, size=400.0):
    x = np.arange(0.0, size + 1, 4.0)
    y = np.arange(0.0, size + 1, 4.0)
    X, _ = np.meshgrid(x, y)
    return Terrain(z0 + slope_x * (X - size / 2), x, y, name="tilted")


def _square_plan():
    w = np.array([[50.0, 50.0], [350.0, 50.0], [350.0, 350.0], [50.0, 350.0]])
    return Plan(w, np.array(["outer", "outer", "centre"]))


def test_constant_speed_and_turn_rate_bound_depth_mode():
    cfg = VehicleConfig(speed=1.5, depth=10.0, altitude=None, max_turn_rate_deg=6.0)
    tr = follow_plan(_square_plan(), cfg, dt=0.5)
    P = tr.poses
    step = np.linalg.norm(np.diff(P[:, :2], axis=0), axis=1)
    # Chord of an arc is shorter than its arc length by < (0.75 m)^3 / (24 R^2) ~ 1e-4 m with R = 14.3 m.
    np.testing.assert_allclose(step, 1.5 * 0.5, atol=1e-3)
    yaw_rate = np.abs(wrap_angle(np.diff(P[:, 5]))) / 0.5
    assert yaw_rate.max() <= np.deg2rad(6.0) * (1 + 1e-9)
    assert np.all(P[:, 2] == -10.0) and np.all(P[:, 3:5] == 0.0)
    # Total time = filleted path length / speed: 900 m minus two corners of (2 - pi/2) R each.
    R = cfg.turn_radius
    length = 900.0 - 2 * (2 - np.pi / 2) * R
    assert tr.t[-1] == pytest.approx(length / 1.5, abs=0.5)
    # Ends near the last waypoint (within one step).
    assert np.linalg.norm(P[-1, :2] - [50, 350]) <= 0.75 + 1e-9
    # Sections come from the plan labels: the last segment is 'centre'.
    assert tr.section[0] == 0 and tr.section[-1] == 1
    assert np.all(np.diff(tr.section) >= 0)


def test_true_odometry_integrates_to_ground_truth():
    ter = _tilted()
    plan = outer_loops_then_centre(ter.extent, 120.0, 15.0, overlap=0.2)
    tr = follow_plan(plan, VehicleConfig(altitude=15.0), dt=1.0, terrain=ter)
    Q = integrate_odometry(tr.poses[0], tr.odometry, tr.t)
    err = np.abs(Q - tr.poses)
    err[:, 3:] = np.abs(wrap_angle(Q[:, 3:] - tr.poses[:, 3:]))
    # The brief's requirement: zero-noise DR == GT to <= 1e-9 m (rounding leaves ~1e-12).
    assert err[:, :3].max() <= 1e-9
    assert err[:, 3:].max() <= 1e-12
    # Odometry is a forward-moving vehicle: u ~ speed, small v, w.
    assert np.median(tr.odometry[1:, 0]) == pytest.approx(1.5 / np.cos(np.arctan(0.05)), rel=1e-3)


def test_altitude_mode_follows_tilted_plane():
    ter = _tilted(slope_x=0.05)
    plan = lawnmower((40, 360, 40, 360), 60.0)
    tr = follow_plan(plan, VehicleConfig(altitude=20.0, smoothing_m=10.0), dt=1.0, terrain=ter)
    h = ter.height(tr.poses[:, 0], tr.poses[:, 1])
    alt = tr.poses[:, 2] - h
    # Smoothing a linear profile changes nothing away from the ends and the turns: altitude within 0.5 m.
    mid = slice(20, -20)
    assert np.median(np.abs(alt[mid] - 20.0)) < 0.05
    assert np.max(np.abs(alt[mid] - 20.0)) < 2.0
    # Pitch follows the slope: climbing eastwards (+x) at 5 % means pitch = -atan(0.05).
    east = np.abs(wrap_angle(tr.poses[:, 5])) < 1e-6
    assert np.median(tr.poses[east, 4]) == pytest.approx(-np.arctan(0.05), abs=1e-4)


def test_tight_corners_slow_down_instead_of_breaking_turn_rate():
    # Connector of 5 m between lines is shorter than 2 turn radii: the vehicle must slow in those turns.
    plan = lawnmower((0, 200, 0, 20), 5.0)
    cfg = VehicleConfig(speed=1.5, depth=5.0, altitude=None, max_turn_rate_deg=6.0)
    tr = follow_plan(plan, cfg, dt=0.25)
    assert tr.n_slowed_turns > 0
    yaw_rate = np.abs(wrap_angle(np.diff(tr.poses[:, 5]))) / 0.25
    assert yaw_rate.max() <= np.deg2rad(6.0) * (1 + 1e-9)


@pytest.mark.parametrize("speed", [0.0, -1.0, np.nan])
def test_bad_speed(speed):
    with pytest.raises(ValueError, match="speed"):
        VehicleConfig(speed=speed)


def test_bad_modes_and_tracks():
    with pytest.raises(ValueError, match="exactly one"):
        VehicleConfig(depth=10.0, altitude=10.0)
    with pytest.raises(ValueError, match="needs the terrain"):
        follow_plan(_square_plan(), VehicleConfig(altitude=10.0), dt=1.0)
    ter = _tilted(size=100.0)
    with pytest.raises(ValueError, match="leaves the terrain"):
        follow_plan(_square_plan(), VehicleConfig(altitude=10.0), dt=1.0, terrain=ter)
    with pytest.raises(ValueError, match="dt"):
        follow_plan(_square_plan(), VehicleConfig(depth=5.0, altitude=None), dt=0.0)
    back = Plan(np.array([[0.0, 0.0], [100.0, 0.0], [0.0, 0.0]]), np.array(["outer", "outer"]))
    with pytest.raises(ValueError, match="turns back"):
        follow_plan(back, VehicleConfig(depth=5.0, altitude=None), dt=1.0)


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=25)
@given(
    pts=st.lists(st.tuples(st.floats(0.0, 300.0), st.floats(0.0, 300.0)), min_size=2, max_size=7),
    speed=st.floats(0.3, 3.0),
    rate=st.floats(2.0, 20.0),
)
def test_random_plans_respect_bounds_and_odometry_is_exact(pts, speed, rate):
    w = np.asarray(pts)
    seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
    if np.any(seg < 1.0):
        return  # repeated waypoints are rejected by design (tested above)
    d = np.diff(w, axis=0)
    turn = np.abs(wrap_angle(np.diff(np.arctan2(d[:, 1], d[:, 0]))))
    if np.any(turn > np.pi - 1e-3):
        return  # exact reversals are rejected by design
    plan = Plan(w, np.array(["outer"] * (len(w) - 1)))
    cfg = VehicleConfig(speed=speed, depth=10.0, altitude=None, max_turn_rate_deg=rate)
    try:
        tr = follow_plan(plan, cfg, dt=1.0)
    except ValueError as exc:
        assert "too short" in str(exc) or "turns back" in str(exc)
        return
    P = tr.poses
    step = np.linalg.norm(np.diff(P[:, :2], axis=0), axis=1)
    # Never faster than cruise speed (chords are never longer than arcs); 1e-9 m for rounding.
    assert step.max() <= speed * 1.0 + 1e-9
    yaw_rate = np.abs(wrap_angle(np.diff(P[:, 5])))
    assert yaw_rate.max() <= np.deg2rad(rate) * (1 + 1e-9) + 1e-12
    Q = integrate_odometry(P[0], tr.odometry, tr.t)
    assert np.abs(Q[:, :3] - P[:, :3]).max() <= 1e-9


def test_altitude_mode_stays_below_the_surface_over_shoals():
    x = np.arange(0.0, 301.0, 5.0)
    X, _ = np.meshgrid(x, x)
    ter = Terrain(-40.0 + 35.0 * np.exp(-(((X - 150.0) / 30.0) ** 2)), x, x, name="shoal")  # rises to -5 m
    plan = Plan(np.array([[10.0, 150.0], [290.0, 150.0]]), np.array(["outer"]))
    tr = follow_plan(plan, VehicleConfig(altitude=20.0, min_depth=3.0), dt=1.0, terrain=ter)
    assert tr.poses[:, 2].max() <= -3.0
    assert tr.n_depth_limited > 0
    # Away from the shoal it flies at the commanded altitude.
    assert tr.poses[0, 2] - ter.height(10.0, 150.0) == pytest.approx(20.0, abs=0.1)


def test_cap_depth_and_altitude_hold_depth():
    z, capped = cap_depth(np.array([-1.0, -2.0, -30.0]))
    assert z.tolist() == [-MIN_DEPTH, -2.0, -30.0] and capped.tolist() == [True, False, False]
    assert VehicleConfig().min_depth == MIN_DEPTH
    t = _tilted(slope_x=0.0, z0=-40.0)
    assert altitude_hold_depth(t, 100.0, 100.0, 20.0, -5.0) == pytest.approx(-20.0)
    assert altitude_hold_depth(t, 100.0, 100.0, 39.0, -5.0) == -MIN_DEPTH  # capped below the surface
    assert altitude_hold_depth(t, -1e4, 100.0, 20.0, -7.5) == -7.5  # off the terrain: hold depth


def test_kinematic_step_moves_level_at_altitude():
    t = _tilted()
    pose = np.array([100.0, 200.0, -30.0, 0.0, 0.0, 0.3])
    new, odo = kinematic_step(pose, 1.5, 0.1, 2.0, t, 20.0)
    assert np.hypot(*(new[:2] - pose[:2])) == pytest.approx(3.0, abs=1e-12)
    assert new[5] == pytest.approx(0.5, abs=1e-12) and new[3] == 0.0 and new[4] == 0.0
    h = t.height(np.array([new[0]]), np.array([new[1]]))[0]
    assert new[2] == pytest.approx(h + 20.0, abs=1e-9)
    assert odo[[0, 1, 3, 4, 5]].tolist() == [1.5, 0.0, 0.0, 0.0, 0.1]
    assert odo[2] == pytest.approx((new[2] - pose[2]) / 2.0)
