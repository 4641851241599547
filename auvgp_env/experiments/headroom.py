"""The headroom of a localization task: dead reckoning, the SVGP-PF on the map, and the same filter
on the true seabed, on the same split episodes; ``auvgp headroom``.

A benchmark separates policies only where the default filter beats dead reckoning and a filter
that knows more (here: the true seabed as its map, the oracle) does better still. Three agents
play the same episodes (split, index, seed, mission and initial estimate):

| agent | what it runs |
| --- | --- |
| ``dr`` | ``TerrainLocalization-v1``'s zero action: the mission's odometry integrated from the offset initial estimate |
| ``svgp_pf`` | ``FilterTuning-v1``'s zero action on the map setting's maps (the default SVGP-PF) |
| ``oracle_pf`` | the same filter and episode with the true seabed as its map (``maps="oracle"``) |

Per agent: the mean position error over the episode and the final one (m). Paired differences
against DR with 95 % CIs (``rl_stats.paired_difference``), and the normalised score of D4RL's
kind on the mean error, ``(DR − agent) / (DR − oracle)``: 0 for DR, 1 for the oracle, with a
percentile-bootstrap 95 % interval over episodes.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from auvgp_env.experiments.report import markdown_table
from auvgp_env.experiments.rl_baselines import ConstantPolicy
from auvgp_env.experiments.rl_envs import SplitEnv, run_episodes
from auvgp_env.experiments.rl_stats import paired_difference
from auvgp_env.experiments.splits import MAP_SETTINGS, SPLITS
from auvgp_env.fileio import ensure_output_dir, write_text

__all__ = ["AGENTS", "run_headroom", "normalised_score", "headroom_rows", "parse_set", "add_cli_arguments", "cli_main"]

AGENTS = ("dr", "svgp_pf", "oracle_pf")
_TL, _FT = "auvgp_env/TerrainLocalization-v1", "auvgp_env/FilterTuning-v1"


def _records(env_id: str, split: str, maps: str, n: int, first: int, kw: dict[str, Any]) -> list[dict[str, Any]]:
    env = SplitEnv(env_id, split, maps, env_kwargs=kw, start=first)
    try:
        return run_episodes(ConstantPolicy(np.zeros(env.action_space.shape, dtype=np.float32)), env, n)
    finally:
        env.close()


def run_headroom(maps: str, split: str = "test", n_episodes: int = 16, first_episode: int = 0,
                 env_kwargs: dict[str, Any] | None = None, progress: bool = True) -> dict[str, list[dict[str, Any]]]:
    """Episode records (``rl_envs.run_episodes``) of each of :data:`AGENTS` on episodes
    ``first_episode .. first_episode + n_episodes - 1`` of ``split`` with ``maps``'s maps."""
    if maps not in MAP_SETTINGS or maps == "oracle":
        raise ValueError(f"maps must be a learned-map setting ({', '.join(m for m in MAP_SETTINGS if m != 'oracle')}), "
                         f"got {maps!r}: the oracle is the third agent")
    kw = dict(env_kwargs or {})
    out: dict[str, list[dict[str, Any]]] = {}
    for agent, env_id, m in (("dr", _TL, maps), ("svgp_pf", _FT, maps), ("oracle_pf", _FT, "oracle")):
        t0 = time.perf_counter()
        out[agent] = _records(env_id, split, m, n_episodes, first_episode, kw)
        if progress:
            e = np.mean([r["mean_error_m"] for r in out[agent]])
            print(f"[headroom] {agent}: mean error {e:.2f} m over {n_episodes} episodes "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    return out


def normalised_score(dr: ArrayLike, agent: ArrayLike, oracle: ArrayLike, n_boot: int = 2000,
                     seed: int = 0) -> tuple[float, float, float]:
    """``(score, low, high)``: ``(mean(dr) − mean(agent)) / (mean(dr) − mean(oracle))`` of paired
    per-episode errors (m) and its percentile-bootstrap 95 % interval over episodes."""
    d, a, o = (np.asarray(v, dtype=np.float64) for v in (dr, agent, oracle))
    if not (d.shape == a.shape == o.shape) or d.ndim != 1 or d.size == 0:
        raise ValueError(f"paired errors need the same episodes: {d.shape}, {a.shape}, {o.shape}")
    idx = np.random.default_rng(seed).integers(0, d.size, size=(int(n_boot), d.size))
    den = d[idx].mean(1) - o[idx].mean(1)
    boots = np.where(den > 0, (d[idx].mean(1) - a[idx].mean(1)) / np.where(den > 0, den, 1.0), np.nan)
    lo, hi = np.nanpercentile(boots, [2.5, 97.5]) if np.isfinite(boots).any() else (np.nan, np.nan)
    gap = d.mean() - o.mean()
    score = float((d.mean() - a.mean()) / gap) if gap > 0 else float("nan")
    return score, float(lo), float(hi)


_COLUMNS = ("agent", "mean error (m)", "final error (m)", "mean − DR (m)", "95 % CI", "normalised score", "95 % CI ")


def headroom_rows(records: dict[str, list[dict[str, Any]]]) -> list[list[Any]]:
    """One table row per agent (see :data:`_COLUMNS`)."""
    err = {a: np.array([r["mean_error_m"] for r in records[a]]) for a in AGENTS}
    rows = []
    for a in AGENTS:
        fin = np.mean([r["final_error_m"] for r in records[a]])
        d = paired_difference(err[a], err["dr"])
        s, lo, hi = normalised_score(err["dr"], err[a], err["oracle_pf"])
        rows.append([a, float(err[a].mean()), float(fin), d["mean"], f"± {d['half_width']:.2f}", s,
                     f"[{lo:.2f}, {hi:.2f}]"])
    return rows


def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``auvgp headroom``."""
    parser.add_argument("--maps", required=True, choices=[m for m in MAP_SETTINGS if m != "oracle"],
                        help="the map setting of the split (vessel-ui, usbl-ui: registered prior maps; terrain-ui: "
                             "the AUV's own survey)")
    parser.add_argument("--split", choices=SPLITS, default="test")
    parser.add_argument("--episodes", type=int, default=16, help="episodes (paired across the agents)")
    parser.add_argument("--first-episode", type=int, default=0, help="index of the first episode of the split")
    parser.add_argument("--episode-steps", type=int, default=500, help="pings scored per episode (-v1 episode_steps)")
    parser.add_argument("--particles", type=int, default=100, help="particles of the SVGP-PF (n_particles)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="another gym.make keyword argument of the envs (repeatable; VALUE as JSON, else a "
                             "string), e.g. --set init_heading_std_deg=3")
    parser.add_argument("--out", required=True, help="output folder (created if missing)")


def parse_set(items: Sequence[str]) -> dict[str, Any]:
    """``["key=value", ...]`` → ``{key: value}`` (the value parsed as JSON, else kept as a string)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set takes KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = json.loads(raw)
        except json.JSONDecodeError:
            out[key.strip()] = raw
    return out


def cli_main(args: argparse.Namespace) -> int:
    """Run ``auvgp headroom``."""
    out = ensure_output_dir(args.out)
    extra = parse_set(args.set)
    kw = {"episode_steps": args.episode_steps, "max_episode_steps": args.episode_steps, "n_particles": args.particles,
          **extra}
    rec = run_headroom(args.maps, args.split, args.episodes, args.first_episode, kw)
    cmd = (f"auvgp headroom --maps {args.maps} --split {args.split} --episodes {args.episodes} --first-episode "
           f"{args.first_episode} --episode-steps {args.episode_steps} --particles {args.particles}"
           + "".join(f" --set {s}" for s in args.set))
    table = markdown_table(list(_COLUMNS), headroom_rows(rec), digits=3)
    write_text(out / "headroom.md", f"# Headroom\n\n`{cmd}`\n\n{table}\n", force=True)
    write_text(out / "headroom.json", json.dumps({"command": cmd, "env_kwargs": kw, "episodes": rec}, indent=1) + "\n",
               force=True)
    print(table)
    print(f"wrote {out / 'headroom.md'}")
    return 0
