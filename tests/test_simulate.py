"""Tests of auvgp_env.sim.simulate: survey/transect protocol, determinism under a seed, bad input, the CLI."""

import warnings

import numpy as np
import pytest

from auvgp_env.cli import main
from auvgp_env.sim.dead_reckoning import DRNoise
from auvgp_env.sim.mission import Mission
from auvgp_env.sim.simulate import simulate_survey, simulate_transect
from auvgp_env.sim.sonar import SonarConfig
from auvgp_env.sim.terrain import Terrain

SONAR = SonarConfig(n_beams=12, swath_deg=120.0)


@pytest.fixture(scope="module")
def terrain():
    x = np.arange(0.0, 241.0, 3.0)
    X, Y = np.meshgrid(x, x)
    return Terrain(-30.0 + 0.02 * X + 2.0 * np.sin(Y / 30.0), x, x, name="test-plane")


@pytest.mark.portability
def test_same_seed_same_mission_and_streams_are_independent(terrain):
    a = simulate_survey(terrain, seed=7, altitude=10.0, sonar=SONAR)
    b = simulate_survey(terrain, seed=7, altitude=10.0, sonar=SONAR)
    assert a.equals(b)
    c = simulate_survey(terrain, seed=8, altitude=10.0, sonar=SONAR)
    assert not np.array_equal(c.odometry, a.odometry)
    np.testing.assert_array_equal(c.poses_gt, a.poses_gt)  # the ground truth does not depend on the seed
    # Changing the yaw noise level changes the DR but not the sonar noise stream.
    d = simulate_survey(terrain, seed=7, yaw_rate_std=0.0, altitude=10.0, sonar=SONAR)
    np.testing.assert_array_equal(d.ranges, a.ranges)
    np.testing.assert_array_equal(d.depth_attitude, a.depth_attitude)
    # Zero noise: DR equals the truth to the brief's 1e-9 m.
    assert np.abs(d.poses_dr[:, :3] - d.poses_gt[:, :3]).max() <= 1e-9


def test_survey_protocol(terrain):
    m = simulate_survey(terrain, seed=0, altitude=10.0, sonar=SONAR, centre_fraction=0.5)
    train, val = m.split()
    # Outer loops first, then the centre: the section switches exactly once.
    assert m.section[0] == 0 and m.section[-1] == 1 and np.count_nonzero(np.diff(m.section)) == 1
    assert 0.4 < train.mean() < 0.95
    # Altitude mode: ~10 m above the seabed everywhere (smoothing of a gentle seabed: within 1.5 m).
    h = terrain.height(m.poses_gt[:, 0], m.poses_gt[:, 1])
    assert np.abs(m.poses_gt[:, 2] - h - 10.0).max() < 1.5
    # Timing: one ping per second, speed 1.5 m/s.
    np.testing.assert_allclose(np.diff(m.t), 1.0, atol=1e-12)
    assert m.metadata["dr_noise"]["yaw_rate_std"] == 1e-3


def test_drift_grows_with_yaw_noise_on_survey(terrain):
    mean = {}
    for std in (0.0, 1e-3, 2e-3):
        mean[std] = np.mean([
            simulate_survey(terrain, seed=s, yaw_rate_std=std, altitude=10.0, sonar=SONAR).dr_drift()[-1]
            for s in range(8)
        ])
    # Drift ~ sigma * v * T^1.5: metres for ~600 s missions; 8 seeds keep the ordering reliable.
    assert mean[0.0] < 1e-9 < mean[1e-3] < mean[2e-3]


def test_depth_mode_and_transect(terrain):
    m = simulate_transect(terrain, (40.0, 120.0), 0.0, 150.0, seed=1, depth=12.0, sonar=SONAR)
    assert m.metadata["kind"] == "transect"
    assert np.all(m.section == 1)
    assert m.n_pings == 101  # 150 m at 1.5 m/s = 100 s, sampled every 1 s from t = 0
    np.testing.assert_allclose(m.poses_gt[:, 2], -12.0)
    np.testing.assert_allclose(m.poses_gt[:, 1], 120.0, atol=1e-12)
    assert m.valid.mean() > 0.9


