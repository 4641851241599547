"""Tests of auvgp_env.experiments.split_maps: per-terrain learned maps of the RL splits, cached on disk."""

import gymnasium as gym
import numpy as np
import pytest

from auvgp_env.envs.default_maps import DefaultMapsConfig
from auvgp_env.experiments import split_maps
from auvgp_env.experiments.rl_envs import SplitEnv
from auvgp_env.experiments.split_maps import build_split_maps, ensure_split_maps, split_map_path
from auvgp_env.experiments.splits import MAP_SETTINGS, split_episode, split_terrains
from maps.svgp_map import SVGPMap

# A recipe small enough for a test (~3 s per seabed against ~85 s for the bundled one).
TINY = DefaultMapsConfig(n_beams=8, max_points=1500, num_inducing=16, max_steps=10, batch_size=500)


@pytest.fixture
def tiny_recipe(tmp_path, monkeypatch):
    monkeypatch.setenv("AUVGP_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(split_maps, "SPLIT_MAPS_CONFIG", TINY)
    return tmp_path / "cache"


def test_maps_are_built_once_per_seabed_and_recipe(tiny_recipe):
    paths = ensure_split_maps("sand_waves", 3)
    assert set(paths) == {"di", "ui"} and all(p.is_file() for p in paths.values())
    assert paths["ui"] == split_map_path("sand_waves", 3, "ui")
    assert str(paths["ui"]).startswith(str(tiny_recipe))
    m = SVGPMap.load(paths["ui"])
    prov = m.metadata["default_map"]
    assert prov["terrain"]["name"] == "sand_waves" and prov["terrain"]["seed"] == 3
    assert m.metadata.get("calibration") is not None  # calibrated on its held-out lines, as the bundled maps
    before = {k: p.stat().st_mtime_ns for k, p in paths.items()}
    assert ensure_split_maps("sand_waves", 3) == paths  # cached: not rebuilt
    assert {k: p.stat().st_mtime_ns for k, p in paths.items()} == before
    # Another recipe or seabed is another folder; the same recipe gives the same files.
    assert split_map_path("sand_waves", 3, "ui", DefaultMapsConfig()) != paths["ui"]
    assert split_map_path("sand_waves", 4, "ui") != paths["ui"]
    with pytest.raises(ValueError, match="'di' or 'ui'"):
        split_map_path("sand_waves", 3, "xx")


def test_terrain_map_settings_give_every_split_seabed_its_own_map(tiny_recipe):
    assert {"terrain-ui", "terrain-di"} <= set(MAP_SETTINGS)
    for split in ("train", "validation", "test"):
        assert split_terrains(split, "terrain-ui") == split_terrains(split, "oracle")
    ep = split_episode("test", 5, "terrain-di")
    assert (ep.terrain, ep.terrain_seed) == split_terrains("test", "oracle")[5 % 8]
    assert ep.map_kind == "di" and ep.map_path == str(split_map_path(ep.terrain, ep.terrain_seed, "di"))
    assert ep.seed == split_episode("test", 5, "oracle").seed  # the same episodes as the oracle setting
    with pytest.raises(ValueError, match="terrain-ui"):
        split_episode("test", 0, "terrain")


def test_a_split_env_flies_on_the_seabeds_learned_map(tiny_recipe):
    env = SplitEnv("auvgp_env/FilterTuning-v1", "validation", "terrain-ui",
                   {"n_particles": 10, "beams_per_ping": 8, "episode_steps": 3})
    seen = set()
    for _ in range(2):
        obs, info = env.reset()
        seen.add((info["terrain"], info["terrain_seed"]))
        inner = env._current.unwrapped
        assert inner.cfg.map_path == str(split_map_path(info["terrain"], info["terrain_seed"], "ui"))
        obs, r, te, tr, info = env.step(np.zeros(env.action_space.shape, np.float32))
        assert np.isfinite(r) and r <= 0
    assert len(seen) == 2  # validation has 4 seabeds: consecutive episodes change seabed
    env.close()


def test_build_split_maps_builds_what_is_missing(tiny_recipe, capsys):
    seabeds = build_split_maps(("validation",), workers=1)
    assert seabeds == split_terrains("validation", "oracle")
    assert all(split_map_path(t, s, k).is_file() for t, s in seabeds for k in ("di", "ui"))
    build_split_maps(("validation",), workers=1)
    assert "0 to build" in capsys.readouterr().out
    with pytest.raises(ValueError, match="workers"):
        build_split_maps(("validation",), workers=0)


def test_gym_make_takes_the_built_map_path(tiny_recipe):
    p = ensure_split_maps("rolling_hills", 101)["di"]
    e = gym.make("auvgp_env/TerrainLocalization-v1", terrain="rolling_hills", terrain_seed=101, map_path=str(p),
                 map_kind="di", n_particles=10, beams_per_ping=8)
    obs, info = e.reset(seed=0)
    assert e.unwrapped.cfg.map_path == str(p)


def test_registered_platforms_get_their_own_maps_of_the_whole_survey(tiny_recipe):
    # A surface vessel's GNSS survey: its own folder, trained on both sections (a prior map of the whole square).
    auv = ensure_split_maps("rolling_hills", 1)
    ves = ensure_split_maps("rolling_hills", 1, platform="vessel")
    assert ves["ui"] != auv["ui"] and ves["ui"] == split_map_path("rolling_hills", 1, "ui", platform="vessel")
    cfg_v = SVGPMap.load(ves["di"]).metadata["default_map"]["default_maps_config"]
    cfg_a = SVGPMap.load(auv["di"]).metadata["default_map"]["default_maps_config"]
    assert (cfg_v["platform"], cfg_v["train_on"]) == ("vessel", "all")
    assert (cfg_a["platform"], cfg_a["train_on"]) == ("auv", "outer")
    ep = split_episode("test", 0, "vessel-ui")
    assert ep.map_path == str(split_map_path(ep.terrain, ep.terrain_seed, "ui", platform="vessel"))
    assert {"vessel-ui", "vessel-di", "usbl-ui", "usbl-di"} <= set(MAP_SETTINGS)


@pytest.mark.parametrize("bad, match", [({"platform": "ship"}, "unknown survey platform 'ship'"),
                                        ({"train_on": "centre"}, "train_on must be one of outer, all")])
def test_bad_recipe_values_are_clear_errors(bad, match):
    with pytest.raises(ValueError, match=match):
        DefaultMapsConfig(**bad)


def test_the_platforms_navigation_settings_are_part_of_the_recipe(tiny_recipe, monkeypatch):
    before = split_map_path("rolling_hills", 1, "ui", platform="auv_usbl")
    real = split_maps.SurveyPlatform
    # another default fix interval is another map: the cache must not hand back the old one
    monkeypatch.setattr(split_maps, "SurveyPlatform", lambda name: real(name, fix_interval_s=30.0))
    assert split_map_path("rolling_hills", 1, "ui", platform="auv_usbl") != before
    assert split_map_path("rolling_hills", 1, "ui", platform="vessel") != before
