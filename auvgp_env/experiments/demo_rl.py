"""The demo's RL stage: PPO on ``FilterTuning-v1`` for a small budget, then the test-split table against the baselines.

Everything runs through the RL runner (``docs/experiments.md``), as a user would run it:

1. ``<out>/rl/ppo.yml``: the ``FilterTuning-v1`` block of ``hyperparams/ppo.yml`` (rl-zoo3 layout)
   with this stage's budget (``RLDemoConfig``);
2. ``auvgp_env.experiments.rl_train.train_agent`` on the ``train`` split of the bundled UI map
   (``maps="ui"``), validation-selected (``EvalCallback`` on the ``validation`` split) → ``<out>/rl/run``;
3. ``auvgp_env.experiments.rl_evaluate.evaluate_agents``: the selected model and the env's
   baselines (``paper_pf`` = the zero action = the env's filter as built, the correlated SVGP-PF;
   ``best_knobs`` = the best constant action of a grid search on training episodes; ``dr`` =
   dead reckoning on the same missions) on the first ``test_episodes`` episodes of the ``test``
   split, paired, with 95 % CIs (``rl_stats``) → ``<out>/rl/eval``;
4. ``<out>/rl/table.md``: the demo's table (budget, seeds, episodes, and for each baseline a
   plain statement whether PPO beats it, loses to it, or neither at the 95 % level).

Why the bundled map and not the demo's own: the runner's splits set ``map_path`` themselves
(``rl_envs.SPLIT_KEYS``) and refuse it in ``env_kwargs``, so stage 3's UI map cannot be handed
in. Same config and seed → identical files (training is reproducible for a seed and a torch
thread count; the test episodes and the bootstrap are fixed).
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from auvgp_env.experiments.report import format_mean_ci, markdown_table
from auvgp_env.experiments.rl_evaluate import evaluate_agents
from auvgp_env.experiments.rl_knob_search import DEFAULT_GRID
from auvgp_env.experiments.rl_train import train_agent
from auvgp_env.experiments.rl_vector import VEC_ENVS
from auvgp_env.experiments.splits import EPISODE_SEED_BASE
from auvgp_env.fileio import read_text, write_text

__all__ = ["ENV_ID", "MAPS", "RLDemoConfig", "RLDemoResult", "run_rl_stage", "verdict"]

ENV_ID = "auvgp_env/FilterTuning-v1"
MAPS = "ui"  # the bundled UI map (module docstring: why not the demo's own)


@dataclass(frozen=True)
class RLDemoConfig:
    """Budget and sizes of the RL stage (counts are counts; env steps are 1 s pings, 1.5 m each).

    Attributes:
        timesteps: PPO training env steps (0 skips the stage); a whole number of rollouts
            (``n_envs · n_steps``), so the count trained is exactly this.
        n_envs, n_steps, batch_size, n_epochs, net: PPO's rollout and network (``hyperparams/ppo.yml``'s
            ``FilterTuning-v1`` block: 4, 256, 128, 10, 64 × 64).
        episode_steps: steps per episode (the ``-v1`` episode-length knob; 100 = a 150 m transect).
        particles: SVGP-PF particles J of the env's filter.
        beams: beams per ping used by the filter (None: the env's default, 32).
        eval_freq: validation every this many training steps (the best model is evaluated).
        val_episodes: validation episodes per evaluation (the same ones every time).
        test_episodes: paired test-split episodes per policy.
        knob_episodes: training episodes per grid action in the constant-knob search.
        knob_grid: the constant-knob grid, one tuple of values in [-1, 1] per action component.
        vec_env: the training vector env (``rl_vector.VEC_ENVS``; ``"auto"``: the native batched
            env, since the bundled UI map's split has one seabed).
    """

    timesteps: int = 20_480
    n_envs: int = 4
    n_steps: int = 256
    batch_size: int = 128
    n_epochs: int = 10
    net: tuple[int, ...] = (64, 64)
    episode_steps: int = 100
    particles: int = 50
    beams: int | None = None
    eval_freq: int = 4096
    val_episodes: int = 5
    test_episodes: int = 50
    knob_episodes: int = 3
    knob_grid: tuple[tuple[float, ...], ...] = DEFAULT_GRID
    vec_env: str = "auto"

    def validate(self) -> None:
        """ValueError naming the first bad setting and what it must be."""
        if int(self.timesteps) < 0:
            raise ValueError(f"rl timesteps must be >= 0 (0 skips the RL stage), got {self.timesteps}")
        for name in ("n_envs", "n_steps", "batch_size", "n_epochs", "episode_steps", "particles", "eval_freq",
                     "val_episodes", "test_episodes", "knob_episodes"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"rl {name} must be >= 1, got {getattr(self, name)}")
        if self.beams is not None and int(self.beams) < 1:
            raise ValueError(f"rl beams must be >= 1 or None (the env's default), got {self.beams}")
        if not self.net or any(int(w) < 1 for w in self.net):
            raise ValueError(f"rl net must be one or more positive layer widths, got {self.net}")
        rollout = int(self.n_envs) * int(self.n_steps)
        if self.timesteps and int(self.timesteps) % rollout:
            raise ValueError(f"rl timesteps ({self.timesteps}) must be a multiple of n_envs · n_steps = {rollout} "
                             f"(PPO trains whole rollouts); e.g. {max(1, round(self.timesteps / rollout)) * rollout}")
        if self.timesteps and int(self.eval_freq) > int(self.timesteps):
            raise ValueError(f"rl eval_freq ({self.eval_freq}) must be <= timesteps ({self.timesteps}) so that "
                             "at least one validation selects the model")
        if len(self.knob_grid) != 4 or any(not axis or any(not abs(float(v)) <= 1 for v in axis)
                                           for axis in self.knob_grid):
            raise ValueError(f"rl knob_grid needs 4 non-empty tuples of values in [-1, 1] (FilterTuning's 4 knobs), "
                             f"got {self.knob_grid}")
        if self.vec_env not in VEC_ENVS:
            raise ValueError(f"rl vec_env must be one of {list(VEC_ENVS)}, got {self.vec_env!r}")

    def env_kwargs(self) -> dict[str, Any]:
        """The ``gym.make`` arguments of every env of the stage (the split adds terrain and map)."""
        kw: dict[str, Any] = {"n_particles": int(self.particles), "episode_steps": int(self.episode_steps)}
        if self.beams is not None:
            kw["beams_per_ping"] = int(self.beams)
        return kw

    def yaml_text(self) -> str:
        """The stage's hyperparameters in rl-zoo3's layout (``hyperparams/ppo.yml``'s block, this budget)."""
        net = ", ".join(str(int(w)) for w in self.net)
        return (f"# written by auvgp demo: hyperparams/ppo.yml's {ENV_ID} block with the demo's budget\n"
                f"{ENV_ID}:\n  n_timesteps: {int(self.timesteps)}\n  policy: 'MlpPolicy'\n  normalize: true\n"
                f"  n_envs: {int(self.n_envs)}\n  n_steps: {int(self.n_steps)}\n  batch_size: {int(self.batch_size)}\n"
                f"  n_epochs: {int(self.n_epochs)}\n  gamma: 0.99\n  gae_lambda: 0.95\n  learning_rate: !!float 3e-4\n"
                "  clip_range: 0.2\n  ent_coef: 0.0\n"
                f'  policy_kwargs: "dict(log_std_init=-1.0, net_arch=dict(pi=[{net}], vf=[{net}]))"\n')


@dataclass
class RLDemoResult:
    """What the RL stage produced.

    Attributes:
        config: the stage's settings; seed: the training seed (the demo seed).
        env_kwargs: the envs' ``gym.make`` arguments; vec_env: the training vector env that ran.
        summary: ``rl_evaluate``'s ``summary.csv`` rows (policy, mean return ± CI, IQMs; m).
        paired: its ``paired.csv`` rows (PPO − baseline per metric: mean, CI half-width, p).
        validation: ``(training step, mean validation return (m))`` per evaluation.
        selected_step: the step of the validation-selected model (the one evaluated).
        timings: ``train`` / ``evaluate`` wall times (s).
        files: name → path of the stage's files; table: the Markdown of ``table.md``.
    """

    config: RLDemoConfig
    seed: int
    env_kwargs: dict[str, Any]
    vec_env: str
    summary: list[dict[str, str]]
    paired: list[dict[str, str]]
    validation: list[tuple[int, float]]
    selected_step: int
    timings: dict[str, float] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)
    table: str = ""

    @property
    def model_name(self) -> str:
        """The trained policy's row name in the tables (``rl_evaluate``'s ``<algo>_seed<s>``)."""
        return f"ppo_seed{self.seed}"


def _rows(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(read_text(path, what="RL table").splitlines()))


def verdict(mean: float, half: float, baseline: str) -> str:
    """A plain statement of a paired return difference (PPO − baseline, m) and its 95 % half-width."""
    if not (math.isfinite(mean) and math.isfinite(half)):
        return f"too few episodes to tell PPO from {baseline}"
    if mean - half > 0:
        return f"PPO beats {baseline} (higher return, the 95 % CI excludes 0)"
    if mean + half < 0:
        return f"PPO loses to {baseline} (lower return, the 95 % CI excludes 0)"
    return (f"neither: PPO's return is {'higher' if mean > 0 else 'lower' if mean < 0 else 'the same'} "
            f"than {baseline}'s, but the 95 % CI includes 0")


def _short(mean: float, half: float) -> str:
    if not (math.isfinite(mean) and math.isfinite(half)):
        return "too few episodes"
    return "PPO beats it" if mean - half > 0 else "PPO loses" if mean + half < 0 else "no significant difference"


_BASELINE_TEXT = {
    "paper_pf": "the zero action, i.e. the env's filter as built: the correlated SVGP-PF, the default likelihood",
    "dr": "dead reckoning, i.e. TerrainLocalization-v1's zero action on the same mission and initial estimate",
}


def _describe(name: str, knob_episodes: int) -> str:
    if name.startswith("best_knobs"):
        return f"the best constant knobs of a grid search over {knob_episodes} training episode(s) per action"
    return _BASELINE_TEXT.get(name, name)


def _markdown(res: RLDemoResult) -> str:
    """The stage's tables and statements (what ``table.md`` and the report hold)."""
    c, model = res.config, res.model_name
    test0 = EPISODE_SEED_BASE["test"]
    lines = [
        f"PPO trained for **{c.timesteps} env steps** ({c.timesteps // (c.n_envs * c.n_steps)} rollouts of "
        f"{c.n_envs} env(s) × {c.n_steps} steps; {res.vec_env} vector env), training seed **{res.seed}**, on the "
        f"`train` split of `{ENV_ID}` with the bundled UI map (`maps={MAPS!r}`), env kwargs "
        f"`{json.dumps(res.env_kwargs, sort_keys=True)}`. Model selection: {c.val_episodes} validation episode(s) every {c.eval_freq} steps; "
        f"the model of step {res.selected_step} was best and is the one evaluated. Test: **{c.test_episodes} paired "
        f"episodes** (test-split seeds {test0} … {test0 + c.test_episodes - 1}), the same for every policy.",
        "",
    ]
    srows = [[s["policy"], format_mean_ci(float(s["mean_return_m"]), float(s["ci95_return_m"]), 1),
              f"{float(s['iqm_return_m']):.1f} [{float(s['iqm_return_lo']):.1f}, {float(s['iqm_return_hi']):.1f}]",
              f"{float(s['mean_final_error_m']):.2f}"] for s in res.summary]
    lines.append(markdown_table(["policy", "mean return ± 95 % CI (m)", "IQM return [95 % bootstrap CI] (m)",
                                 "mean final error (m)"], srows, align_right=[False, True, True, True]))
    lines.append("")
    by = {(p["baseline"], p["metric"]): p for p in res.paired if p["model"] == model}
    prows, plain = [], []
    for s in res.summary[1:]:
        base = s["policy"]
        ret, err = by[(base, "return_m")], by[(base, "final_error_m")]
        m, h = float(ret["mean_diff"]), float(ret["ci95"])
        prows.append([base, format_mean_ci(m, h, 2), f"{float(ret['p']):.3g}",
                      format_mean_ci(float(err["mean_diff"]), float(err["ci95"]), 2), f"{float(err['p']):.3g}",
                      _short(m, h)])
        plain.append(f"- against `{base}` ({_describe(base, c.knob_episodes)}): {verdict(m, h, f'`{base}`')}; "
                     f"PPO − `{base}` = {format_mean_ci(m, h, 2)} m of return over a {c.episode_steps}-step episode "
                     f"(paired-t p = {float(ret['p']):.3g}).")
    lines.append(markdown_table(["baseline", "PPO − baseline: return (m) ± 95 % CI", "p",
                                 "PPO − baseline: final error (m) ± 95 % CI", "p", "verdict (return)"],
                                prows, align_right=[False, True, True, True, True, False]))
    lines += ["", "Positive return differences and negative final-error differences favour PPO.", "", *plain]
    if any(not r[-1].startswith("PPO beats") for r in prows):
        lines.append("- What to try next where PPO does not beat a baseline (`docs/experiments.md`): ≥ 10⁵ steps per "
                     "seed, SAC, a larger `log_std_init` so the policy explores away from the zero action, and maps "
                     "whose error the knobs can compensate.")
    lines += ["",
              f"One training seed, {c.test_episodes} test episodes and {len(prows)} comparisons at the 95 % level: "
              "a demo of the protocol at a demo's budget, not a result. The issue's ≥ 100 paired test episodes and "
              "3 training seeds belong in `docs/experiments.md`, not in the demo."]
    return "\n".join(lines) + "\n"


def _validation_curve(run: Path) -> tuple[list[tuple[int, float]], int]:
    """The validation means per evaluation and the step of the best (EvalCallback keeps the first best)."""
    val = [(int(r["timesteps"]), float(r["mean_return"])) for r in _rows(run / "learning_curve.csv")
           if r["kind"] == "validation"]
    best = max(range(len(val)), key=lambda i: (val[i][1], -i))
    return val, val[best][0]


@contextlib.contextmanager
def _native_threads(n: int) -> Iterator[None]:
    """At most ``n`` threads in the native pools (OpenBLAS of numpy and scipy, OpenMP of torch) while inside.

    Why: the filter's many small LAPACK calls under OpenBLAS's default (one thread per core) ran
    the small preset's stage 2× slower on an idle 2-core machine and ~5× slower on a loaded one
    (355 s against 59 s of training at load 2-3) than with one thread; it is also one thread
    count for every run, so ``make demo`` and ``OMP_NUM_THREADS=1`` give the same numbers.
    threadpoolctl comes with gpytorch (through scikit-learn); without it nothing is limited.
    """
    try:
        from threadpoolctl import threadpool_limits  # optional: not a declared dependency of ours
    except ImportError:  # pragma: no cover - only without scikit-learn
        yield
        return
    with threadpool_limits(limits=int(n)):
        yield


def run_rl_stage(cfg: RLDemoConfig, seed: int, out: Path, say: Callable[[str], None] | None = None,
                 threads: int = 1) -> RLDemoResult:
    """Train, evaluate and tabulate (module docstring) under ``<out>/rl``; returns the tables.

    Args:
        cfg: budget and sizes (``timesteps`` > 0).
        seed: the training seed (the demo seed; the test episodes do not depend on it).
        out: the demo's output folder (must exist); ``rl/`` is created in it.
        say: where progress lines go (None: nowhere).
        threads: native BLAS/OpenMP threads while the stage runs (count; the demo's ``threads``).
    """
    cfg.validate()
    if cfg.timesteps == 0:
        raise ValueError("rl timesteps is 0: the RL stage is skipped, not run")
    if int(threads) < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    with _native_threads(int(threads)):
        return _run(cfg, int(seed), out, say)


def _run(cfg: RLDemoConfig, seed: int, out: Path, say: Callable[[str], None] | None) -> RLDemoResult:
    """``run_rl_stage``'s body: the YAML, training, evaluation and the table (checked arguments)."""
    log = say if say is not None else (lambda _s: None)
    d = out / "rl"
    d.mkdir(exist_ok=True)
    conf = d / "ppo.yml"
    write_text(conf, cfg.yaml_text(), force=True, what="hyperparameter file")
    run = d / "run"
    for stale in ("best_model.zip", "best_vecnormalize.npz"):  # an earlier run's best must not be evaluated
        (run / stale).unlink(missing_ok=True)
    kw = cfg.env_kwargs()
    t0 = time.perf_counter()
    train_agent("ppo", ENV_ID, conf, run, seed=int(seed), maps=MAPS, env_kwargs=kw, eval_freq=int(cfg.eval_freq),
                n_eval_episodes=int(cfg.val_episodes), vec_env=cfg.vec_env)
    t1 = time.perf_counter()
    val, selected = _validation_curve(run)
    log(f"       PPO {cfg.timesteps} steps in {t1 - t0:.1f} s; validation mean return "
        + ", ".join(f"{r:.1f}" for _, r in val) + f" m; selected step {selected}")
    ev = evaluate_agents([str(run)], str(d / "eval"), n_episodes=int(cfg.test_episodes), which="best",
                         knob_episodes=int(cfg.knob_episodes), knob_grid=cfg.knob_grid)
    t2 = time.perf_counter()
    kind = str(json.loads(read_text(run / "manifest.json", what="run manifest"))["vec_env"])
    res = RLDemoResult(config=cfg, seed=int(seed), env_kwargs=kw, vec_env=kind,
                       summary=_rows(ev / "summary.csv"), paired=_rows(ev / "paired.csv"), validation=val,
                       selected_step=selected, timings={"train": t1 - t0, "evaluate": t2 - t1})
    res.table = _markdown(res)
    write_text(d / "table.md", res.table, force=True, what="RL table")
    res.files = {"rl/ppo.yml": conf, "rl/run/manifest.json": run / "manifest.json",
                 "rl/run/best_model.zip": run / "best_model.zip", "rl/run/learning_curve.csv": run / "learning_curve.csv",
                 **{f"rl/eval/{n}": ev / n for n in ("episodes.csv", "summary.csv", "paired.csv", "report.md")},
                 "rl/table.md": d / "table.md"}
    log(f"       {cfg.test_episodes} test episodes × {len(res.summary)} policies in {t2 - t1:.1f} s")
    for line in res.table.splitlines():
        if line.startswith("- against"):
            log("       " + line[2:])
    return res
