"""The runner's training vec envs: the native batched env plays the same split episodes as SplitEnv."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from auvgp_env.experiments.rl_train import train_agent
from auvgp_env.experiments.rl_vector import make_training_vec_env, resolve_vec_env

# Two arithmetic paths compared (make test-portable reruns these, tests/conftest.py).
pytestmark = pytest.mark.portability

ENV = "auvgp_env/FilterTuning-v1"
KW = {"n_particles": 10, "beams_per_ping": 8, "episode_steps": 6}


def test_resolve_picks_native_only_where_one_batched_filter_serves_every_row():
    assert resolve_vec_env("auto", ENV, "ui") == "native"
    assert resolve_vec_env("auto", ENV, "oracle") == "dummy"  # 12 training seabeds, one map each
    assert resolve_vec_env("auto", "auvgp_env/FilterTuning-v0", "ui") == "dummy"  # no vector entry point
    assert resolve_vec_env("dummy", ENV, "ui") == "dummy"
    with pytest.raises(ValueError, match="spans several terrains"):
        resolve_vec_env("native", ENV, "oracle")
    with pytest.raises(ValueError, match="vec_env must be one of"):
        resolve_vec_env("subproc", ENV, "ui")


@pytest.mark.parametrize("vec_env", ["native", "dummy"])
def test_split_arguments_in_env_kwargs_are_refused_by_name(vec_env: str):
    """Both vec env kinds and SplitEnv refuse a seabed or map argument: the map setting sets those."""
    from auvgp_env.experiments.rl_envs import SplitEnv

    with pytest.raises(ValueError, match=r"\['map_path', 'terrain'\] are set by the split"):
        make_training_vec_env("auvgp_env/FilterTuning-v1", "ui", {"terrain": "x", "map_path": "y"}, 2, 0, vec_env)
    with pytest.raises(ValueError, match=r"\['terrain_seed'\] are set by the split"):
        SplitEnv("auvgp_env/FilterTuning-v1", "train", "ui", {"terrain_seed": 3})


def test_native_rows_play_the_split_episodes_of_the_dummy_workers():
    n, start = 3, 7
    native, kind = make_training_vec_env(ENV, "ui", KW, n, start, "native")
    dummy, kind_d = make_training_vec_env(ENV, "ui", KW, n, start, "dummy")
    assert (kind, kind_d) == ("native", "dummy")
    o1, o2 = native.reset(), dummy.reset()
    rng = np.random.default_rng(0)
    dones = 0
    for _ in range(14):  # 6-step episodes: two resets per row, each at the row's next split episode
        # float32 observations of filters that agree to ~1e-12: equal to float32 rounding
        np.testing.assert_allclose(o1, o2, rtol=1e-6, atol=1e-6)
        a = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
        o1, r1, d1, i1 = native.step(a)
        o2, r2, d2, i2 = dummy.step(a)
        np.testing.assert_allclose(r1, r2, rtol=1e-6, atol=1e-6)
        assert np.array_equal(d1, d2)
        dones += int(d1.sum())
        for k in np.flatnonzero(d1):
            assert i1[k]["episode"]["r"] == pytest.approx(i2[k]["episode"]["r"], rel=1e-6)
    assert dones == 2 * n
    native.close()
    dummy.close()


@pytest.mark.parametrize("normalize", ["false", "true"])  # true: VecNormalize's sync with the validation env
def test_train_agent_records_the_native_vec_env(tmp_path: Path, normalize: str):
    conf = tmp_path / "tiny.yml"
    conf.write_text(f"""{ENV}:
  n_timesteps: 48
  policy: 'MlpPolicy'
  normalize: {normalize}
  n_envs: 2
  n_steps: 12
  batch_size: 12
  n_epochs: 1
  policy_kwargs: "dict(net_arch=[8])"
""")
    out = train_agent("ppo", ENV, conf, tmp_path / "run", maps="ui", env_kwargs=KW, eval_freq=24, n_eval_episodes=1)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["vec_env"] == "native" and (out / "model.zip").is_file()
