"""hyperparams/ppo.yml and sac.yml: rl-zoo3's layout for the registered ids (issue 13)."""

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest
import yaml
from _env_helpers import FAST

from auvgp_env.envs.registration import ENV_IDS

ROOT = Path(__file__).resolve().parents[1]
FILES = {"ppo": ROOT / "hyperparams" / "ppo.yml", "sac": ROOT / "hyperparams" / "sac.yml"}
# rl-zoo3 reads these keys itself; the rest go to the algorithm's constructor.
ZOO_KEYS = {"n_timesteps", "policy", "normalize", "n_envs", "env_kwargs", "env_wrapper", "frame_stack"}


def _load(algo):
    with FILES[algo].open() as f:
        return yaml.safe_load(f)


@pytest.mark.parametrize("algo", sorted(FILES))
def test_every_id_has_sane_hyperparameters(algo):
    hp = _load(algo)
    assert set(hp) == set(ENV_IDS)  # keys are exactly the registered ids
    for env_id, h in hp.items():
        dict_obs = isinstance(gym.make(env_id, **FAST).observation_space, gym.spaces.Dict)
        assert h["policy"] == ("MultiInputPolicy" if dict_obs else "MlpPolicy"), env_id
        assert h["normalize"] is True
        assert 1e3 <= float(h["n_timesteps"]) <= 1e5  # small budgets for a 2-core machine


@pytest.mark.parametrize("algo", sorted(FILES))
@pytest.mark.parametrize("env_id", ["auvgp_env/FilterTuning-v1", "auvgp_env/TerrainLocalization-v1"])
def test_the_algorithm_accepts_them(algo, env_id):
    # Every non-zoo key is a valid constructor argument, and the policy fits the observation space.
    import stable_baselines3 as sb3

    h = {k: v for k, v in _load(algo)[env_id].items() if k not in ZOO_KEYS}
    if isinstance(h.get("policy_kwargs"), str):
        h["policy_kwargs"] = eval(h["policy_kwargs"])  # rl-zoo3 evaluates the string the same way
    env = gym.make(env_id, n_particles=5, **FAST)
    model = getattr(sb3, algo.upper())(_load(algo)[env_id]["policy"], env, device="cpu", **h)
    obs, _ = env.reset(seed=0)
    a, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(a)


@pytest.mark.slow
def test_rl_zoo3_trains_1000_steps(tmp_path):
    """The issue's command: python -m rl_zoo3.train --gym-packages auvgp_env --env ID --algo ppo
    -conf hyperparams/ppo.yml -n 1000 (oracle map and 10 particles to keep it short)."""
    pytest.importorskip("rl_zoo3")
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--gym-packages", "auvgp_env", "--env", "auvgp_env/FilterTuning-v1",
           "--algo", "ppo", "-conf", str(FILES["ppo"]), "-n", "1000", "-f", str(tmp_path / "logs"),
           "--seed", "0", "--env-kwargs", "map_path:'oracle'", "n_particles:10"]
    r = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    run = tmp_path / "logs" / "ppo" / "auvgp_env-FilterTuning-v1_1"
    assert (run / "auvgp_env-FilterTuning-v1.zip").is_file()
    assert (run / "auvgp_env-FilterTuning-v1" / "vecnormalize.pkl").is_file()  # normalize: true took effect
