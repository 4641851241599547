"""Shared env parts: argument validation, action checks, observation clipping, reward formula, caching."""

import json
import math
import os

import numpy as np
import pytest

from auvgp_env.envs import assets, features
from auvgp_env.envs.config import SharedConfig
from auvgp_env.envs.episodes import child_seeds
from auvgp_env.envs.scoring import check_action, clip_into, pose_error


def test_shared_config_defaults_are_json_and_match_the_issue():
    c = SharedConfig()
    d = json.loads(json.dumps(c.to_dict()))
    assert d["n_particles"] == 100 and d["beams_per_ping"] == 32 and d["predictor"] == "raster"
    assert d["init_offset_m"] == 20.0 and d["map_kind"] == "ui" and d["map_path"] is None


@pytest.mark.parametrize("kw, word", [
    ({"map_kind": "xx"}, "map_kind"), ({"predictor": "gp"}, "predictor"), ({"n_particles": 0}, "n_particles"),
    ({"beams_per_ping": 2.5}, "beams_per_ping"), ({"mission_length_m": -1}, "mission_length_m"),
    ({"init_offset_m": float("nan")}, "init_offset_m"), ({"episode_steps": True}, "episode_steps"),
])
def test_shared_config_rejects_bad_arguments(kw, word):
    with pytest.raises(ValueError, match=word):
        SharedConfig(**kw)


def test_unknown_argument_is_a_type_error_naming_it():
    with pytest.raises(TypeError, match="n_particle"):
        SharedConfig(n_particle=3)


def test_check_action_rejects_nan_inf_and_shape_and_counts_clipping():
    for bad in ([np.nan, 0, 0], [0, np.inf, 0]):
        with pytest.raises(ValueError, match="NaN or inf"):
            check_action(bad, 3)
    with pytest.raises(ValueError, match="shape"):
        check_action([0, 0], 3)
    with pytest.raises(ValueError, match="numbers"):
        check_action("abc", 3)
    a, n = check_action([2.0, -0.5, -3.0], 3)
    assert n == 2 and a.tolist() == [1.0, -0.5, -1.0]


def test_clip_into_counts_nan_and_out_of_bounds_and_stays_in_float32_bounds():
    lo, hi = np.array([0.0, -1.0, -1.0, 0.0]), np.array([1.0, 1.0, 1.0, 1.0 + 1e-9])
    out, n = clip_into(np.array([0.5, np.nan, 7.0, 1.0 + 1e-9]), lo, hi)
    assert out.dtype == np.float32 and n == 2
    assert out.tolist()[:3] == [0.5, 0.0, 1.0]
    assert np.all(out >= lo.astype(np.float32)) and np.all(out <= hi.astype(np.float32))


def test_pose_error_is_the_documented_formula():
    gt = np.array([10.0, 20.0, -30.0, 0.1, 0.2, np.pi - 0.1])
    est = np.array([13.0, 24.0, -np.pi + 0.1])  # 5 m off; yaw 0.2 rad off across the ±π seam
    ep, eh, r = pose_error(est, gt, 10.0)
    assert ep == pytest.approx(5.0, abs=1e-12)
    assert eh == pytest.approx(0.2, abs=1e-12)
    assert r == pytest.approx(-(5.0 + 10.0 * 0.2), abs=1e-12)


def test_child_seeds_are_deterministic():
    a = child_seeds(np.random.default_rng(5), 3)
    b = child_seeds(np.random.default_rng(5), 3)
    assert a == b and len(set(a)) == 3 and all(isinstance(s, int) for s in a)


def test_predictors_are_cached_per_process():
    cfg = SharedConfig(map_path="oracle")
    t = assets.get_terrain_cached("default", 0)
    assert assets.get_terrain_cached("default", 0) is t
    p1, ext = assets.get_predictor(cfg, t)
    p2, _ = assets.get_predictor(cfg, t)
    assert p1 is p2 and ext == tuple(t.extent)


def test_raster_disk_cache_round_trip(tmp_path, monkeypatch):
    from auvgp_env.envs.default_maps import default_map_path
    from maps.svgp_map import SVGPMap

    src = default_map_path("di")
    monkeypatch.setenv("AUVGP_CACHE_DIR", str(tmp_path / "cache"))
    svgp = SVGPMap.load(src)
    r1 = assets._cached_raster(str(src), svgp, 8.0)  # coarse: quick to build
    files = os.listdir(tmp_path / "cache")
    assert len(files) == 1 and files[0].startswith("raster-")
    r2 = assets._cached_raster(str(src), svgp, 8.0)
    assert r2 is not r1
    q = np.random.default_rng(0).uniform(0, 1000, (50, 2))
    assert np.array_equal(r1.predict(q)[0], r2.predict(q)[0]) and np.array_equal(r1.predict(q)[1], r2.predict(q)[1])
    # A corrupted cache entry is rebuilt, not an error.
    (tmp_path / "cache" / files[0]).write_bytes(b"garbage")
    r3 = assets._cached_raster(str(src), svgp, 8.0)
    assert np.array_equal(r3.predict(q)[0], r1.predict(q)[0])


def test_missing_map_file_is_a_clear_error(tmp_path):
    t = assets.get_terrain_cached("default", 0)
    with pytest.raises(FileNotFoundError, match="map file not found"):
        assets.get_predictor(SharedConfig(map_path=str(tmp_path / "nope.map")), t)


def test_missing_bundled_map_names_the_regeneration_command(monkeypatch, tmp_path):
    import auvgp_env.envs.default_maps as dm

    monkeypatch.setattr(dm, "_data_dir", lambda: tmp_path)
    with pytest.raises(FileNotFoundError, match="auvgp default-maps"):
        assets.resolve_map_path(SharedConfig())


def test_filter_features_are_finite_and_inside_the_box_after_reset():
    from auvgp_env.sim.sonar import SonarConfig

    cfg = SharedConfig(map_path="oracle", n_particles=10)
    t = assets.get_terrain_cached("default", 0)
    pred, _ = assets.get_predictor(cfg, t)
    agent = features.make_pf_agent(cfg, pred, SonarConfig(n_beams=32))
    agent.reset(np.array([500.0, 500, -30, 0, 0, 0]), seed=0)
    x = features.filter_features(agent, np.zeros(6), 0.0, 32)
    assert x.shape == (len(features.DIAG_NAMES),) and np.all(np.isfinite(x))
    assert np.all(x >= features.DIAG_LOW) and np.all(x <= features.DIAG_HIGH)
    assert math.isclose(x[features.DIAG_NAMES.index("log10_std_x")], math.log10(15.0), abs_tol=0.5)


def test_oracle_predictor_follows_the_terrain_seed():
    a, _ = assets.get_predictor(SharedConfig(map_path="oracle", terrain_seed=0), assets.get_terrain_cached("default", 0))
    b, _ = assets.get_predictor(SharedConfig(map_path="oracle", terrain_seed=1), assets.get_terrain_cached("default", 1))
    q = np.array([[500.0, 500.0]])
    assert a is not b and a.predict(q)[0][0] != b.predict(q)[0][0]
