"""Tests of auvgp_env.sim.faults and the fault matrix (issue 16, "Fault injection").

The matrix: every fault of :class:`FaultConfig` x {mission replay (file round trip), uncertainty
propagation, map training, the SVGP-PF (run_localization), each env}. For each cell: no NaN/inf
where the output must be finite, the counts downstream match the injected counts, and the refusals
are the documented clear ``ValueError`` s (docs/reliability.md lists the behaviour of each cell).
Tiny data (a 60 m transect, 32 beams, oracle map, few particles) keeps the file well under a minute.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import auvgp_env  # noqa: F401  (registers the env ids)
import auvgp_env.envs.active_localization as active_mod
from agents.localize import run_localization
from agents.pf_agent import PFSettings, make_pf_agent
from auvgp_env.cli import main
from auvgp_env.sim.dead_reckoning import integrate_odometry
from auvgp_env.sim.faults import (
    FaultConfig,
    FaultCounts,
    inject_faults,
    inject_odometry_faults,
    inject_ping_faults,
    repair_stamps,
    with_faults,
)
from auvgp_env.sim.mission import Mission
from auvgp_env.sim.simulate import simulate_transect
from auvgp_env.sim.sonar import SonarConfig
from auvgp_env.sim.terrain_gen import make_terrain
from auvgp_env.uncertainty.propagate import propagate_mission
from maps.ground_truth import GroundTruthPredictor
from maps.train import TrainConfig, train_map

# One fault per row of the matrix, at rates high enough that every test mission gets some.
FAULTS: dict[str, FaultConfig] = {
    "none": FaultConfig(),
    "dropped_pings": FaultConfig(drop_ping_rate=0.3),
    "nan_beams": FaultConfig(nan_beam_rate=0.1),
    "inf_beams": FaultConfig(inf_beam_rate=0.1),
    "outliers": FaultConfig(outlier_beam_rate=0.05, outlier_magnitude_m=20.0),
    "repeated_stamps": FaultConfig(repeated_stamp_rate=0.2),
    "out_of_order": FaultConfig(out_of_order_rate=0.2),
    "odometry_gaps": FaultConfig(odometry_gap_rate=0.1, odometry_gap_length=3),
    "odometry_gaps_hold": FaultConfig(odometry_gap_rate=0.1, odometry_gap_fill="hold"),
    "odometry_spikes": FaultConfig(odometry_spike_rate=0.2, odometry_spike_magnitude=2.0),
    "other_area": FaultConfig(map_offset_m=(2000.0, 0.0)),  # 2 km east of a 1 km map: no overlap
    "all": FaultConfig(drop_ping_rate=0.1, nan_beam_rate=0.05, inf_beam_rate=0.05, outlier_beam_rate=0.05,
                       odometry_gap_rate=0.05, odometry_spike_rate=0.05, repeated_stamp_rate=0.1,
                       out_of_order_rate=0.1),
}
STAMP_FAULTS = {"repeated_stamps", "out_of_order", "all"}
REPLAY_IDS = ("auvgp_env/TerrainLocalization-v0", "auvgp_env/FilterTuning-v0")
ENV_KW = {"map_path": "oracle", "beams_per_ping": 16, "n_particles": 50}


@pytest.fixture(scope="module")
def terrain():
    return make_terrain("hills_and_ridges", 0)


@pytest.fixture(scope="module")
def mission(terrain) -> Mission:
    # 41 pings x 32 beams in the middle of the 1 km map: every beam returns.
    m = simulate_transect(terrain, np.array([300.0, 300.0]), 0.5, 60.0, seed=1, sonar=SonarConfig(n_beams=32),
                          yaw_rate_std=1e-3)
    assert m.n_valid == m.n_pings * m.n_beams
    return m


@pytest.fixture(scope="module")
def faulty(mission) -> dict[str, tuple[Mission, FaultCounts]]:
    return {name: inject_faults(mission, cfg, 7) for name, cfg in FAULTS.items()}


def _replayable(m: Mission, name: str) -> Mission:
    """The mission the replay consumers get: stamp faults repaired first (the documented route)."""
    return repair_stamps(m)[0] if name in STAMP_FAULTS else m


def _dropped(clean: Mission, f: Mission) -> np.ndarray:
    """Pings that returned beams in ``clean`` and none in ``f`` (the dropped pings; same order)."""
    return clean.valid.any(axis=1) & ~f.valid.any(axis=1)


# ----------------------------------------------------------------------------------- the module
def test_no_faults_is_an_identical_copy(mission):
    f, c = inject_faults(mission, FaultConfig(), 0)
    assert c.total == 0 and not FaultConfig().any
    for name in ("t", "poses_gt", "poses_dr", "odometry", "beams", "ranges", "valid", "section"):
        np.testing.assert_array_equal(getattr(f, name), getattr(mission, name))
    assert f is not mission and f.beams is not mission.beams


def test_same_seed_same_faults_other_seed_other_faults(mission):
    cfg = FAULTS["all"]
    a, ca = inject_faults(mission, cfg, 3)
    b, cb = inject_faults(mission, cfg, np.random.default_rng(3))
    c, cc = inject_faults(mission, cfg, 4)
    assert ca == cb and a.equals(b)
    assert not (a.n_pings == c.n_pings and np.array_equal(a.beams, c.beams, equal_nan=True))


@pytest.mark.parametrize("name", sorted(FAULTS))
def test_counts_match_the_data(name, mission, faulty):
    f, c = faulty[name]
    cfg = FAULTS[name]
    if name != "none":
        assert c.total > 0, "the test rates must inject at least one fault"
    r = _replayable(f, name)
    finite = np.all(np.isfinite(r.beams), axis=-1)
    assert np.count_nonzero(r.valid & np.isnan(r.beams).any(-1)) == c.nan_beams
    assert np.count_nonzero(r.valid & np.isinf(r.beams).any(-1)) == c.inf_beams
    assert np.array_equal(np.isnan(r.ranges[r.valid]), np.isnan(r.beams[r.valid]).any(-1))
    assert int(_dropped(mission, r).sum()) == c.dropped_pings
    moved = r.valid & finite & (np.abs(r.ranges - mission.ranges) > 1.0)  # outliers move >= 1 m; noise does not
    assert int(moved.sum()) == c.outlier_beams
    if c.outlier_beams:
        np.testing.assert_allclose(np.abs(r.ranges - mission.ranges)[moved], cfg.outlier_magnitude_m, rtol=1e-9)
        # the end point moved along its beam: the range is the norm of the new end point
        np.testing.assert_allclose(np.linalg.norm(r.beams[moved], axis=-1), r.ranges[moved], rtol=1e-12)
    gap = np.all(r.odometry == 0.0, axis=1)[1:] if cfg.odometry_gap_fill == "zero" else None
    if gap is not None:
        assert int(gap.sum()) == c.odometry_gap_rows
    assert c.map_moved == int(cfg.moves_map)
    assert f.metadata["faults"]["counts"] == c.as_dict()
    if name not in STAMP_FAULTS:
        assert f.n_pings == mission.n_pings and c.repeated_stamps == c.out_of_order_stamps == 0


@pytest.mark.parametrize("name", ["repeated_stamps", "out_of_order", "all"])
def test_repair_stamps_restores_the_order_exactly(name, mission, faulty):
    """Repeated stamps add rows, swaps reorder them; repair_stamps undoes both and counts them."""
    f, c = faulty[name]
    assert f.n_pings == mission.n_pings + c.repeated_stamps
    assert not np.all(np.diff(f.t) > 0)
    r, rc = repair_stamps(f)
    assert (rc.repeated_stamps, rc.out_of_order_stamps) == (c.repeated_stamps, c.out_of_order_stamps)
    np.testing.assert_array_equal(r.t, mission.t)
    if name != "all":  # "all" also corrupts beams and odometry; the stamps alone must round trip bitwise
        for k in ("poses_gt", "poses_dr", "odometry", "beams", "valid", "section"):
            np.testing.assert_array_equal(getattr(r, k), getattr(mission, k))
    assert repair_stamps(mission)[0] is mission


def test_other_area_moves_the_track_rigidly(mission):
    f, c = inject_faults(mission, FaultConfig(map_offset_m=(50.0, -20.0), map_rotation_deg=90.0), 0)
    d0 = np.linalg.norm(np.diff(mission.poses_gt[:, :2], axis=0), axis=1)
    d1 = np.linalg.norm(np.diff(f.poses_gt[:, :2], axis=0), axis=1)
    np.testing.assert_allclose(d1, d0, atol=1e-9)  # a rigid motion keeps step lengths (1e-9 m: rounding)
    np.testing.assert_allclose(f.poses_gt[0, :2], mission.poses_gt[0, :2] + [50.0, -20.0], atol=1e-9)
    np.testing.assert_allclose(np.cos(f.poses_gt[:, 5] - mission.poses_gt[:, 5]), 0.0, atol=1e-12)
    np.testing.assert_array_equal(f.beams, mission.beams)
    # body-frame odometry is unchanged, so the moved DR is still the integral of the odometry
    np.testing.assert_allclose(integrate_odometry(f.poses_dr[0], f.odometry, f.t)[:, :2], f.poses_dr[:, :2], atol=1e-6)
    assert c.map_moved == 1


def test_odometry_gaps_zero_and_hold():
    odo = np.tile(np.array([1.0, 0.1, 0.0, 0.0, 0.0, 0.01]), (200, 1))
    odo[:, 0] += np.arange(200) * 1e-3  # distinct rows, so a held row is recognisable
    odo[0] = 0.0
    z, cz = inject_odometry_faults(odo, FaultConfig(odometry_gap_rate=0.05, odometry_gap_length=4), 1)
    h, ch = inject_odometry_faults(odo, FaultConfig(odometry_gap_rate=0.05, odometry_gap_length=4,
                                                    odometry_gap_fill="hold"), 1)
    gap = ~np.all(z == odo, axis=1)
    assert cz.odometry_gap_rows == ch.odometry_gap_rows == int(gap.sum()) > 0
    assert np.all(z[gap] == 0.0)
    k = np.nonzero(gap)[0]
    prev = np.array([max(j for j in range(i) if not gap[j]) for i in k])  # last good row (test-only loop)
    np.testing.assert_array_equal(h[k], odo[prev])
    np.testing.assert_array_equal(z[0], odo[0])  # row 0 is never touched


def test_odometry_spikes_and_one_step():
    odo = np.zeros((500, 6))
    s, c = inject_odometry_faults(odo, FaultConfig(odometry_spike_rate=0.1, odometry_spike_magnitude=2.0), 0)
    spk = np.any(s != 0.0, axis=1)
    assert int(spk.sum()) == c.odometry_spikes > 0
    np.testing.assert_allclose(np.hypot(s[spk, 0], s[spk, 1]), 2.0, rtol=1e-12)
    one, c1 = inject_odometry_faults(np.ones(6), FaultConfig(odometry_gap_rate=1.0), 0)
    assert one.shape == (6,) and np.all(one == 0.0) and c1.odometry_gap_rows == 1


def test_ping_faults_on_one_ping_and_a_stack():
    rng = np.random.default_rng(0)
    beams = rng.normal(0, 1, (32, 3)) + [0.0, 0.0, -30.0]
    valid = np.ones(32, bool)
    valid[:4] = False
    beams[:4] = np.nan
    cfg = FaultConfig(nan_beam_rate=0.2, inf_beam_rate=0.2, outlier_beam_rate=0.2)
    b, v, c = inject_ping_faults(beams, valid, cfg, 1)
    assert b.shape == beams.shape and np.array_equal(v, valid)
    assert np.count_nonzero(np.isnan(b[v]).any(-1)) == c.nan_beams
    assert np.count_nonzero(np.isinf(b[v]).any(-1)) == c.inf_beams
    assert c.nan_beams + c.inf_beams + c.outlier_beams <= 28
    b2, v2, c2 = inject_ping_faults(np.broadcast_to(beams, (50, 32, 3)), np.broadcast_to(valid, (50, 32)),
                                    FaultConfig(drop_ping_rate=0.5), 2)
    dropped = ~v2.any(axis=1)
    assert int(dropped.sum()) == c2.dropped_pings > 0 and np.all(np.isnan(b2[dropped]))
    with pytest.raises(ValueError, match=r"beams must be \(\.\.\., B, 3\)"):
        inject_ping_faults(beams[:, :2], valid, cfg, 0)


@pytest.mark.parametrize("bad, match", [
    ({"drop_ping_rate": 1.5}, "drop_ping_rate must be a fraction in"),
    ({"nan_beam_rate": -0.1}, "nan_beam_rate must be a fraction in"),
    ({"nan_beam_rate": float("nan")}, "nan_beam_rate must be a finite real number"),
    ({"drop_ping_rate": "0.1"}, "drop_ping_rate must be a finite real number"),
    ({"outlier_magnitude_m": None}, "outlier_magnitude_m must be a finite real number"),
    ({"nan_beam_rate": 0.6, "outlier_beam_rate": 0.6}, "one fault per beam"),
    ({"outlier_magnitude_m": 0.0}, "outlier_magnitude_m must be"),
    ({"odometry_gap_length": 0}, "odometry_gap_length must be an integer"),
    ({"odometry_gap_fill": "nan"}, "odometry_gap_fill must be one of"),
    ({"map_offset_m": (1.0, math.inf)}, "map_offset_m must be a finite"),
    ({"map_offset_m": (1.0, 2.0, 3.0)}, "map_offset_m must be a finite"),
    ({"map_rotation_deg": math.nan}, "map_rotation_deg must be a finite real number"),
])
def test_config_validation_names_the_field(bad, match):
    with pytest.raises(ValueError, match=match):
        FaultConfig(**bad)


def test_dict_form_and_unknown_fields():
    assert with_faults({"nan_beam_rate": 0.1}) == FaultConfig(nan_beam_rate=0.1)
    assert with_faults(None) == FaultConfig()
    cfg = FaultConfig(drop_ping_rate=0.2)
    assert with_faults(cfg) is cfg
    with pytest.raises(ValueError, match=r"unknown fault fields \['nan_rate'\]"):
        with_faults({"nan_rate": 0.1})
    with pytest.raises(ValueError, match="must be a FaultConfig or a dict"):
        with_faults([0.1])  # type: ignore[arg-type]


@given(st.floats(0, 0.5), st.floats(0, 0.25), st.floats(0, 0.25), st.floats(0, 0.5), st.floats(0, 0.5),
       st.integers(0, 2**31))
def test_property_counts_always_match(drop, nan, outl, rep, order, seed):
    """Random rates and seeds: every count equals what is in the data; stamps always repair."""
    rng = np.random.default_rng(seed % 1000)
    T, B = 30, 8
    t = np.arange(T, dtype=np.float64)
    beams = np.stack([np.zeros((T, B)), rng.uniform(-5, 5, (T, B)), -rng.uniform(10, 40, (T, B))], -1)
    zeros6 = np.zeros((T, 6))
    m = Mission(t=t, poses_gt=zeros6, poses_dr=zeros6, odometry=zeros6, odometry_true=zeros6,
                depth_attitude=np.zeros((T, 3)), beams=beams, ranges=np.linalg.norm(beams, axis=-1),
                valid=np.ones((T, B), bool), section=np.zeros(T, np.int8), sonar=SonarConfig(n_beams=B))
    cfg = FaultConfig(drop_ping_rate=drop, nan_beam_rate=nan, outlier_beam_rate=outl, repeated_stamp_rate=rep,
                      out_of_order_rate=order)
    f, c = inject_faults(m, cfg, seed)
    r, rc = repair_stamps(f)
    np.testing.assert_array_equal(r.t, t)
    assert (rc.repeated_stamps, rc.out_of_order_stamps) == (c.repeated_stamps, c.out_of_order_stamps)
    assert np.count_nonzero(r.valid & np.isnan(r.beams).any(-1)) == c.nan_beams
    assert int((~r.valid.any(axis=1)).sum()) == c.dropped_pings


# ----------------------------------------------------------------------------------- the matrix
@pytest.mark.parametrize("name", sorted(FAULTS))
def test_matrix_replay_file_round_trip(name, faulty, tmp_path):
    """Faulty missions (inf beams included) survive save/load bitwise."""
    f, _ = faulty[name]
    f.save(tmp_path / "m.npz")
    assert Mission.load(tmp_path / "m.npz").equals(f)


@pytest.mark.parametrize("name", sorted(FAULTS))
def test_matrix_propagation(name, mission, faulty):
    """Non-finite and dropped beams are skipped and counted; outputs finite, covariances PSD.
    Non-increasing stamps are refused with the dead-reckoning error until repaired."""
    f, c = faulty[name]
    if name in STAMP_FAULTS:
        with pytest.raises(ValueError, match="strictly increasing"):
            propagate_mission(f)
    r = _replayable(f, name)
    ui = propagate_mission(r)
    lost = int(mission.valid[_dropped(mission, r)].sum())
    assert ui.stats["n_beams"] == len(ui) == mission.n_valid - c.nan_beams - c.inf_beams - lost
    assert ui.stats["n_skipped_nan"] == r.valid.size - len(ui)
    for a in (ui.mean, ui.cov, ui.dr_points):
        assert np.all(np.isfinite(a))
    assert np.linalg.eigvalsh(ui.cov).min() >= -1e-9  # PSD up to rounding of sigma-point sums (m²)


@pytest.mark.parametrize("name", sorted(FAULTS))
def test_matrix_training(name, faulty):
    """Training drops the non-finite points of a faulty point cloud, says how many, and trains."""
    f, c = faulty[name]
    pts = _replayable(f, name).point_cloud("dr")
    cfg = TrainConfig(mode="di", num_inducing=8, batch_size=256, max_steps=3, use_stopping=False)
    smap = train_map(pts[:, :2], pts[:, 2], config=cfg, progress=False)
    msgs = " ".join(smap.metadata["messages"])
    bad = c.nan_beams + c.inf_beams
    if bad:
        assert f"dropped {bad} of {len(pts)} training points with NaN/inf" in msgs
    else:
        assert "NaN/inf" not in msgs
    mean, var = smap.predict(pts[:50, :2][np.all(np.isfinite(pts[:50]), axis=1)])
    assert np.all(np.isfinite(mean)) and np.all(var > 0)


@pytest.mark.parametrize("name", sorted(FAULTS))
def test_matrix_particle_filter(name, terrain, mission, faulty):
    """The SVGP-PF on the oracle map: finite estimates, every ping accounted for, dropped pings
    are predict-only steps, a mission of another area fails its updates."""
    f, c = faulty[name]
    pred = GroundTruthPredictor(terrain)
    agent = make_pf_agent(pred, PFSettings(particles=100, beams_per_ping=16), f.sonar)
    r = _replayable(f, name)
    res = run_localization(r, agent, seed=0)
    assert np.all(np.isfinite(res.estimates)) and np.all(np.isfinite(res.covariances))
    d = res.diagnostics
    assert d["n_updates"] + d["n_predict_only"] + d["n_failed_updates"] == r.n_pings
    assert d["n_predict_only"] == c.dropped_pings
    if name == "other_area":  # every update is on the GP prior: failed, counted off-map, the filter lost
        assert d["n_updates"] == 0 and d["n_failed_updates"] == d["n_offmap_updates"] == r.n_pings
        assert d["n_lost"] >= 1 and res.summary()["lost"]
        # lost -> DR propagation: the estimate stays at the DR offset, no divergence (20 m start + DR drift)
        assert res.rmse_xyz < 40.0
    else:
        assert d["n_offmap_updates"] == 0
    if name in ("none", "nan_beams", "inf_beams", "dropped_pings", "odometry_spikes"):
        assert res.rmse_xyz < 5.0  # converges from the 20 m start on the true seabed (fault-free: ~1 m)


@pytest.mark.parametrize("name", ["out_of_order", "repeated_stamps"])
def test_matrix_particle_filter_refuses_stamp_faults(terrain, faulty, name):
    """Without repair, a backwards or repeated stamp is a clear ValueError naming the ping, never a
    silent result (a repeat would count one ping's evidence twice)."""
    f, _ = faulty[name]
    agent = make_pf_agent(GroundTruthPredictor(terrain), PFSettings(particles=50, beams_per_ping=16), f.sonar)
    with pytest.raises(ValueError, match="mission t must be strictly increasing.*repair_stamps"):
        run_localization(f, agent, seed=0)


def _finite_obs(obs) -> bool:
    vals = obs.values() if isinstance(obs, dict) else [obs]
    return all(np.all(np.isfinite(v)) for v in vals)


@pytest.mark.parametrize("env_id", REPLAY_IDS)
@pytest.mark.parametrize("name", sorted(FAULTS))
def test_matrix_replay_envs(env_id, name, faulty):
    """Replay envs on a faulty mission (``options={"mission": ...}``): finite observations and rewards
    for the whole episode; unrepaired stamp faults are refused at reset."""
    f, _ = faulty[name]
    env = gym.make(env_id, **ENV_KW)
    if name in STAMP_FAULTS:
        with pytest.raises(ValueError, match="strictly increasing"):  # unwrapped: the checker wrapper
            env.unwrapped.reset(seed=0, options={"mission": f})       # keeps no state for a failed reset
    r = _replayable(f, name)
    obs, info = env.reset(seed=0, options={"mission": r})
    zero = np.zeros(env.action_space.shape, np.float32)
    n, done = 0, False
    while not done:
        obs, rew, te, tr, info = env.step(zero)
        n += 1
        assert _finite_obs(obs) and math.isfinite(rew), (n, rew)
        done = te or tr
    assert n == min(200, r.n_pings - (1 if "Terrain" in env_id else 0))
    env.close()


@pytest.mark.parametrize("name", ["none", "dropped_pings", "nan_beams", "inf_beams", "outliers", "all"])
def test_matrix_active_localization(name, monkeypatch):
    """ActiveLocalization simulates its pings on line: faults injected into each ping (the per-ping
    API, patched in where the env pings) leave observations and rewards finite, and the counts add up."""
    cfg = FAULTS[name]
    real = active_mod.simulate_pings
    rng = np.random.default_rng(5)
    total = FaultCounts()

    def faulty_pings(terrain, poses, sonar, sim_rng):
        nonlocal total
        p = real(terrain, poses, sonar, sim_rng)
        b, v, c = inject_ping_faults(p.beams, p.valid, cfg, rng)
        total += c
        return dataclasses.replace(p, beams=b, valid=v)

    monkeypatch.setattr(active_mod, "simulate_pings", faulty_pings)
    env = gym.make("auvgp_env/ActiveLocalization-v0", **ENV_KW)
    obs, info = env.reset(seed=1)
    for k in range(40):
        obs, rew, te, tr, info = env.step(np.array([0.2], np.float32))
        assert _finite_obs(obs) and math.isfinite(rew), (k, rew)
        if te or tr:
            break
    f = env.unwrapped.agent.filter.diagnostics
    assert f.n_predict_only >= total.dropped_pings  # a dropped ping is predict-only (>=: off-swath pings too)
    if name != "none":
        assert total.total > 0
    env.close()


# ----------------------------------------------------------------------------------- the CLI
DEFAULT_MAP = str(Path(auvgp_env.__file__).parent / "data" / "default_ui.map")


def _cli(argv: list[str], capsys) -> tuple[int, list[str]]:
    rc = main(argv)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    return rc, err


@pytest.mark.parametrize("name", ["repeated_stamps", "out_of_order"])
def test_matrix_cli_refuses_stamp_faults_in_one_line(name, faulty, tmp_path, capsys):
    """``auvgp propagate`` / ``auvgp localize`` on a mission with non-increasing stamps: exit 2, one line."""
    f, _ = faulty[name]
    f.save(tmp_path / "m.npz")
    rc, err = _cli(["propagate", str(tmp_path / "m.npz"), "--out", str(tmp_path / "m.ui.npz")], capsys)
    assert rc == 2 and len(err) == 1 and "strictly increasing" in err[0], err
    assert not (tmp_path / "m.ui.npz").exists()
    rc, err = _cli(["localize", "--mission", str(tmp_path / "m.npz"), "--map", DEFAULT_MAP, "--particles", "30", "--predictor", "compiled",
                    "--out", str(tmp_path / "loc.npz")], capsys)
    assert rc == 2 and len(err) == 1 and "strictly increasing" in err[0] and "repair_stamps" in err[0], err


def test_matrix_cli_warns_on_a_mission_of_another_area(faulty, tmp_path, capsys):
    """``auvgp localize`` on a mission 2 km off the map: exit 0 (the DR result is written) with the
    lost and off-map warnings, never a map-aided RMSE presented as valid."""
    f, _ = faulty["other_area"]
    f.save(tmp_path / "m.npz")
    rc, err = _cli(["localize", "--mission", str(tmp_path / "m.npz"), "--map", DEFAULT_MAP, "--particles", "30", "--predictor", "compiled",
                    "--out", str(tmp_path / "loc.npz")], capsys)
    assert rc == 0
    text = " ".join(err)
    assert "the filter was lost" in text and "outside the map extent" in text, err


# ----------------------------------------------------------------------------------- the envs' faults= option
ALL_IDS = (*REPLAY_IDS, "auvgp_env/ActiveLocalization-v0")
KWARG_FAULTS = ("none", "dropped_pings", "nan_beams", "inf_beams", "outliers", "odometry_gaps", "all", "other_area")


@pytest.mark.parametrize("env_id", ALL_IDS)
@pytest.mark.parametrize("name", KWARG_FAULTS)
def test_matrix_env_faults_option(env_id, name):
    """``gym.make(..., faults=FaultConfig)``: a whole episode with the faults injected by the env
    itself has finite observations, every reward in the documented ``[-reward_bound, 0]``, and
    ``info["faults"]`` counts them (episode totals). ActiveLocalization refuses a map of another area."""
    cfg = FAULTS[name]
    if "Active" in env_id and cfg.moves_map:
        with pytest.raises(ValueError, match="map of another area"):
            gym.make(env_id, faults=cfg, **ENV_KW)
        return
    env = gym.make(env_id, faults=dataclasses.asdict(cfg), **ENV_KW)  # the dict form, as from a config file
    bound = env.unwrapped.reward_bound
    assert math.isfinite(bound) and bound > 0
    obs, info = env.reset(seed=3)
    zero = np.zeros(env.action_space.shape, np.float32)
    done, n = False, 0
    while not done:
        obs, rew, te, tr, info = env.step(zero)
        n += 1
        assert _finite_obs(obs) and -bound <= rew <= 0.0, (n, rew, bound)
        done = te or tr
    counts = FaultCounts(**info["faults"])
    assert (counts.total > 0) == (name != "none"), counts
    assert set(info["faults"]) == set(FaultCounts().as_dict())
    if name == "other_area":
        assert counts.map_moved == 1
        if "FilterTuning" in env_id:  # the env's own filter: every ping off the map, so it is lost
            assert info["lost"] and info["offmap_updates"] == info["filter_failures"] > 0
    env.close()


junk = st.one_of(st.none(), st.booleans(), st.text(max_size=3), st.floats(allow_nan=True, allow_infinity=True),
                 st.integers(-5, 5), st.lists(st.floats(-1e3, 1e3), max_size=3), st.complex_numbers(max_magnitude=2))


@given(st.dictionaries(st.sampled_from(sorted(FaultConfig().__dataclass_fields__)), junk, max_size=4))
def test_property_any_faults_dict_is_valid_or_one_valueerror(d):
    """The envs' ``faults=`` dict: any junk value is a ValueError naming the field, never another exception."""
    try:
        cfg = with_faults(d)
    except ValueError as exc:
        assert "FaultConfig." in str(exc) or "one fault per beam" in str(exc), str(exc)
    else:
        assert isinstance(cfg, FaultConfig) and all(0.0 <= getattr(cfg, r) <= 1.0 for r in (
            "drop_ping_rate", "nan_beam_rate", "inf_beam_rate", "outlier_beam_rate"))


def test_matrix_unrepaired_repeated_stamps_are_used_twice_by_training_only(terrain, mission, faulty):
    """Documented (docs/reliability.md): without repair_stamps a repeated stamp is a duplicate row,
    so training sees its points twice; the filter (run_localization), propagation and the replay
    envs refuse it, since a dt = 0 step would count the ping's evidence twice."""
    f, c = faulty["repeated_stamps"]
    assert len(f.point_cloud("dr")) == len(mission.point_cloud("dr")) + c.repeated_stamps * mission.n_beams
    agent = make_pf_agent(GroundTruthPredictor(terrain), PFSettings(particles=50, beams_per_ping=16), f.sonar)
    with pytest.raises(ValueError, match="strictly increasing"):
        run_localization(f, agent, seed=0)
