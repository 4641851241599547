"""``auvgp evaluate-agents``: trained models and the baselines on the test split, paired, as tables.

Every policy (the runs of ``auvgp train-agent`` and the env's baselines,
``auvgp_env.experiments.rl_baselines``) runs the same first ``--n-episodes`` episodes of the
``test`` split (same terrains, same reset seeds: paired). FilterTuning's ``best_knobs`` are
searched on training episodes first (``rl_knob_search``); its ``dr`` row is
TerrainLocalization-v1's zero action on the same missions. Written to ``--out`` (atomically):

| file | what |
|---|---|
| ``episodes.csv`` | one row per policy and episode: seed, terrain, return (m), mean and final position error (m), steps, left the map |
| ``summary.csv`` | per policy: mean return ± 95 % CI, IQM of return and of final error with bootstrap 95 % CIs |
| ``paired.csv`` | every model against every baseline: mean paired difference (model − baseline) of return and final error, 95 % CI, paired-t p |
| ``report.md`` | the same as Markdown tables, with links to the figures |
| ``traces.npz`` | per-step position error and true / estimated xy of every policy and episode (``rl_figures.read_traces``) |
| ``learning_curves.png`` | validation and training returns of the runs vs timesteps (with runs that have a ``learning_curve.csv``) |
| ``error_over_time.png`` | position error vs step: median and interquartile band over the test episodes, per policy |
| ``example_tracks.png`` | true, DR and estimated tracks of the first test episode over the episode's map mean |

``--no-figures`` skips the PNGs (and their links). Same runs, options and seeds → identical
tables and figures (the bootstrap is seeded); ``traces.npz`` holds identical arrays (its zip
members carry the write time).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from auvgp_env.envs.config import SharedConfig
from auvgp_env.experiments.report import format_mean_ci, markdown_table
from auvgp_env.experiments.rl_baselines import ConstantPolicy, GreedyGradientPolicy, LawnmowerPolicy, RandomPolicy
from auvgp_env.experiments.rl_envs import SplitEnv, run_episodes
from auvgp_env.experiments.rl_figures import (
    Background,
    Traces,
    error_over_time_figure,
    example_tracks_figure,
    learning_curves_figure,
    map_background,
    pad_traces,
    read_learning_curve,
    track_view,
    write_traces,
)
from auvgp_env.experiments.rl_knob_search import DEFAULT_GRID, search_constant_knobs
from auvgp_env.experiments.rl_stats import iqm_bootstrap_ci, paired_difference
from auvgp_env.experiments.rl_train import _json_kwargs, _read_manifest, load_run
from auvgp_env.experiments.splits import MAP_SETTINGS
from auvgp_env.fileio import ensure_output_dir, write_text
from maps.figures import save_figure
from maps.metrics import mean_ci95

__all__ = ["baselines_for", "evaluate_agents", "add_cli_arguments", "cli_main"]

# Env kwargs both replay envs take (a TerrainLocalization-only one, e.g. action_range_m, rules out the pf baseline).
_SHARED_KWARGS = frozenset(f.name for f in fields(SharedConfig)) | {"faults"}

_FIELDS = ["policy", "episode_seed", "terrain", "terrain_seed", "return_m", "mean_error_m", "final_error_m",
           "steps", "terminated"]


def baselines_for(env_id: str, maps: str, env_kwargs: dict[str, Any], knob_episodes: int = 6,
                  knob_grid: tuple[tuple[float, ...], ...] = DEFAULT_GRID) -> list[tuple[str, Any, str]]:
    """``(name, policy, env id it runs on)`` of every baseline of ``env_id`` (the -v1 ids)."""
    if "FilterTuning" in env_id:
        best, _ = search_constant_knobs(env_id, maps, env_kwargs, knob_episodes, knob_grid)
        out = [("paper_pf", ConstantPolicy(np.zeros(4)), env_id),
               ("best_knobs " + json.dumps([round(float(v), 2) for v in best]), ConstantPolicy(best), env_id)]
        if env_id.endswith("-v1"):  # the same mission and initial estimate as TerrainLocalization-v1
            out.append(("dr", ConstantPolicy(np.zeros(3)), env_id.replace("FilterTuning", "TerrainLocalization")))
        return out
    if "TerrainLocalization" in env_id:
        out = [("dr", ConstantPolicy(np.zeros(3)), env_id)]
        if env_id.endswith("-v1") and set(env_kwargs) <= _SHARED_KWARGS:
            # The SVGP-PF on the same mission and initial estimate, with the episode's own agent seed:
            # FilterTuning-v1's zero action (its filter is the PF that EstimateToAction would run here).
            out.append(("pf", ConstantPolicy(np.zeros(4)), env_id.replace("TerrainLocalization", "FilterTuning")))
        return out
    if "ActiveLocalization" in env_id:
        if env_kwargs.get("control_speed"):
            raise ValueError("the ActiveLocalization baselines steer only: evaluate with control_speed=False")
        return [("straight", ConstantPolicy([0.0]), env_id), ("circling", ConstantPolicy([1.0]), env_id),
                ("lawnmower", LawnmowerPolicy(), env_id), ("random", RandomPolicy(1, seed=0), env_id),
                ("greedy", GreedyGradientPolicy(), env_id)]
    raise ValueError(f"no baselines for {env_id!r}; use an auvgp_env id")


class _TracedSplitEnv(SplitEnv):
    """``SplitEnv`` that keeps each episode's per-step position error and true / estimated xy (m)
    from ``info``, and the map (predictor, extent) of the episodes in ``keep_maps``; it steps the
    same env with the same calls, so the scored episodes are unchanged."""

    def __init__(self, *args: Any, keep_maps: tuple[int, ...] = (), **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.err: list[list[float]] = []
        self.gt: list[list[Any]] = []
        self.est: list[list[Any]] = []
        self.keep_maps = keep_maps
        self.maps_of: dict[int, tuple[Any, Any]] = {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = super().reset(seed=seed, options=options)
        if len(self.err) in self.keep_maps:
            base = self._current.unwrapped
            if hasattr(base, "predictor") and hasattr(base, "map_extent"):
                self.maps_of[len(self.err)] = (base.predictor, base.map_extent)
        self.err.append([])
        self.gt.append([])
        self.est.append([])
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, r, term, trunc, info = super().step(action)
        self.err[-1].append(float(info["position_error"]))
        self.gt[-1].append(np.asarray(info["pose_gt"], dtype=np.float64)[:2])
        self.est[-1].append(np.asarray(info["estimate"], dtype=np.float64)[:2])
        return obs, r, term, trunc, info


def _csv(rows: list[dict[str, Any]], fields: list[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items() if k in fields})
    return buf.getvalue()


def evaluate_agents(runs: list[str], out_dir: str, *, n_episodes: int = 20, which: str = "best",
                    env_id: str | None = None, maps: str = "oracle", env_kwargs: dict[str, Any] | None = None,
                    knob_episodes: int = 6, knob_grid: tuple[tuple[float, ...], ...] = DEFAULT_GRID,
                    n_boot: int = 2000, figures: bool = True, example_episodes: tuple[int, ...] = (0,)) -> Path:
    """Evaluate ``runs`` (train-agent folders) and the baselines on the test split; returns the output folder.

    Without runs, ``env_id`` / ``maps`` / ``env_kwargs`` name the setting (baselines only). With
    runs, every run must share one env id, map setting and env kwargs (a paired comparison).
    ``figures``: write the PNGs (module docstring); ``example_episodes``: the test episode
    indices (< ``n_episodes``) of ``example_tracks.png``, one panel each.
    """
    if figures and (not example_episodes or any(not 0 <= e < n_episodes for e in example_episodes)):
        raise ValueError(f"example episodes {list(example_episodes)} must be indices in [0, {n_episodes}) "
                         "(--n-episodes)")
    policies: list[tuple[str, Any, str]] = []
    settings = set()
    manifests: list[tuple[Path, dict[str, Any]]] = []
    for i, run in enumerate(runs):
        pol = load_run(run, which)  # FileNotFoundError / ValueError with the reason
        man = _read_manifest(Path(run))
        manifests.append((Path(run), man))
        settings.add((man["env_id"], man["maps"], json.dumps(man["env_kwargs"], sort_keys=True)))
        policies.append((f"{man['algo']}_seed{man['seed']}" + (f"_{i}" if len(runs) > 1 else ""), pol, man["env_id"]))
    if len(settings) > 1:
        raise ValueError(f"the runs were trained on different settings {sorted(settings)}; evaluate them separately")
    if settings:
        env_id, maps, kw_text = next(iter(settings))
        env_kwargs = json.loads(kw_text)
    if env_id is None:
        raise ValueError("pass --run (a train-agent folder) or --env for a baselines-only table")
    kw = dict(env_kwargs or {})
    out = ensure_output_dir(out_dir)
    n_models = len(policies)
    policies += baselines_for(env_id, maps, kw, knob_episodes, knob_grid)
    records: dict[str, list[dict[str, Any]]] = {}
    traced: list[_TracedSplitEnv] = []
    for k, (name, pol, eid) in enumerate(policies):
        env = _TracedSplitEnv(eid, "test", maps, kw, n_episodes=n_episodes,
                              keep_maps=tuple(example_episodes) if k == 0 else ())
        records[name] = [{"policy": name, **r} for r in run_episodes(pol, env, n_episodes)]
        env.close()
        traced.append(env)
    names = [p[0] for p in policies]
    summary = []
    for name in names:
        ret = [r["return_m"] for r in records[name]]
        fin = [r["final_error_m"] for r in records[name]]
        m, h = mean_ci95(ret)
        iq, lo, hi = iqm_bootstrap_ci(ret, n_boot, seed=0)
        fq, flo, fhi = iqm_bootstrap_ci(fin, n_boot, seed=0)
        summary.append({"policy": name, "n": len(ret), "mean_return_m": m, "ci95_return_m": h, "iqm_return_m": iq,
                        "iqm_return_lo": lo, "iqm_return_hi": hi, "mean_final_error_m": float(np.mean(fin)),
                        "iqm_final_error_m": fq, "iqm_final_error_lo": flo, "iqm_final_error_hi": fhi,
                        "left_map": sum(r["terminated"] for r in records[name])})
    paired = []
    for model in names[:n_models]:
        for base in names[n_models:]:
            for metric in ("return_m", "final_error_m"):
                d = paired_difference([r[metric] for r in records[model]], [r[metric] for r in records[base]])
                paired.append({"model": model, "baseline": base, "metric": metric, "mean_diff": d["mean"],
                               "ci95": d["half_width"], "p": d["p"], "n": int(d["n"])})
    all_rows = [r for name in names for r in records[name]]
    write_text(out / "episodes.csv", _csv(all_rows, _FIELDS), force=True, what="episodes table")
    write_text(out / "summary.csv", _csv(summary, list(summary[0])), force=True, what="summary table")
    write_text(out / "paired.csv", _csv(paired, ["model", "baseline", "metric", "mean_diff", "ci95", "p", "n"]),
               force=True, what="paired table")
    tr = Traces(names, [r["episode_seed"] for r in records[names[0]]], pad_traces([t.err for t in traced]),
                pad_traces([t.gt for t in traced], 2), pad_traces([t.est for t in traced], 2))
    write_traces(out / "traces.npz", tr)
    links = _figures(out, tr, manifests, traced[0].maps_of, maps, kw, example_episodes) if figures else []
    report = _markdown(env_id, maps, kw, n_episodes, summary, paired)
    if links:
        report += "\n## Figures\n\n" + "\n\n".join(f"![{what}]({name})" for name, what in links) + "\n"
    write_text(out / "report.md", report, force=True, what="report")
    return out


def _figures(out: Path, tr: Traces, manifests: list[tuple[Path, dict[str, Any]]], maps_of: dict[int, tuple[Any, Any]],
             maps: str, kw: dict[str, Any], example_episodes: tuple[int, ...]) -> list[tuple[str, str]]:
    """Write the PNGs into ``out`` (``manifests``: each run folder with its manifest); ``(file name,
    caption)`` of each written."""
    links = []
    curves = []
    for run, man in manifests:
        path = run / "learning_curve.csv"
        if path.is_file():
            curves.append(read_learning_curve(path, man["algo"], man["seed"]))
    if curves:
        scale = float(kw.get("reward_scale", 1.0))
        unit = "m" if scale == 1.0 else f"m × reward_scale {scale:g}"
        save_figure(learning_curves_figure(curves, return_unit=unit), out / "learning_curves.png")
        links.append(("learning_curves.png", "learning curves: validation and training returns vs timesteps"))
    save_figure(error_over_time_figure(tr), out / "error_over_time.png")
    links.append(("error_over_time.png", "position error over time: median and interquartile band per policy"))
    if maps == "oracle" and kw.get("surveyed_patches") is not None:  # the truth over the discs, the prior elsewhere
        label = "map depth z (m): true seabed over the surveyed discs, prior mean elsewhere"
    elif maps == "oracle":
        label = "true seabed depth z (m), the oracle map"
    else:
        label = f"{maps.upper()} map mean depth z (m)"
    backgrounds: list[Background | None] = []
    for e in example_episodes:
        m = maps_of.get(e)
        backgrounds.append(None if m is None else map_background(m[0], m[1], track_view(tr, e), label=label))
    save_figure(example_tracks_figure(tr, example_episodes, backgrounds), out / "example_tracks.png")
    links.append(("example_tracks.png", "example tracks: true, DR and estimated positions over the map"))
    return links


def _markdown(env_id: str, maps: str, kw: dict[str, Any], n: int, summary: list[dict[str, Any]],
              paired: list[dict[str, Any]]) -> str:
    head = (f"# {env_id} on the test split\n\nMap setting `{maps}`, env kwargs `{json.dumps(kw, sort_keys=True)}`, "
            f"{n} paired test episodes (same terrains and seeds for every policy). Return = sum of per-step "
            "rewards in metres (higher is better); final error = position error at the last step (m).\n\n")
    rows = [[s["policy"], format_mean_ci(s["mean_return_m"], s["ci95_return_m"], 1),
             f"{s['iqm_return_m']:.1f} [{s['iqm_return_lo']:.1f}, {s['iqm_return_hi']:.1f}]",
             f"{s['mean_final_error_m']:.2f}",
             f"{s['iqm_final_error_m']:.2f} [{s['iqm_final_error_lo']:.2f}, {s['iqm_final_error_hi']:.2f}]",
             str(s["left_map"])] for s in summary]
    text = head + markdown_table(["policy", "mean return ± 95 % CI (m)", "IQM return [95 % bootstrap CI]",
                                  "mean final error (m)", "IQM final error [95 % CI] (m)", "left map"], rows)
    if paired:
        prow = [[p["model"], p["baseline"], p["metric"], format_mean_ci(p["mean_diff"], p["ci95"], 2),
                 f"{p['p']:.3g}"] for p in paired]
        text += ("\n\n## Paired differences (model − baseline)\n\nPositive return differences and negative "
                 "final-error differences favour the model.\n\n")
        text += markdown_table(["model", "baseline", "metric", "mean difference ± 95 % CI", "paired-t p"], prow)
    return text + "\n"


def _grid(text: str) -> tuple[tuple[float, ...], ...]:
    """``--knob-grid``: JSON ``[[a0 values], [a1 values], ...]`` in [-1, 1]."""
    try:
        v = json.loads(text)
        grid = tuple(tuple(float(x) for x in axis) for axis in v)
    except (json.JSONDecodeError, TypeError, ValueError):
        raise ValueError(f"--knob-grid must be a JSON list of value lists, e.g. '[[-1, 0], [0], [0], [0]]'; got {text!r}") from None
    if not grid or any(not axis or any(abs(x) > 1 for x in axis) for axis in grid):
        raise ValueError(f"--knob-grid needs at least one value in [-1, 1] per action component; got {text!r}")
    return grid


def add_cli_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``auvgp evaluate-agents``."""
    p.add_argument("--run", action="append", default=[], help="a train-agent --out folder (repeatable)")
    p.add_argument("--out", required=True, help="output folder (created; its tables are replaced)")
    p.add_argument("--n-episodes", type=int, default=20, help="paired test episodes per policy")
    p.add_argument("--which", choices=("best", "final"), default="best", help="validation-selected or final model")
    p.add_argument("--env", default=None, help="env id for a baselines-only table (without --run)")
    p.add_argument("--maps", choices=MAP_SETTINGS, default="oracle", help="split setting (without --run)")
    p.add_argument("--env-kwargs", type=_json_kwargs, default={}, help="gym.make arguments as JSON (without --run)")
    p.add_argument("--knob-episodes", type=int, default=6, help="training episodes per grid action (FilterTuning)")
    p.add_argument("--knob-grid", type=_grid, default=DEFAULT_GRID,
                   help="FilterTuning's constant-knob grid: a JSON list of value lists, one per action component")
    p.add_argument("--no-figures", action="store_true", help="write the tables only (no PNGs)")
    p.add_argument("--example-episode", type=int, action="append", default=None,
                   help="test episode index drawn in example_tracks.png (repeatable; default: 0)")


def cli_main(args: argparse.Namespace) -> int:
    """Run ``auvgp evaluate-agents``."""
    out = evaluate_agents(args.run, args.out, n_episodes=args.n_episodes, which=args.which, env_id=args.env,
                          maps=args.maps, env_kwargs=args.env_kwargs, knob_episodes=args.knob_episodes,
                          knob_grid=args.knob_grid, figures=not args.no_figures,
                          example_episodes=tuple(args.example_episode or (0,)))
    print(f"wrote {out / 'report.md'}")
    return 0
