"""Registration: ids, string entry points, idempotence, no heavy imports, fresh subprocesses, specs."""

import importlib
import json
import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from _env_helpers import IDS, pickle_roundtrip_continues

import auvgp_env
from auvgp_env.envs.registration import ENV_IDS, register_envs


def test_ids_registered_with_string_entry_points_and_limits():
    for env_id in IDS:
        spec = gym.spec(env_id)
        assert isinstance(spec.entry_point, str) and ":" in spec.entry_point
        assert spec.max_episode_steps == 200
    assert set(IDS) == set(ENV_IDS)


def test_registration_is_idempotent():
    before = {k: gym.registry[k] for k in IDS}
    register_envs()
    register_envs()
    importlib.reload(auvgp_env)  # a re-import registers again
    assert all(gym.registry[k] is before[k] for k in IDS)


def _run(code: str) -> str:
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_import_is_light_in_a_fresh_process():
    out = _run(
        "import sys, auvgp_env, gymnasium as gym\n"
        "print(sorted(m for m in ('torch', 'gpytorch', 'maps', 'agents', 'matplotlib') if m in sys.modules))\n"
        "print('auvgp_env/FilterTuning-v0' in gym.registry)"
    )
    assert out.split("\n")[:2] == ["[]", "True"]


def test_module_prefixed_make_in_a_fresh_process():
    # "auvgp_env:auvgp_env/..." imports the package first, which registers the ids.
    out = _run(
        "import gymnasium as gym\n"
        "env = gym.make('auvgp_env:auvgp_env/FilterTuning-v0', map_path='oracle')\n"
        "obs, info = env.reset(seed=0)\n"
        "print(obs.shape, obs.dtype)"
    )
    assert out.strip() == "(19,) float32"


@pytest.mark.parametrize("env_id", IDS)
def test_spec_is_json_and_pickle_serialisable(env_id):
    env = gym.make(env_id, map_path="oracle", n_particles=20, episode_steps=10)
    s = env.spec.to_json()
    back = gym.envs.registration.EnvSpec.from_json(s)
    assert back.kwargs == {"map_path": "oracle", "n_particles": 20, "episode_steps": 10}
    assert json.loads(s)["id"] == env_id
    assert pickle.loads(pickle.dumps(env.spec)) == env.spec
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_made_env_pickles_with_its_wrappers(env_id):
    env = gym.make(env_id, map_path="oracle", n_particles=20)
    pickle_roundtrip_continues(env, np.zeros(env.action_space.shape, np.float32))
