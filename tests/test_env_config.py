"""Tests of auvgp_env.envs.config: SharedConfig defaults and argument validation."""

import json

import pytest

from auvgp_env.envs.config import SharedConfig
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
