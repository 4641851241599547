"""Soak test: 100,000 steps of each environment, with faults injected, in 2 subprocess workers.

Each env's steps are split over two worker tasks; every task runs in a fresh ``spawn`` process
(``multiprocessing.Pool(2, maxtasksperchild=1)``), so its peak RSS belongs to one env alone
(``--quick`` reuses the two processes, and its RSS figures are not judged).
Faults (``auvgp_env.sim.faults``, the rates in ``SOAK_FAULTS``):

* TerrainLocalization-v0 and FilterTuning-v0: every episode's mission is the env's own default
  transect with :func:`inject_faults` applied, then :func:`repair_stamps` (the documented route for
  stamp faults), passed as ``reset(options={"mission": ...})``; every 4th episode is also moved
  2 km off the map ("a map of another area"). When the envs take a ``faults=`` kwarg it is used
  instead (``--no-env-faults`` forces the options route);
* ActiveLocalization-v0 (no mission: pings are simulated on line): ``faults=`` when the env takes
  it, else :func:`inject_ping_faults` wraps the env's ping simulation and
  :func:`inject_odometry_faults` its odometry corruption (one row per step).

Actions are uniform in the action space, 1 % of them scaled x3 (out of bounds: clipped and
counted by the env). Reported per env: steps, faults injected (by kind), errors raised (a
``reset`` follows each), steps with a NaN/inf in the observation or reward (must be 0), rewards
outside the env's documented bound (``reward_range``, must be 0), and peak RSS (``ru_maxrss``)
at 10 %, 50 % and 100 % of each task (flat: growth from 10 % to 100 % within 10 %). Exit status
1 when a NaN or an out-of-bound reward was seen (and, in a full run, when RSS grew over 10 %).
Last line: one JSON object.

    python benchmarks/bench_soak.py [--quick] [--steps 100000] [--workers 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import math
import multiprocessing as mp
import platform
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402
import torch  # noqa: E402

import auvgp_env  # noqa: E402,F401  (registers the ids)
import auvgp_env.envs.active_localization as active_mod  # noqa: E402
from auvgp_env.envs.active_localization import ActiveLocalizationEnv  # noqa: E402
from auvgp_env.envs.base import AUVEnvBase  # noqa: E402
from auvgp_env.envs.config import SharedConfig  # noqa: E402
from auvgp_env.envs.episodes import default_transect  # noqa: E402
from auvgp_env.envs.filter_tuning import FilterTuningEnv  # noqa: E402
from auvgp_env.envs.terrain_localization import TerrainLocalizationEnv  # noqa: E402
from auvgp_env.sim.faults import (  # noqa: E402
    FaultConfig,
    FaultCounts,
    inject_faults,
    inject_odometry_faults,
    inject_ping_faults,
    repair_stamps,
)

ENV_CLASSES: dict[str, type[AUVEnvBase]] = {
    "auvgp_env/TerrainLocalization-v0": TerrainLocalizationEnv,
    "auvgp_env/FilterTuning-v0": FilterTuningEnv,
    "auvgp_env/ActiveLocalization-v0": ActiveLocalizationEnv,
}
ENV_IDS = tuple(ENV_CLASSES)
SOAK_FAULTS = FaultConfig(
    drop_ping_rate=0.05, nan_beam_rate=0.02, inf_beam_rate=0.01, outlier_beam_rate=0.05, outlier_magnitude_m=20.0,
    repeated_stamp_rate=0.02, out_of_order_rate=0.02, odometry_gap_rate=0.01, odometry_gap_length=3,
    odometry_spike_rate=0.01, odometry_spike_magnitude=1.0,
)
MOVE_ONLY = FaultConfig(map_offset_m=(2000.0, 0.0))  # 2 km east of the 1 km default map: no overlap
OTHER_AREA = dataclasses.replace(SOAK_FAULTS, map_offset_m=MOVE_ONLY.map_offset_m)
OTHER_AREA_EVERY = 4  # episodes
RSS_FLAT = 0.10  # allowed growth of peak RSS from 10 % to 100 % of a task


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _env_takes_faults(env_id: str) -> bool:
    """True when the env constructor (or its SharedConfig) accepts a ``faults=`` kwarg."""
    params = set(inspect.signature(ENV_CLASSES[env_id].__init__).parameters)
    return "faults" in params or "faults" in {f.name for f in dataclasses.fields(SharedConfig)}


class _Faulty:
    """Injects the soak's faults into an env and counts them (options route / ping wrapper)."""

    def __init__(self, env_id: str, env: gym.Env, rng: np.random.Generator, via_kwarg: bool) -> None:
        self.env_id, self.env, self.rng, self.via_kwarg = env_id, env, rng, via_kwarg
        self.counts = FaultCounts()
        self.episode = 0
        if env_id.endswith("ActiveLocalization-v0") and not via_kwarg:
            real = active_mod.simulate_pings

            def pings(terrain: Any, poses: Any, sonar: Any, sim_rng: np.random.Generator) -> Any:
                p = real(terrain, poses, sonar, sim_rng)
                b, v, c = inject_ping_faults(p.beams, p.valid, SOAK_FAULTS, self.rng)
                self.counts += c
                return dataclasses.replace(p, beams=b, valid=v)

            real_corrupt = active_mod.corrupt_step

            def corrupt(odo_true: Any, pose: Any, noise: Any, sim_rng: np.random.Generator) -> Any:
                odo, da = real_corrupt(odo_true, pose, noise, sim_rng)
                odo, c = inject_odometry_faults(odo, SOAK_FAULTS, self.rng)  # one step: a gap is one row
                self.counts += c
                return odo, da

            active_mod.simulate_pings = pings  # this worker process only
            active_mod.corrupt_step = corrupt

    def reset(self) -> tuple[Any, dict[str, Any]]:
        self.episode += 1
        base: AUVEnvBase = self.env.unwrapped  # type: ignore[assignment]
        seed = int(self.rng.integers(2**31))
        if self.env_id.endswith("ActiveLocalization-v0"):
            return self.env.reset(seed=seed)
        other_area = self.episode % OTHER_AREA_EVERY == 0
        if self.via_kwarg and not other_area:
            return self.env.reset(seed=seed)
        m = default_transect(base.cfg, base.terrain, self.rng)
        # With faults= the env injects the soak's faults itself; only the move to another area is ours.
        cfg = (MOVE_ONLY if self.via_kwarg else OTHER_AREA) if other_area else SOAK_FAULTS
        m, c = inject_faults(m, cfg, self.rng)
        m, _ = repair_stamps(m)
        self.counts += c
        return self.env.reset(seed=seed, options={"mission": m})

    def kwarg_counts(self, info: dict[str, Any]) -> None:
        """With ``faults=``, the env reports its counts in ``info["faults"]`` (episode totals)."""
        f = info.get("faults")
        if isinstance(f, dict):
            self.counts += FaultCounts(**{k: int(v) for k, v in f.items() if k in FaultCounts.__dataclass_fields__})


