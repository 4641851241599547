"""Tests of auvgp_env.envs.config: SharedConfig defaults and argument validation."""

import json

import gymnasium as gym
import pytest

from auvgp_env.envs.config import SharedConfig
from auvgp_env.limits import ResourceLimitError
from maps.predictor import predictor_names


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


@pytest.mark.parametrize("name", predictor_names())
def test_every_registered_predictor_is_a_valid_config(name):
    assert SharedConfig(predictor=name).predictor == name


# ---------------------------------------------------------------------- issue 16
@pytest.mark.parametrize("kw, word", [
    ({"speed": "fast"}, "speed must be a finite number > 0, got 'fast'"),
    ({"altitude": 1 + 2j}, "altitude must be a finite number > 0"),
    ({"yaw_rate_std": None}, "yaw_rate_std must be a finite number >= 0, got None"),
    ({"n_particles": "100"}, "n_particles must be a whole number"),
    ({"n_particles": float("nan")}, "n_particles must be a whole number"),
    ({"terrain_seed": -1}, "terrain_seed must be >= 0"),
    ({"terrain": 3}, "terrain must be a terrain name"),
    ({"map_kind": ["di"]}, "map_kind must be one of"),
    ({"predictor": None}, "predictor must be one of"),
    ({"max_memory": "lots"}, "max_memory must be a size"),
])
def test_every_bad_kwarg_is_a_valueerror_naming_it(kw, word):
    """issue 16 defect 8: gym.make kwargs name the kwarg and the expected range (no TypeError from float())."""
    with pytest.raises(ValueError, match=word):
        SharedConfig(**kw)


def test_huge_particle_count_is_refused_naming_max_memory(monkeypatch):
    """issue 16 defect 6: FilterTuning-v0(n_particles=10**7) hung at 6-17.7 GB."""
    monkeypatch.setenv("AUVGP_MAX_MEMORY", "8G")  # the default (half the RAM) differs between machines
    with pytest.raises(ResourceLimitError, match=r"1e\+07 particles x 32 beams.*max_memory"):
        SharedConfig(n_particles=10**7)
    with pytest.raises(ResourceLimitError, match=r"mission_length_m=1e\+09"):
        SharedConfig(mission_length_m=1e9)
    assert SharedConfig(n_particles=10**7, max_memory="1T").max_memory == 1024**4  # the override lets it through
    assert SharedConfig(max_memory=None).max_memory is None


def test_from_kwargs_names_unknown_arguments():
    with pytest.raises(ValueError, match=r"unknown environment arguments \['n_particle'\].*'n_particles'"):
        SharedConfig.from_kwargs({"n_particle": 3})
    assert SharedConfig.from_kwargs({"n_particles": 7}).n_particles == 7


def test_gym_make_with_bad_kwargs_is_a_valueerror(monkeypatch):
    """issue 16 defect 6 and 8, through gym.make: one ValueError, no environment built."""
    monkeypatch.setenv("AUVGP_MAX_MEMORY", "8G")  # the default (half the RAM) differs between machines
    with pytest.raises(ResourceLimitError):
        gym.make("auvgp_env:auvgp_env/FilterTuning-v0", n_particles=10**7)
    with pytest.raises(ValueError, match="unknown environment arguments"):
        gym.make("auvgp_env:auvgp_env/TerrainLocalization-v0", n_particle=3)
