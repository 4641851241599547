"""Sweeps (auvgp sweep-agents) and train-agent --resume: expansion, pool, failures, skip, resume, Ray."""

from __future__ import annotations

import csv
import json
import shutil
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _rl_helpers import tiny_ppo_yaml

from auvgp_env.cli import main
from auvgp_env.experiments.rl_sweep import _DIED, _run_process, expand_runs, load_sweep, run_sweep
from auvgp_env.experiments.rl_train import latest_checkpoint, train_or_resume

ENV = "auvgp_env/FilterTuning-v1"
# 16-step episodes and 32-step rollouts: every checkpoint (at a rollout start) is at an episode boundary
KW = {"n_particles": 10, "beams_per_ping": 8, "episode_steps": 16}
PPO = tiny_ppo_yaml(ENV)
SAC = f"""{ENV}:
  n_timesteps: 64
  policy: 'MlpPolicy'
  normalize: true
  learning_starts: 16
  buffer_size: 500
  batch_size: 16
  policy_kwargs: "dict(net_arch=[8])"
"""
OPTS: dict[str, Any] = {"env_kwargs": KW, "eval_freq": 32, "n_eval_episodes": 2, "checkpoint_freq": 32}


def _sweep_yaml(d: Path, **extra: Any) -> Path:
    (d / "ppo.yml").write_text(PPO)
    (d / "nosac.yml").write_text("auvgp_env/ActiveLocalization-v1:\n  n_timesteps: 64\n")  # no block for ENV
    spec = {"seeds": [0, 1], "envs": [ENV], "algos": ["ppo", "sac"],
            "conf": {"ppo": str(d / "ppo.yml"), "sac": str(d / "nosac.yml")}, "env_kwargs": KW,
            "eval_freq": 32, "n_eval_episodes": 2, "workers": 2, **extra}
    (d / "sweep.yml").write_text(json.dumps(spec))  # JSON is YAML
    return d / "sweep.yml"


def _interrupt(run: Path, keep_step: int) -> None:
    """What an interruption after checkpoint ``keep_step`` leaves: no final model, no later checkpoints."""
    (run / "model.zip").unlink()
    (run / "vecnormalize.npz").unlink()
    for p in (run / "checkpoints").glob("step_*.zip"):
        if int(p.stem.split("_")[1]) > keep_step:
            p.unlink()
    man = json.loads((run / "manifest.json").read_text())
    man.update(finished=False)
    del man["timesteps_done"]
    (run / "manifest.json").write_text(json.dumps(man))


def _policy(run: Path, name: str = "model.zip") -> bytes:
    with zipfile.ZipFile(run / name) as z:
        return z.read("policy.pth")


