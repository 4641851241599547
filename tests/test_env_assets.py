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


class _Payload:
    """Unpickling this creates a marker file: proof that a loader ran code from a file."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_raster_cache_never_unpickles_and_rebuilds(tmp_path, monkeypatch):
    """issue 16 defect 1: a pickle payload at the cache path is not executed; the raster is rebuilt."""
    import pickle

    src = str(default_map_path("di"))
    monkeypatch.setenv("AUVGP_CACHE_DIR", str(tmp_path / "cache"))
    (tmp_path / "cache").mkdir()
    svgp = SVGPMap.load(src)
    cpath, digest = assets.raster_cache_path(src, 8.0)
    marker = tmp_path / "PWNED"
    payload = pickle.dumps(_Payload(str(marker)))
    # Both the current name and the old pickle name of the cache, and an npz with a pickled member.
    for target in (cpath, cpath[:-len(".npz")] + ".pkl"):
        with open(target, "wb") as f:
            f.write(payload)
    r = assets._cached_raster(src, svgp, 8.0)
    assert not marker.exists()
    ref = svgp.raster(resolution_m=8.0)  # the same RasterPredictor(svgp, 8.0) build as the rebuilt entry: exact
    q = np.random.default_rng(1).uniform(0, 1000, (40, 2))
    assert np.array_equal(r.predict(q)[0], ref.predict(q)[0])
    # The payload was replaced by a verified npz entry.
    with np.load(cpath, allow_pickle=False) as z:
        assert str(z["map_sha256"]) == digest
    np.savez(cpath, x=np.array([_Payload(str(marker))], dtype=object))
    assets._cached_raster(src, svgp, 8.0)
    assert not marker.exists()
    gym = pytest.importorskip("gymnasium")
    with open(cpath, "wb") as f:
        f.write(payload)
    assets._PREDICTORS.clear()
    env = gym.make("auvgp_env/TerrainLocalization-v0", map_kind="di", predictor="raster", raster_resolution_m=8.0,
                   mission_length_m=30.0, n_particles=20)
    try:
        env.reset(seed=0)
    finally:
        env.close()
    assert not marker.exists()
    with np.load(cpath, allow_pickle=False) as z:  # reset() went through the cache and rebuilt it
        assert str(z["map_sha256"]) == digest


def test_raster_cache_entry_is_verified(tmp_path, monkeypatch):
    """issue 16 defect 1: a cache entry of another map, resolution or with damaged grids is rebuilt, not used."""
    src = str(default_map_path("di"))
    monkeypatch.setenv("AUVGP_CACHE_DIR", str(tmp_path))
    svgp = SVGPMap.load(src)
    r1 = assets._cached_raster(src, svgp, 8.0)
    cpath, digest = assets.raster_cache_path(src, 8.0)
    good = dict(np.load(cpath, allow_pickle=False))
    q = np.random.default_rng(2).uniform(0, 1000, (40, 2))
    bad_cases = {
        "digest": dict(good, map_sha256=np.array("0" * 64)),
        "nan": dict(good, mean_grid=np.where(np.eye(*good["mean_grid"].shape, dtype=bool), np.nan, good["mean_grid"])),
        "shape": dict(good, var_grid=good["var_grid"][:-1]),
        "format": dict(good, cache_format=np.array(99)),
        "resolution": dict(good, resolution_m=np.array(4.0)),
    }
    for name, members in bad_cases.items():
        np.savez(cpath, **members)
        assert assets._read_cached_raster(cpath, digest, 8.0, svgp.extent) is None, name
        r = assets._cached_raster(src, svgp, 8.0)
        assert np.array_equal(r.predict(q)[0], r1.predict(q)[0]), name
    # An intact entry is used as is (same grids, fresh counters).
    hit = assets._read_cached_raster(cpath, digest, 8.0, svgp.extent)
    assert hit is not None and hit.n_queries == 0
    assert np.array_equal(hit.mean_grid, r1.mean_grid) and np.array_equal(hit.var_grid, r1.var_grid)
    assert not [n for n in os.listdir(tmp_path) if n.endswith(".tmp")]
