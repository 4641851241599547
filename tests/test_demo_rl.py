"""Tests of auvgp_env.experiments.demo_rl: the demo's RL stage (PPO vs the baselines on the test split), tiny preset."""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path

import pytest

from auvgp_env.cli import build_parser
from auvgp_env.experiments.demo import config_from_args
from auvgp_env.experiments.demo_config import PRESETS
from auvgp_env.experiments.demo_rl import ENV_ID, RLDemoResult, run_rl_stage, verdict
from auvgp_env.experiments.rl_config import load_hyperparams
from auvgp_env.experiments.splits import EPISODE_SEED_BASE

TINY = PRESETS["tiny"].rl


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[RLDemoResult, Path]]:
    """The tiny stage twice with seed 3 (two folders) and once with seed 4."""
    out: dict[str, tuple[RLDemoResult, Path]] = {}
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        d = tmp_path_factory.mktemp(f"rl_{name}")
        out[name] = (run_rl_stage(TINY, seed, d), d)
    return out


def test_tiny_stage_writes_its_table(runs):
    res, d = runs["a"]
    md = (d / "rl" / "table.md").read_text(encoding="utf-8")
    assert md == res.table
    for name in ("ppo.yml", "run/manifest.json", "run/best_model.zip", "eval/episodes.csv", "eval/paired.csv"):
        assert (d / "rl" / name).stat().st_size > 0, name
    # Every policy the runner compares: the model first, then paper_pf, the best knobs and DR.
    names = [s["policy"] for s in res.summary]
    assert names[0] == "ppo_seed3" and names[1] == "paper_pf" and names[2].startswith("best_knobs") and names[3] == "dr"
    for s in res.summary:
        # Rewards are minus pose errors (m): a return is <= 0 and finite; n is the test episode count.
        assert int(s["n"]) == TINY.test_episodes and math.isfinite(float(s["mean_return_m"]))
        assert float(s["mean_return_m"]) <= 0.0
    # The exact budget, seed and episode count are stated, and one plain statement per baseline.
    assert f"**{TINY.timesteps} env steps**" in md and "training seed **3**" in md
    assert f"**{TINY.test_episodes} paired episodes**" in md
    first = EPISODE_SEED_BASE["test"]
    assert f"test-split seeds {first} … {first + TINY.test_episodes - 1}" in md
    statements = [line for line in md.splitlines() if line.startswith("- against")]
    assert len(statements) == 3
    assert all(("PPO beats" in s) or ("PPO loses" in s) or ("neither" in s) for s in statements)
    # The stated selected step is one of the validation steps (every eval_freq steps up to the budget).
    assert res.selected_step in range(TINY.eval_freq, TINY.timesteps + 1, TINY.eval_freq)
    assert [t for t, _ in res.validation] == list(range(TINY.eval_freq, TINY.timesteps + 1, TINY.eval_freq))


def test_identical_seeds_identical_tables_and_test_episodes_fixed(runs):
    (a, da), (b, db), (c, dc) = runs["a"], runs["b"], runs["c"]
    assert a.table == b.table
    for name in ("episodes.csv", "summary.csv", "paired.csv"):
        assert (da / "rl" / "eval" / name).read_text() == (db / "rl" / "eval" / name).read_text(), name

    def seeds(d: Path) -> list[str]:
        return [r["episode_seed"] for r in csv.DictReader((d / "rl" / "eval" / "episodes.csv").open())]

    # Another training seed plays exactly the same held-out test episodes (paired across seeds too).
    assert seeds(dc) == seeds(da)
    assert "training seed **4**" in c.table


def test_yaml_is_the_runners_block_with_the_budget(tmp_path: Path):
    p = tmp_path / "ppo.yml"
    p.write_text(PRESETS["small"].rl.yaml_text())
    hp = load_hyperparams(p, ENV_ID, "ppo")  # the runner's strict reader: no unknown keys
    assert (hp.n_timesteps, hp.n_envs, hp.normalize, hp.policy) == (20_480, 4, True, "MlpPolicy")
    assert hp.algo_kwargs["n_steps"] == 256 and hp.algo_kwargs["batch_size"] == 128
    assert hp.policy_kwargs["net_arch"] == {"pi": [64, 64], "vf": [64, 64]}
    assert hp.policy_kwargs["log_std_init"] == -1.0


def test_bad_settings_are_clear_errors():
    with pytest.raises(ValueError, match=r"multiple of n_envs · n_steps = 32"):
        replace(TINY, timesteps=50).validate()
    with pytest.raises(ValueError, match="eval_freq .* must be <= timesteps"):
        replace(TINY, eval_freq=128).validate()
    with pytest.raises(ValueError, match="knob_grid needs 4"):
        replace(TINY, knob_grid=((0.0,),)).validate()
    with pytest.raises(ValueError, match="vec_env must be one of"):
        replace(TINY, vec_env="ray").validate()
    with pytest.raises(ValueError, match="test_episodes must be >= 1"):
        replace(TINY, test_episodes=0).validate()
    replace(TINY, timesteps=0).validate()  # 0 is allowed: it skips the stage
    with pytest.raises(ValueError, match="skipped, not run"):
        run_rl_stage(replace(TINY, timesteps=0), 0, Path("."))


def test_verdict_reads_the_confidence_interval():
    assert verdict(2.0, 1.0, "X").startswith("PPO beats X")
    assert verdict(-2.0, 1.0, "X").startswith("PPO loses to X")
    assert verdict(0.5, 1.0, "X").startswith("neither: PPO's return is higher")
    assert verdict(-0.5, 1.0, "X").startswith("neither: PPO's return is lower")
    assert "too few episodes" in verdict(1.0, float("nan"), "X")


def test_cli_rl_steps_and_no_rl():
    parser = build_parser(load="demo")
    cfg, cmd = config_from_args(parser.parse_args(["demo", "--size", "tiny", "--rl-steps", "96", "--no-rl"]))
    assert cfg.rl.timesteps == 96 and cfg.size == "tiny+custom"
    assert cmd.endswith("--size tiny --rl-steps 96 --no-rl")
    cfg, _ = config_from_args(parser.parse_args(["demo", "--size", "tiny", "--rl-steps", str(TINY.timesteps)]))
    assert cfg == PRESETS["tiny"]  # no actual change
    with pytest.raises(ValueError, match="multiple of"):
        config_from_args(parser.parse_args(["demo", "--size", "tiny", "--rl-steps", "50"]))