def _status(out: Path) -> dict[tuple[str, int], dict[str, Any]]:
    doc = json.loads((out / "sweep.json").read_text())
    return {(r["algo"], r["seed"]): r for r in doc["runs"]}


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A pool sweep of 2 tiny PPO runs and 2 SAC runs whose YAML has no block for the env (they fail)."""
    d = tmp_path_factory.mktemp("sweep")
    assert main(["sweep-agents", "--config", str(_sweep_yaml(d)), "--out", str(d / "out")]) == 1  # 1: runs failed
    return d


def test_spec_expansion_and_bad_keys(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    spec = load_sweep(_sweep_yaml(tmp_path), seeds=[3, 4, 5], n_timesteps=32)
    assert spec["checkpoint_freq"] == 32 and spec["threads"] == 1 and spec["backend"] == "process"
    runs = expand_runs(spec, tmp_path / "o")
    assert [(r["algo"], r["seed"]) for r in runs] == [("ppo", 3), ("ppo", 4), ("ppo", 5), ("sac", 3), ("sac", 4), ("sac", 5)]
    assert runs[0]["out_dir"] == str(tmp_path / "o" / "FilterTuning-v1" / "ppo" / "seed3")
    assert runs[0]["n_timesteps"] == 32 and runs[3]["conf"].endswith("nosac.yml")
    assert expand_runs(load_sweep(envs=ENV, conf="hp/{algo}.yml", algos=["sac"]), "o")[0]["conf"] == "hp/sac.yml"
    (tmp_path / "bad.yml").write_text("envs: [x]\nseed: [1]\nworker: 2\n")
    with pytest.raises(ValueError, match=r"unknown sweep key\(s\) \['seed', 'worker'\]; valid keys: seeds, envs"):
        load_sweep(tmp_path / "bad.yml")
    for kw, msg in (({"algos": ["a2c"]}, "unknown algorithm"), ({"seeds": [1, 1]}, "lists a value twice"),
                    ({"maps": "nope"}, "maps must be one of"), ({"eval_freq": 0}, "eval_freq must be an integer >= 1"),
                    ({"conf": {"sac": "x.yml"}}, r"has none for \['ppo'\]")):
        with pytest.raises(ValueError, match=msg):
            load_sweep(envs=[ENV], **kw)
    with pytest.raises(ValueError, match="no env ids"):
        load_sweep()
    assert main(["sweep-agents", "--config", str(tmp_path / "bad.yml"), "--out", str(tmp_path / "o")]) == 2
    assert "unknown sweep key(s) ['seed', 'worker']" in capsys.readouterr().err


def test_ray_backend_without_ray_says_how_to_install(tmp_path: Path):
    try:
        import ray  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("ray is installed")
    with pytest.raises(ValueError, match=r'pip install "auvgp-env\[ray\]"'):
        run_sweep(load_sweep(envs=[ENV], backend="ray"), tmp_path / "o")


def test_pool_runs_record_failures_and_finish_the_others(swept: Path):
    st = _status(swept / "out")
    assert {k: r["status"] for k, r in st.items()} == \
        {("ppo", 0): "done", ("ppo", 1): "done", ("sac", 0): "failed", ("sac", 1): "failed"}
    assert st[("sac", 0)]["error"].startswith("ValueError: ") and "no hyperparameters for" in st[("sac", 0)]["error"]
    for seed in (0, 1):
        run = swept / "out" / "FilterTuning-v1" / "ppo" / f"seed{seed}"
        man = json.loads((run / "manifest.json").read_text())
        assert man["seed"] == seed and man["finished"] and man["timesteps_done"] == 64 and man["resumed_from"] == []
        assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["step_32.zip", "step_64.zip"]
    # different seeds, different episodes and initial weights: different policies
    assert _policy(swept / "out/FilterTuning-v1/ppo/seed0") != _policy(swept / "out/FilterTuning-v1/ppo/seed1")


def test_rerun_skips_finished_runs(swept: Path, tmp_path: Path):
    out = tmp_path / "out"
    shutil.copytree(swept / "out", out)
    before = {s: (out / f"FilterTuning-v1/ppo/seed{s}/model.zip").stat().st_mtime_ns for s in (0, 1)}
    spec = load_sweep(_sweep_yaml(swept), workers=0)
    recs = run_sweep(spec, out)
    assert [r["status"] for r in recs] == ["skipped", "skipped", "failed", "failed"]
    assert {s: (out / f"FilterTuning-v1/ppo/seed{s}/model.zip").stat().st_mtime_ns for s in (0, 1)} == before
    # the same folder asked for another setting: an error naming it, not a silent skip
    recs = run_sweep(load_sweep(_sweep_yaml(swept), workers=0, algos=["ppo"], n_timesteps=128), out)
    assert all(r["status"] == "failed" and "n_timesteps is 64 there but 128 now" in r["error"] for r in recs)


@pytest.fixture
def one_thread() -> Any:
    """Torch on one thread here, as in the pool's workers, so in-process training does the same float sums."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_sweep_resumes_an_interrupted_run_to_the_same_model(swept: Path, tmp_path: Path, one_thread: None):
    """Interrupted after checkpoint 32 at an episode boundary: the resumed run (in this process) equals the
    uninterrupted one (trained in the pool)."""
    ref = swept / "out" / "FilterTuning-v1" / "ppo" / "seed0"
    run = tmp_path / "out" / "FilterTuning-v1" / "ppo" / "seed0"
    shutil.copytree(ref, run)
    _interrupt(run, keep_step=32)
    assert latest_checkpoint(run) == run / "checkpoints" / "step_32.zip"
    recs = run_sweep(load_sweep(_sweep_yaml(swept), workers=0, seeds=[0], algos=["ppo"]), tmp_path / "out")
    assert [r["status"] for r in recs] == ["resumed"]
    man = json.loads((run / "manifest.json").read_text())
    assert man["finished"] and man["timesteps_done"] == 64 and man["resumed_from"] == [32]
    for name in ("model.zip", "best_model.zip"):
        assert _policy(run, name) == _policy(ref, name), name
    assert (run / "learning_curve.csv").read_text() == (ref / "learning_curve.csv").read_text()
    with np.load(run / "vecnormalize.npz") as a, np.load(ref / "vecnormalize.npz") as b:
        assert a.files == b.files and all(np.array_equal(a[k], b[k]) for k in a.files)


