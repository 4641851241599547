"""The RL runner end to end: YAML, train-agent, load, evaluate-agents (paired tables), bad files."""

from __future__ import annotations

import csv
import json
import warnings
import zipfile
from pathlib import Path

import pytest
from _rl_helpers import tiny_ppo_yaml

from auvgp_env.cli import main
from auvgp_env.experiments.rl_config import load_hyperparams, parse_policy_kwargs
from auvgp_env.experiments.rl_train import load_run, train_agent

ENV = "auvgp_env/FilterTuning-v1"
KW = '{"n_particles": 10, "beams_per_ping": 8, "episode_steps": 15}'
TINY = tiny_ppo_yaml(ENV)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("rl")
    (d / "tiny.yml").write_text(TINY)
    rc = main(["train-agent", "--env", ENV, "--conf", str(d / "tiny.yml"), "--out", str(d / "run"), "--env-kwargs", KW,
               "--eval-freq", "32", "--n-eval-episodes", "2", "--checkpoint-freq", "32"])
    assert rc == 0
    return d / "run"


def test_train_writes_the_run_folder(run_dir: Path):
    for name in ("manifest.json", "model.zip", "best_model.zip", "vecnormalize.npz", "learning_curve.csv"):
        assert (run_dir / name).is_file(), name
    assert sorted(p.name for p in (run_dir / "checkpoints").iterdir()) == ["step_32.zip", "step_64.zip"]
    rows = list(csv.DictReader((run_dir / "learning_curve.csv").open()))
    val = [r for r in rows if r["kind"] == "validation"]
    assert [int(r["timesteps"]) for r in val] == [32, 64] and all(r["episodes"] == "2" for r in val)
    # 64 training steps of 15-step episodes: 4 finished training episodes recorded by Monitor
    assert sum(r["kind"] == "train_env0" for r in rows) == 4


def test_evaluate_is_paired_and_reproducible(run_dir: Path, tmp_path: Path):
    outs = []
    for k in range(2):
        out = tmp_path / f"eval{k}"
        assert main(["evaluate-agents", "--run", str(run_dir), "--out", str(out), "--n-episodes", "3",
                     "--knob-episodes", "1", "--knob-grid", "[[-1, 0], [0], [0], [0]]"]) == 0
        outs.append(out)
    for name in ("episodes.csv", "summary.csv", "paired.csv", "report.md"):
        assert (outs[0] / name).read_text() == (outs[1] / name).read_text(), name
    eps = list(csv.DictReader((outs[0] / "episodes.csv").open()))
    by = {}
    for r in eps:
        by.setdefault(r["policy"], []).append((r["episode_seed"], r["terrain"], r["terrain_seed"]))
    assert set(by) >= {"ppo_seed0", "paper_pf", "dr"} and any(n.startswith("best_knobs") for n in by)
    assert len({tuple(v) for v in by.values()}) == 1  # every policy ran the same test episodes
    assert by["dr"][0][0] == "2000000"  # the test split's first seed
    paired = list(csv.DictReader((outs[0] / "paired.csv").open()))
    assert {p["baseline"] for p in paired} == set(by) - {"ppo_seed0"}
    assert "Paired differences" in (outs[0] / "report.md").read_text()


def test_yaml_unknown_keys_and_bad_policy_kwargs(tmp_path: Path):
    p = tmp_path / "h.yml"
    p.write_text(TINY.replace("n_epochs: 2", "n_epoch: 2"))
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['n_epoch'\] for ppo; valid keys: .*n_epochs"):
        load_hyperparams(p, ENV, "ppo")
    p.write_text(TINY + "  frame_stack: 4\n")
    with pytest.raises(ValueError, match="frame_stack.*not supported"):
        load_hyperparams(p, ENV, "ppo")
    with pytest.raises(ValueError, match="no hyperparameters for 'auvgp_env/Nope-v1'"):
        load_hyperparams(p, "auvgp_env/Nope-v1", "ppo")
    with pytest.raises(ValueError, match="not allowed"):
        parse_policy_kwargs("dict(net_arch=__import__('os').getcwd())")
    import torch.nn as nn

    assert parse_policy_kwargs("dict(activation_fn=nn.Tanh, net_arch=dict(pi=[64], vf=[-1]))") == \
        {"activation_fn": nn.Tanh, "net_arch": {"pi": [64], "vf": [-1]}}
    assert load_hyperparams("hyperparams/sac.yml", ENV, "sac").algo_kwargs["learning_starts"] == 1000
    with pytest.raises(ValueError, match="eval_freq must be an integer >= 1"):
        train_agent("ppo", ENV, p, tmp_path / "x", eval_freq=0)


