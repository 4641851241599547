"""Tests of auvgp_env.sim.sonar: configuration, beam geometry, ray-cast pings, noise and the MBES model."""

import json

import numpy as np
import pytest

from auvgp_env.sim.sonar import SonarConfig, mbes_model, simulate_pings
from auvgp_env.sim.terrain import Terrain


def _plane(z0=-40.0, gx=0.0, gy=0.0, size=400.0, cell=4.0):
    x = np.arange(0.0, size + 1, cell)
    X, Y = np.meshgrid(x, x)
    return Terrain(z0 + gx * (X - size / 2) + gy * (Y - size / 2), x, x, name="plane")


def _poses(T, z=-20.0, yaw=0.0, roll=0.0, pitch=0.0):
    P = np.zeros((T, 6))
    P[:, 0] = np.linspace(100, 300, T)
    P[:, 1] = 200.0
    P[:, 2] = z
    P[:, 3], P[:, 4], P[:, 5] = roll, pitch, yaw
    return P


def test_beam_geometry():
    cfg = SonarConfig(n_beams=5, swath_deg=120.0)
    th = cfg.beam_angles()
    np.testing.assert_allclose(th, np.deg2rad([-60, -30, 0, 30, 60]), atol=1e-15)
    d = cfg.beam_directions()
    np.testing.assert_allclose(d[2], [0, 0, -1], atol=1e-15)
    np.testing.assert_allclose(d[4], [0, np.sin(np.pi / 3), -0.5], atol=1e-15)  # positive angle to port (+y)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-15)


def test_flat_seabed_ranges_without_noise():
    ter = _plane()
    cfg = SonarConfig(n_beams=31, swath_deg=120.0, range_noise_std=0.0)
    pings = simulate_pings(ter, _poses(7), cfg, np.random.default_rng(0))
    assert pings.beams.shape == (7, 31, 3) and pings.ranges.shape == (7, 31) and pings.valid.all()
    expect = 20.0 / np.cos(cfg.beam_angles())
    # The terrain's ray refinement brackets the hit below 0.1 mm.
    np.testing.assert_allclose(pings.ranges, np.broadcast_to(expect, (7, 31)), atol=2e-4)
    np.testing.assert_allclose(np.linalg.norm(pings.beams, axis=-1), pings.ranges, rtol=1e-12)


def test_pings_land_on_tilted_seabed_with_mounting_and_attitude():
    ter = _plane(gx=0.05, gy=-0.03)
    cfg = SonarConfig(n_beams=64, swath_deg=110.0, range_noise_std=0.0, mount_xyz=(1.0, 0.2, -0.5),
                      mount_rpy=(0.05, -0.1, 0.02))
    P = _poses(9, yaw=0.7, roll=0.03, pitch=-0.04)
    pings = simulate_pings(ter, P, cfg, np.random.default_rng(0))
    pts = mbes_model(P, pings.beams, cfg)
    v = pings.valid
    assert v.mean() > 0.95
    # Georeferenced with the same mounting, each end point lies on the seabed (ray refinement < 0.1 mm).
    h = ter.height(pts[v][:, 0], pts[v][:, 1])
    np.testing.assert_allclose(pts[v][:, 2], h, atol=3e-4)


def test_range_noise_statistics_and_seed():
    ter = _plane()
    cfg = SonarConfig(n_beams=50, swath_deg=90.0, range_noise_std=0.1)
    clean = simulate_pings(ter, _poses(40), SonarConfig(n_beams=50, swath_deg=90.0, range_noise_std=0.0),
                           np.random.default_rng(0))
    a = simulate_pings(ter, _poses(40), cfg, np.random.default_rng(5))
    b = simulate_pings(ter, _poses(40), cfg, np.random.default_rng(5))
    np.testing.assert_array_equal(a.ranges, b.ranges)
    resid = (a.ranges - clean.ranges).ravel()
    # 2000 draws: sample std within 10 % of 0.1 m, mean within 4 standard errors (4 * 0.1 / sqrt(2000)).
    assert np.std(resid) == pytest.approx(0.1, rel=0.1)
    assert abs(np.mean(resid)) < 4 * 0.1 / np.sqrt(resid.size)