def test_resume_off_an_episode_boundary_keeps_totals_and_curve_so_far(tmp_path: Path):
    """15-step episodes: the interrupted episode restarts, so the runs differ after the checkpoint; the
    step total, the evaluation steps, the curve up to the checkpoint and the files are the same."""
    (tmp_path / "ppo.yml").write_text(PPO.replace("n_timesteps: 64", "n_timesteps: 96"))
    opts = {**OPTS, "env_kwargs": {**KW, "episode_steps": 15}}
    ref, _ = train_or_resume("ppo", ENV, tmp_path / "ppo.yml", tmp_path / "ref", **opts)
    run = tmp_path / "run"
    shutil.copytree(ref, run)
    _interrupt(run, keep_step=32)
    assert train_or_resume("ppo", ENV, tmp_path / "ppo.yml", run, resume=True, **opts)[1] == "resumed"
    rows = {p: list(csv.DictReader((p / "learning_curve.csv").open())) for p in (ref, run)}
    val = {p: [r for r in rows[p] if r["kind"] == "validation"] for p in (ref, run)}
    assert [r["timesteps"] for r in val[run]] == [r["timesteps"] for r in val[ref]] == ["32", "64", "96"]
    assert val[run][0] == val[ref][0]  # the evaluation before the checkpoint, restored
    train = {p: [r["mean_return"] for r in rows[p] if r["kind"] == "train_env0"] for p in (ref, run)}
    # 2 episodes had ended by step 32 (restored); the third restarted: 96 steps = 6 whole ones (ref), 2 + 4 (resumed)
    assert train[run][:2] == train[ref][:2] and len(train[ref]) == 6 and len(train[run]) == 6
    assert json.loads((run / "manifest.json").read_text())["timesteps_done"] == 96
    assert sorted(p.name for p in run.iterdir()) == sorted(p.name for p in ref.iterdir())


def test_sac_resume_restores_replay_buffer_and_entropy_coefficient(tmp_path: Path):
    (tmp_path / "sac.yml").write_text(SAC)
    ref, _ = train_or_resume("sac", ENV, tmp_path / "sac.yml", tmp_path / "ref", **OPTS)
    run = tmp_path / "run"
    shutil.copytree(ref, run)
    _interrupt(run, keep_step=32)
    assert train_or_resume("sac", ENV, tmp_path / "sac.yml", run, resume=True, **OPTS)[1] == "resumed"
    # SAC trains on replayed samples: the same weights need the buffer, log_ent_coef, the optimisers and RNG states
    for name in ("model.zip", "best_model.zip"):
        with zipfile.ZipFile(ref / name) as a, zipfile.ZipFile(run / name) as b:
            for member in ("policy.pth", "actor.optimizer.pth", "critic.optimizer.pth", "pytorch_variables.pth"):
                assert a.read(member) == b.read(member), (name, member)


def _die_on_seed_1(run: dict[str, Any]) -> dict[str, Any]:
    """A pool task (importable by spawned workers) whose process dies on seed 1, as a killed worker would."""
    import os

    if run["seed"] == 1:
        os._exit(3)
    return {"seed": run["seed"], "status": "done"}