def _reward_bounds(env: gym.Env) -> tuple[float, float]:
    """The env's documented reward interval: ``[-reward_bound, 0]`` where the env states its
    ``reward_bound`` (issue 16), else gymnasium's ``reward_range``."""
    bound = getattr(env.unwrapped, "reward_bound", None)
    if bound is not None:
        return -float(bound), 0.0
    lo, hi = getattr(env.unwrapped, "reward_range", (-math.inf, math.inf))
    return float(lo), float(hi)


def _finite(obs: Any) -> bool:
    vals = obs.values() if isinstance(obs, dict) else [obs]
    return all(bool(np.all(np.isfinite(np.asarray(v, dtype=np.float64)))) for v in vals)


def _run_task(task: tuple[str, int, int, bool]) -> dict[str, Any]:
    """One worker task: ``steps`` steps of ``env_id`` from ``seed``; the soak's counters and RSS."""
    env_id, steps, seed, use_kwarg = task
    torch.set_num_threads(1)
    via_kwarg = use_kwarg and _env_takes_faults(env_id)
    kw: dict[str, Any] = {"faults": SOAK_FAULTS} if via_kwarg else {}
    env = gym.make(env_id, **kw)
    rng = np.random.default_rng(seed)
    fx = _Faulty(env_id, env, rng, via_kwarg)
    lo, hi = _reward_bounds(env)
    res: dict[str, Any] = {"env": env_id, "steps": 0, "episodes": 0, "errors": 0, "error_types": {},
                           "nan_steps": 0, "reward_out_of_bound": 0, "reward_min": math.inf, "reward_bound": [lo, hi],
                           "faults_via": "kwarg" if via_kwarg else ("ping wrapper" if "Active" in env_id else "options")}
    marks = {max(1, steps // 10): "rss_10", max(1, steps // 2): "rss_50", steps: "rss_100"}
    obs, info = fx.reset()
    t0 = time.perf_counter()
    for k in range(1, steps + 1):
        a = env.action_space.sample() if rng.random() > 0.01 else 3.0 * env.action_space.sample()
        try:
            obs, r, te, tr, info = env.step(a)
        except Exception as exc:  # counted, not hidden: the soak reports every error type
            res["errors"] += 1
            key = f"{type(exc).__name__}: {str(exc)[:120]}"
            res["error_types"][key] = res["error_types"].get(key, 0) + 1
            te, tr, r = True, False, 0.0
        else:
            res["nan_steps"] += int(not (_finite(obs) and math.isfinite(r)))
            res["reward_out_of_bound"] += int(not lo <= r <= hi)
            res["reward_min"] = min(res["reward_min"], float(r))
        res["steps"] = k
        if k in marks:
            res[marks[k]] = round(_peak_rss_mb(), 1)
        if te or tr:
            if via_kwarg:
                fx.kwarg_counts(info)
            res["episodes"] += 1
            obs, info = fx.reset()
    if via_kwarg:  # the unfinished last episode's faults
        fx.kwarg_counts(info)
    res["seconds"] = round(time.perf_counter() - t0, 2)
    res["faults"] = fx.counts.as_dict()
    env.close()
    return res


def _merge(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """The two tasks of one env, added up (RSS: per task, and the worst growth)."""
    out: dict[str, Any] = {"steps": 0, "episodes": 0, "errors": 0, "nan_steps": 0, "reward_out_of_bound": 0}
    for p in parts:
        for k in out:
            out[k] += p[k]
    faults = FaultCounts()
    errors: dict[str, int] = {}
    for p in parts:
        faults += FaultCounts(**p["faults"])
        for k, v in p["error_types"].items():
            errors[k] = errors.get(k, 0) + v
    out["faults"] = faults.total
    out["faults_by_kind"] = faults.as_dict()
    out["error_types"] = errors
    out["reward_min"] = min(p["reward_min"] for p in parts)
    out["reward_bound"] = parts[0]["reward_bound"]
    out["faults_via"] = parts[0]["faults_via"]
    out["rss_mb"] = [{"10%": p["rss_10"], "50%": p["rss_50"], "100%": p["rss_100"]} for p in parts]
    out["rss_growth"] = round(max(p["rss_100"] / p["rss_10"] - 1.0 for p in parts), 4)
    out["steps_per_s"] = round(sum(p["steps"] / p["seconds"] for p in parts) / len(parts), 1)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="2,000 steps per env (smoke run; RSS not judged)")
    ap.add_argument("--steps", type=int, default=100_000, help="steps per env (split over the workers)")
    ap.add_argument("--workers", type=int, default=2, help="subprocess workers")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-env-faults", action="store_true", help="inject through reset options even if the envs take faults=")
    args = ap.parse_args()
    steps = 2000 if args.quick else int(args.steps)
    if steps < 2 * args.workers or args.workers < 1:
        ap.error(f"--steps must be >= 2 x --workers and --workers >= 1, got {steps} and {args.workers}")
    per = steps // args.workers
    tasks = [(eid, per, args.seed * 1000 + 10 * i + w, not args.no_env_faults)
             for i, eid in enumerate(ENV_IDS) for w in range(args.workers)]
    t0 = time.perf_counter()
    # A fresh process per task, so each peak RSS is one env's; --quick reuses the two workers
    # (its RSS is not judged) to save four interpreter and torch start-ups.
    with mp.get_context("spawn").Pool(args.workers, maxtasksperchild=None if args.quick else 1) as pool:
        parts = pool.map(_run_task, tasks, chunksize=1)
    wall = time.perf_counter() - t0
    envs = {eid.split("/")[1]: _merge([p for p in parts if p["env"] == eid]) for eid in ENV_IDS}
    print(f"{'env':28s} {'steps':>7s} {'faults':>7s} {'errors':>6s} {'NaN':>4s} {'oob':>4s} {'RSS MB 10/50/100 %':>22s} {'growth':>7s}")
    for name, e in envs.items():
        rss = " ".join(f"{r['10%']:.0f}/{r['50%']:.0f}/{r['100%']:.0f}" for r in e["rss_mb"])
        print(f"{name:28s} {e['steps']:7d} {e['faults']:7d} {e['errors']:6d} {e['nan_steps']:4d} "
              f"{e['reward_out_of_bound']:4d} {rss:>22s} {100 * e['rss_growth']:6.1f}%")
        for k, v in e["error_types"].items():
            print(f"    error x{v}: {k}")
    nan = sum(e["nan_steps"] for e in envs.values())
    oob = sum(e["reward_out_of_bound"] for e in envs.values())
    rss_ok = all(e["rss_growth"] <= RSS_FLAT for e in envs.values())
    summary = {
        "quick": args.quick, "steps_per_env": steps, "workers": args.workers, "wall_s": round(wall, 1),
        "steps": sum(e["steps"] for e in envs.values()), "faults": sum(e["faults"] for e in envs.values()),
        "errors": sum(e["errors"] for e in envs.values()), "nan_steps": nan, "reward_out_of_bound": oob,
        "rss_flat_within_10pct": rss_ok, "envs": envs, "python": platform.python_version(),
    }
    print(json.dumps(summary))
    bad = nan > 0 or oob > 0 or (not args.quick and not rss_ok)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
