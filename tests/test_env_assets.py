"""Tests of auvgp_env.envs.assets: per-process caches, the raster disk cache, map-file errors."""

import os

import numpy as np
import pytest

import auvgp_env.envs.default_maps as dm
from auvgp_env.envs import assets
from auvgp_env.envs.config import SharedConfig
from auvgp_env.envs.default_maps import default_map_path
from maps.svgp_map import SVGPMap


def test_predictors_are_cached_per_process():
    cfg = SharedConfig(map_path="oracle")
    t = assets.get_terrain_cached("default", 0)
    assert assets.get_terrain_cached("default", 0) is t
    p1, ext = assets.get_predictor(cfg, t)
    p2, _ = assets.get_predictor(cfg, t)
    assert p1 is p2 and ext == tuple(t.extent)


def test_raster_disk_cache_round_trip(tmp_path, monkeypatch):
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
    monkeypatch.setattr(dm, "_data_dir", lambda: tmp_path)
    with pytest.raises(FileNotFoundError, match="auvgp default-maps"):
        assets.resolve_map_path(SharedConfig())


def test_oracle_predictor_follows_the_terrain_seed():
    a, _ = assets.get_predictor(SharedConfig(map_path="oracle", terrain_seed=0), assets.get_terrain_cached("default", 0))
    b, _ = assets.get_predictor(SharedConfig(map_path="oracle", terrain_seed=1), assets.get_terrain_cached("default", 1))
    q = np.array([[500.0, 500.0]])
    assert a is not b and a.predict(q)[0][0] != b.predict(q)[0][0]