def test_a_dying_worker_fails_only_its_own_run():
    runs = [{"seed": s, "env_id": ENV, "algo": "ppo", "out_dir": f"o/seed{s}"} for s in range(4)]
    got: dict[int, dict[str, Any]] = {}
    _run_process(list(range(4)), runs, 2, 0, got.__setitem__, task=_die_on_seed_1)  # threads 0: no torch import
    assert {i: r["status"] for i, r in got.items()} == {0: "done", 1: "failed", 2: "done", 3: "done"}
    assert got[1]["error"] == _DIED


def test_native_vec_env_resume_before_the_first_evaluation(tmp_path: Path):
    """maps="ui" trains on the native batched env (its rows' episode counters restored); the checkpoint at
    32 precedes the first evaluation (64), so no best model exists there: the resumed run still equals."""
    (tmp_path / "ppo.yml").write_text(PPO.replace("n_envs: 1", "n_envs: 2").replace("n_steps: 32", "n_steps: 16"))
    opts = {**OPTS, "maps": "ui", "eval_freq": 64}
    ref, _ = train_or_resume("ppo", ENV, tmp_path / "ppo.yml", tmp_path / "ref", **opts)
    assert json.loads((ref / "manifest.json").read_text())["vec_env"] == "native"
    run = tmp_path / "run"
    shutil.copytree(ref, run)
    _interrupt(run, keep_step=32)
    assert train_or_resume("ppo", ENV, tmp_path / "ppo.yml", run, resume=True, **opts)[1] == "resumed"
    for name in ("model.zip", "best_model.zip"):
        assert _policy(run, name) == _policy(ref, name), name
    assert (run / "learning_curve.csv").read_text() == (ref / "learning_curve.csv").read_text()


def test_resume_refuses_another_run_and_leaves_a_finished_one(swept: Path, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]):
    run = tmp_path / "run"
    shutil.copytree(swept / "out" / "FilterTuning-v1" / "ppo" / "seed1", run)
    conf = swept / "ppo.yml"
    with pytest.raises(ValueError, match=r"holds a different run: seed is 1 there but 2 now"):
        train_or_resume("ppo", ENV, conf, run, seed=2, resume=True, **OPTS)
    with pytest.raises(ValueError, match=r"env_kwargs is .* there but"):
        train_or_resume("ppo", ENV, conf, run, seed=1, resume=True, **{**OPTS, "env_kwargs": {**KW, "n_particles": 12}})
    mtime = (run / "model.zip").stat().st_mtime_ns
    args = ["train-agent", "--env", ENV, "--conf", str(conf), "--out", str(run), "--seed", "1", "--resume",
            "--env-kwargs", json.dumps(KW), "--eval-freq", "32", "--n-eval-episodes", "2", "--checkpoint-freq", "32"]
    assert main(args) == 0
    assert "holds a finished run of these settings; nothing to do" in capsys.readouterr().out
    assert (run / "model.zip").stat().st_mtime_ns == mtime
    assert main(args[:-2]) == 2  # without --checkpoint-freq (0): a different run, named in one line
    assert "checkpoint_freq is 32 there but 0 now" in capsys.readouterr().err


def test_ray_backend_runs_a_sweep(swept: Path, tmp_path: Path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        recs = run_sweep(load_sweep(_sweep_yaml(swept), backend="ray", seeds=[0]), tmp_path / "out")
    finally:
        ray.shutdown()
    assert [r["status"] for r in recs] == ["done", "failed"]
    run = tmp_path / "out" / "FilterTuning-v1" / "ppo" / "seed0"
    # the same run as the pool's: Ray only changes where it trains
    assert _policy(run) == _policy(swept / "out" / "FilterTuning-v1" / "ppo" / "seed0")


def test_vec_env_choices_match_the_runner():
    """rl_sweep keeps its own copy of the --vec-env choices (so that loading a sweep imports no
    gymnasium); it must stay the runner's."""
    from auvgp_env.experiments import rl_sweep
    from auvgp_env.experiments.rl_vector import VEC_ENVS

    assert tuple(rl_sweep._VEC_ENVS) == tuple(VEC_ENVS)