def test_no_returns_are_nan_and_masked():
    ter = _plane(z0=-40.0)
    # Max range 30 m at 20 m altitude: only beams within acos(20/30) = 48.2 deg of nadir return.
    cfg = SonarConfig(n_beams=41, swath_deg=160.0, range_noise_std=0.0, max_range=30.0)
    P = _poses(3)
    P[2, 0] = 395.0  # near the east edge, heading east: port/starboard beams still hit (across-track is y)
    P[2, 1] = 5.0  # near the south edge: starboard (negative angles, -y) beams leave the grid
    pings = simulate_pings(ter, P, cfg, np.random.default_rng(0))
    th = cfg.beam_angles()
    inside = np.abs(th) < np.arccos(20.0 / 30.0) - 1e-6
    np.testing.assert_array_equal(pings.valid[0], inside)
    assert np.all(np.isnan(pings.ranges[~pings.valid])) and np.all(np.isnan(pings.beams[~pings.valid]))
    assert np.all(np.isfinite(pings.beams[pings.valid]))
    assert not pings.valid[2, th < -np.deg2rad(20)].any()


@pytest.mark.parametrize(
    "kw, word",
    [({"n_beams": 0}, "n_beams"), ({"n_beams": -3}, "n_beams"), ({"n_beams": 2.5}, "n_beams"),
     ({"swath_deg": 180.0}, "swath_deg"), ({"swath_deg": 0.0}, "swath_deg"), ({"swath_deg": 200.0}, "swath_deg"),
     ({"range_noise_std": -0.1}, "range_noise_std"), ({"max_range": -1.0}, "max_range"),
     ({"ping_rate_hz": 0.0}, "ping_rate_hz"), ({"mount_xyz": (0.0, 1.0)}, "mount_xyz")],
)
def test_config_validation(kw, word):
    with pytest.raises(ValueError, match=word):
        SonarConfig(**kw)


def test_config_json_round_trip():
    cfg = SonarConfig(n_beams=128, swath_deg=100.0, mount_xyz=(1, 2, 3), mount_rpy=(0.1, 0, 0), ping_rate_hz=2.0)
    back = SonarConfig.from_json(cfg.to_json())
    assert back == cfg
    assert json.loads(cfg.to_json())["n_beams"] == 128
    assert cfg.ping_period == 0.5
    with pytest.raises(ValueError, match="unknown"):
        SonarConfig.from_dict({"n_beams": 3, "bogus": 1})


def test_bad_poses():
    with pytest.raises(ValueError, match=r"\(T, 6\)"):
        simulate_pings(_plane(), np.zeros((3, 5)), SonarConfig(), np.random.default_rng(0))


def test_beam_geometry_cache_is_read_only_and_handles_unhashable_configs():
    from auvgp_env.sim.geometry import rotation_matrix
    from auvgp_env.sim.sonar import _beam_geometry

    cfg = SonarConfig(n_beams=8, mount_rpy=(0.0, 0.1, 0.2), mount_xyz=(0.5, 0.0, -0.2))
    d_s, d_b, mount = _beam_geometry(cfg)
    assert _beam_geometry(cfg)[0] is d_s  # cached: the same arrays again
    np.testing.assert_allclose(d_b, cfg.beam_directions() @ rotation_matrix(0.0, 0.1, 0.2).T, rtol=0, atol=1e-15)
    with pytest.raises(ValueError):
        d_s[0, 0] = 1.0  # shared between calls, so read-only
    # A config with list fields (unhashable) is recomputed, not an error.
    lst = SonarConfig(n_beams=8, mount_rpy=[0.0, 0.1, 0.2], mount_xyz=[0.5, 0.0, -0.2])
    np.testing.assert_array_equal(_beam_geometry(lst)[1], d_b)


@pytest.mark.parametrize("bad", [float("nan"), "16", 2.5, 0, True])
def test_bad_beam_counts_are_one_line_errors(bad):
    """issue 16 defect 9: odd --beams values gave tracebacks from int(); now a ValueError naming --beams."""
    with pytest.raises(ValueError, match=r"n_beams \(--beams\)"):
        SonarConfig(n_beams=bad)


@pytest.mark.parametrize("field", ["swath_deg", "range_noise_std", "max_range", "ping_rate_hz"])
def test_non_real_sonar_settings_refused(field):
    """issue 16 defect 8: complex/str settings are refused, not truncated."""
    for bad in (1 + 1j, "1"):
        with pytest.raises(ValueError, match=f"sonar {field} must be a real number"):
            SonarConfig(**{field: bad})
    with pytest.raises(ValueError, match="range_noise_std must be >= 0"):
        SonarConfig(range_noise_std=-0.1)