def test_missing_or_corrupt_model_is_one_clear_line(run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    bad = tmp_path / "bad"
    bad.mkdir()
    with pytest.raises(FileNotFoundError, match="no manifest.json"):
        load_run(bad)
    (bad / "manifest.json").write_text((run_dir / "manifest.json").read_text())
    with pytest.raises(FileNotFoundError, match="model file not found"):
        load_run(bad)
    (bad / "model.zip").write_bytes(b"not a zip")
    assert main(["evaluate-agents", "--run", str(bad), "--out", str(tmp_path / "o"), "--n-episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "damaged or not an SB3 ppo model" in err[0]
    with zipfile.ZipFile(bad / "model.zip", "w") as z:  # a zip without the policy's weights
        z.writestr("data", "{}")
    with pytest.raises(ValueError, match="damaged"):
        load_run(bad)


@pytest.mark.portability
def test_same_seed_trains_the_same_model(run_dir: Path, tmp_path: Path):
    (tmp_path / "tiny.yml").write_text(TINY)
    assert main(["train-agent", "--env", ENV, "--conf", str(tmp_path / "tiny.yml"), "--out", str(tmp_path / "again"),
                 "--env-kwargs", KW, "--eval-freq", "32", "--n-eval-episodes", "2"]) == 0
    for name in ("model.zip", "best_model.zip"):
        with zipfile.ZipFile(run_dir / name) as a, zipfile.ZipFile(tmp_path / "again" / name) as b:
            assert a.read("policy.pth") == b.read("policy.pth"), name
    assert (run_dir / "learning_curve.csv").read_text() == (tmp_path / "again" / "learning_curve.csv").read_text()


def test_loading_a_multi_env_run_does_not_warn_about_its_minibatch(tmp_path: Path):
    """A run trained on 2 envs (rollout 2 x 16 = 32 = one minibatch) is rebuilt on one env to predict:
    SB3's minibatch-vs-rollout warning is about training and must not fire on every load."""
    conf = tmp_path / "two.yml"
    conf.write_text(TINY.replace("n_envs: 1", "n_envs: 2").replace("n_steps: 32", "n_steps: 16")
                    .replace("batch_size: 16", "batch_size: 32"))
    train_agent("ppo", ENV, conf, tmp_path / "run", env_kwargs=json.loads(KW), eval_freq=32, n_eval_episodes=1)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message="You have specified a mini-batch size")
        pol = load_run(tmp_path / "run")
    assert pol.model.n_steps == 16 and pol.model.batch_size == 32


def test_training_writes_nothing_outside_the_run_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """SB3's default logger made an empty tempdir/SB3-<date> folder on every learn() (hundreds a day)."""
    import tempfile

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    (tmp_path / "tiny.yml").write_text(TINY)
    train_agent("ppo", ENV, tmp_path / "tiny.yml", tmp_path / "run", env_kwargs=json.loads(KW), eval_freq=32,
                n_eval_episodes=1)
    assert (tmp_path / "run" / "model.zip").is_file()
    # (torch may put its own compile cache there: only SB3's folders are this runner's doing)
    assert [p.name for p in tmp.iterdir() if p.name.startswith("SB3-")] == []


def test_dict_observations_train_normalise_and_evaluate(tmp_path: Path):
    """TerrainLocalization's Dict observation: MultiInputPolicy, per-key normaliser saved and applied."""
    from auvgp_env.experiments.rl_envs import SplitEnv, run_episodes

    tl = "auvgp_env/TerrainLocalization-v1"
    conf = tmp_path / "tl.yml"
    conf.write_text(TINY.replace(ENV, tl).replace("'MlpPolicy'", "'MultiInputPolicy'"))
    kw = {"n_particles": 10, "beams_per_ping": 8, "episode_steps": 15}
    train_agent("ppo", tl, conf, tmp_path / "run", env_kwargs=kw, eval_freq=32, n_eval_episodes=1)
    pol = load_run(tmp_path / "run")
    assert pol.norm is not None and set(pol.norm["mean"]) == {"odometry", "dt", "beams", "valid", "depth_attitude", "dr_pose"}
    recs = run_episodes(pol, SplitEnv(tl, "test", "oracle", kw, n_episodes=1), 1)
    assert recs[0]["steps"] == 15 and recs[0]["episode_seed"] == 2_000_000


def test_terrain_localization_pf_baseline_is_the_pf_on_the_same_mission():
    import gymnasium as gym
    import numpy as np

    import auvgp_env  # noqa: F401
    from auvgp_env.envs.terrain_localization import EstimateToAction
    from auvgp_env.experiments.rl_evaluate import baselines_for

    tl = "auvgp_env/TerrainLocalization-v1"
    names = [(n, e) for n, _, e in baselines_for(tl, "ui", {"n_particles": 10})]
    assert names == [("dr", tl), ("pf", "auvgp_env/FilterTuning-v1")]
    # A TerrainLocalization-only kwarg has no FilterTuning twin: no pf baseline then.
    assert [n for n, _, _ in baselines_for(tl, "ui", {"action_range_m": 30.0})] == ["dr"]
    # FilterTuning-v1's zero action with the same seed runs EstimateToAction's PF on TerrainLocalization-v1's
    # mission: the same errors up to the float32 rounding of TerrainLocalization's observations (~1e-4 m).
    kw = {"n_particles": 16, "episode_steps": 15}
    env_tl, env_ft = gym.make(tl, **kw), gym.make("auvgp_env/FilterTuning-v1", **kw)
    obs, info = env_tl.reset(seed=2_000_005)
    policy = EstimateToAction.svgp_pf(env_tl)
    policy.reset(obs, info)
    env_ft.reset(seed=2_000_005)
    for _ in range(15):
        obs, _, _, _, i_tl = env_tl.step(policy.act(obs))
        _, _, _, _, i_ft = env_ft.step(np.zeros(4, np.float32))
        assert abs(i_tl["position_error"] - i_ft["position_error"]) < 1e-2