@pytest.mark.parametrize(
    "kw, word",
    [({"speed": 0.0}, "speed"), ({"speed": -1.5}, "speed"), ({"altitude": 10.0, "depth": 5.0}, "not both"),
     ({"yaw_rate_std": -1e-3}, "yaw_rate_std"), ({"yaw_rate_std": 1e-3, "dr_noise": DRNoise(yaw_rate_std=2e-3)},
                                                  "contradicts"), ({"depth": 80.0}, "below the mean seabed")],
)
def test_bad_input(terrain, kw, word):
    with pytest.raises(ValueError, match=word):
        simulate_survey(terrain, sonar=SONAR, **kw)


def test_bad_sonar_input(terrain):
    with pytest.raises(ValueError, match="n_beams"):
        simulate_survey(terrain, sonar=SonarConfig(n_beams=0))
    with pytest.raises(ValueError, match="swath"):
        simulate_survey(terrain, sonar=SonarConfig(swath_deg=180.0))


def test_progress_bar(terrain, capsys):
    simulate_transect(terrain, (40.0, 120.0), 0.0, 30.0, depth=12.0, sonar=SONAR, progress=True)
    assert "sonar" in capsys.readouterr().err


def test_cli_survey_and_transect(tmp_path, capsys):
    grid = tmp_path / "grid.npz"
    x = np.arange(0.0, 241.0, 3.0)
    X, Y = np.meshgrid(x, x)
    np.savez(grid, z=-30.0 + 0.02 * X + 2.0 * np.sin(Y / 30.0), x=x, y=x)
    out = tmp_path / "survey.npz"
    rc = main(["simulate", "--terrain", str(grid), "--yaw-noise", "2e-3", "--seed", "4", "--out", str(out),
               "--beams", "10", "--swath-deg", "110", "--altitude", "10", "--speed", "2.0"])
    assert rc == 0
    text = capsys.readouterr().out
    for word in ("pings:", "beams:", "area:", "km^2", "duration:", "final DR drift:"):
        assert word in text
    m = Mission.load(out)
    assert m.n_beams == 10 and m.sonar.swath_deg == 110.0 and m.metadata["yaw_rate_std"] == 2e-3
    assert m.metadata["vehicle"]["speed"] == 2.0 and m.metadata["seed"] == 4
    out2 = tmp_path / "transect.npz"
    rc = main(["simulate", "--terrain", str(grid), "--out", str(out2), "--transect", "--length", "100",
               "--heading-deg", "90", "--beams", "8", "--depth", "15"])
    assert rc == 0
    t = Mission.load(out2)
    assert t.metadata["kind"] == "transect" and t.n_pings == 67  # 100 m / 1.5 m/s = 66.7 s
    # Transect centred on the terrain, heading north.
    np.testing.assert_allclose(t.poses_gt[[0, -1], 0], 120.0, atol=1e-9)


def test_cli_bad_input(tmp_path, capsys):
    out = tmp_path / "x.npz"
    grid = tmp_path / "grid.npz"
    x = np.arange(0.0, 241.0, 3.0)
    np.savez(grid, z=np.full((x.size, x.size), -30.0), x=x, y=x)
    assert main(["simulate", "--terrain", str(grid), "--out", str(out), "--beams", "0"]) == 2
    assert "n_beams" in capsys.readouterr().err
    assert main(["simulate", "--terrain", str(grid), "--out", str(out), "--speed", "-1"]) == 2
    assert "speed" in capsys.readouterr().err
    assert main(["simulate", "--terrain", str(grid), "--out", str(out), "--swath-deg", "180"]) == 2
    assert "swath" in capsys.readouterr().err
    assert not out.exists()


def test_cli_default_terrain_transect(tmp_path, capsys):
    out = tmp_path / "t.npz"
    assert main(["simulate", "--out", str(out), "--transect", "--length", "30", "--beams", "16"]) == 0
    m = Mission.load(out)
    assert m.metadata["terrain"]["name"] != "" and m.n_pings == 21  # 30 m / 1.5 m/s = 20 s
    assert m.valid.mean() > 0.9
    assert "final DR drift" in capsys.readouterr().out


