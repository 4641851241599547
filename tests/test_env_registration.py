"""Registration: ids, string entry points, idempotence, no heavy imports, fresh subprocesses, specs."""

import importlib
import json
import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from _env_helpers import IDS, IDS_V1, pickle_roundtrip_continues

import auvgp_env
from auvgp_env.envs.registration import ENV_IDS, register_envs


def test_ids_registered_with_string_entry_points_and_limits():
    for env_id in IDS + IDS_V1:
        spec = gym.spec(env_id)
        assert isinstance(spec.entry_point, str) and ":" in spec.entry_point
    for env_id in IDS:
        assert gym.spec(env_id).max_episode_steps == 200 and gym.spec(env_id).additional_wrappers == ()
    for env_id in IDS_V1:  # one step knob: no second TimeLimit; EpisodeBudget reads gym.make's
        spec = gym.spec(env_id)
        assert spec.max_episode_steps is None
        assert [w.entry_point for w in spec.additional_wrappers] == ["auvgp_env.envs.budget:EpisodeBudget"]
    assert set(IDS + IDS_V1) == set(ENV_IDS)


def test_registration_is_idempotent():
    before = {k: gym.registry[k] for k in IDS + IDS_V1}
    register_envs()
    register_envs()
    importlib.reload(auvgp_env)  # a re-import registers again
    assert all(gym.registry[k] is before[k] for k in IDS + IDS_V1)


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


@pytest.mark.parametrize("env_id", IDS + IDS_V1)
def test_spec_is_json_and_pickle_serialisable(env_id):
    env = gym.make(env_id, map_path="oracle", n_particles=20, episode_steps=10)
    s = env.spec.to_json()
    back = gym.envs.registration.EnvSpec.from_json(s)
    assert back.kwargs == {"map_path": "oracle", "n_particles": 20, "episode_steps": 10}
    assert json.loads(s)["id"] == env_id
    assert pickle.loads(pickle.dumps(env.spec)) == env.spec
    env.close()


@pytest.mark.parametrize("env_id", IDS + IDS_V1)
def test_made_env_pickles_with_its_wrappers(env_id):
    env = gym.make(env_id, map_path="oracle", n_particles=20)
    pickle_roundtrip_continues(env, np.zeros(env.action_space.shape, np.float32))


# ---------------------------------------------------------------------- issue 13: spawn / forkserver workers
_PLAIN_ID_IN_BARE_WORKER = (
    "import gymnasium as gym\n"
    "try:\n"
    "    gym.make('auvgp_env/FilterTuning-v1')\n"
    "except gym.error.NamespaceNotFound:\n"
    "    print('NamespaceNotFound')\n"
    "env = gym.make('auvgp_env:auvgp_env/FilterTuning-v1', map_path='oracle', n_particles=10)\n"
    "print(type(env.unwrapped).__name__)"
)


def test_a_bare_process_needs_the_module_prefix():
    """What a spawned worker sees: Gymnasium's bare registry (no plugin hook imports auvgp_env),
    so the plain id is NamespaceNotFound there and the "auvgp_env:" prefix imports and registers."""
    assert _run(_PLAIN_ID_IN_BARE_WORKER).split() == ["NamespaceNotFound", "FilterTuningV1Env"]


def test_make_vec_env_recipe_with_spawned_workers():
    """docs/environments.md's recipe: SB3's make_vec_env with the module-prefixed id, SubprocVecEnv
    under spawn, 2 workers, a few steps (the plain id fails there: issue 13)."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from auvgp_env.envs.registration import MODULE_PREFIX

    v = make_vec_env(MODULE_PREFIX + "auvgp_env/FilterTuning-v1", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv,
                     vec_env_kwargs={"start_method": "spawn"},
                     env_kwargs={"map_path": "oracle", "n_particles": 10, "episode_steps": 3})
    try:
        v.reset()
        for _ in range(3):
            obs, r, done, infos = v.step(np.zeros((2, 4), np.float32))
            assert obs.shape == (2, 19) and np.all(np.isfinite(r)) and np.all(r < 0)
        assert done.all() and all(i["TimeLimit.truncated"] for i in infos)  # episode_steps=3 honoured in the workers
    finally:
        v.close()


_SCRIPT = """
import sys
import numpy as np
import auvgp_env  # top level: spawn/forkserver workers re-run the main script, which registers the ids
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv

if __name__ == "__main__":
    v = make_vec_env("auvgp_env/FilterTuning-v1", n_envs=2, vec_env_cls=SubprocVecEnv,
                     vec_env_kwargs={"start_method": sys.argv[1]}, env_kwargs={"map_path": "oracle", "n_particles": 10})
    v.reset()
    obs, r, done, infos = v.step(np.zeros((2, 4), np.float32))
    print(obs.shape, bool(np.all(np.isfinite(r))))
    v.close()
"""


@pytest.mark.slow
@pytest.mark.parametrize("method", ["spawn", "forkserver"])
def test_plain_id_works_from_a_script_that_imports_auvgp_env(tmp_path, method):
    """The plain id in spawned workers works when the main *script* imports auvgp_env at top
    level (multiprocessing re-runs it in each worker); not from ``python -c``, notebooks or pytest."""
    p = tmp_path / "train.py"
    p.write_text(_SCRIPT)
    r = subprocess.run([sys.executable, str(p), method], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split("\n")[-2] == "(2, 19) True"