# ---------------------------------------------------------------------- issue 16: guards and messages
def test_long_transect_refused_before_allocating(terrain):
    """issue 16 defect 6: ``--transect --length 1e9`` used 8.8 GB in 40 s; now refused up front."""
    import time

    from auvgp_env.limits import ResourceLimitError

    t0 = time.perf_counter()
    with pytest.raises(ResourceLimitError, match=r"mission of 1e\+09 m .*above the memory limit.*--max-memory"):
        simulate_transect(terrain, (10.0, 10.0), 0.0, 1e9)
    assert time.perf_counter() - t0 < 1.0  # nothing was flown or ray cast
    with pytest.raises(ResourceLimitError, match="1.0 GiB"):
        simulate_transect(terrain, (10.0, 10.0), 0.0, 100.0, sonar=SonarConfig(n_beams=10**7), max_memory="1G")


def test_max_memory_lets_a_small_mission_through_or_refuses_it(terrain):
    from auvgp_env.limits import ResourceLimitError

    m = simulate_transect(terrain, (10.0, 10.0), 0.0, 30.0, sonar=SonarConfig(n_beams=8), max_memory="64M")
    assert m.n_pings == 21
    with pytest.raises(ResourceLimitError):
        simulate_transect(terrain, (10.0, 10.0), 0.0, 30.0, sonar=SonarConfig(n_beams=8), max_memory="1K")


def test_nan_heading_is_reported_as_heading(terrain):
    """issue 16 defect 10: a NaN heading was reported as a bad start_xy."""
    with pytest.raises(ValueError, match="heading must be a finite angle"):
        simulate_transect(terrain, (10.0, 10.0), float("nan"), 30.0)


def test_cli_guards_and_heading(tmp_path, capsys):
    """issue 16 defects 6, 9, 10: --beams 1e7 and --length 1e9 are one-line refusals (exit 2), and
    --heading-deg nan names --heading-deg."""
    out = tmp_path / "x.npz"
    assert main(["simulate", "--out", str(out), "--transect", "--length", "1e9"]) == 2
    err = capsys.readouterr().err
    assert "memory limit" in err and "--max-memory" in err and len(err.strip().splitlines()) == 1
    assert main(["simulate", "--out", str(out), "--beams", "10000000", "--max-memory", "2G"]) == 2
    assert "2.0 GiB" in capsys.readouterr().err
    assert main(["simulate", "--out", str(out), "--transect", "--heading-deg", "nan"]) == 2
    assert "--heading-deg must be a finite angle" in capsys.readouterr().err
    assert main(["simulate", "--out", str(out), "--fill-holes", "nearest"]) == 2
    assert "--fill-holes apply to terrain files" in capsys.readouterr().err
    assert not out.exists()


def test_cli_fill_holes_flag_reaches_the_loader(tmp_path, capsys):
    """issue 16 defect 10: the hole message suggests --fill-holes, and the flag exists."""
    grid = tmp_path / "holes.npz"
    x = np.arange(0.0, 241.0, 3.0)
    z = np.full((x.size, x.size), -30.0)
    z[5, 5] = np.nan
    np.savez(grid, z=z, x=x, y=x)
    out = tmp_path / "m.npz"
    args = ["simulate", "--terrain", str(grid), "--out", str(out), "--transect", "--length", "30", "--beams", "8"]
    assert main(args) == 2
    assert "--fill-holes nearest" in capsys.readouterr().err
    assert main([*args, "--fill-holes", "nearest"]) == 0
    assert out.exists()


def test_transect_leaving_the_terrain_warns(terrain):
    """Issue 16 defect 5: a transect that leaves the terrain (and so any map of it) now warns,
    naming the fraction of its track outside; one inside stays silent."""
    with pytest.warns(UserWarning, match=r"leaves the terrain: 33\.7 % of its track \(34 of 101 pings\)"):
        # From x = 140 m east at 1.5 m/s on a 240 m terrain: pings 67..100 (x > 240 m) are off.
        simulate_transect(terrain, (140.0, 120.0), 0.0, 150.0, seed=1, depth=12.0, sonar=SONAR)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        simulate_transect(terrain, (40.0, 120.0), 0.0, 150.0, seed=1, depth=12.0, sonar=SONAR)
