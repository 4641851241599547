"""Steps per second of the auvgp environments (single process, one thread).

* TerrainLocalization-v0 with the SVGP-PF agent acting through ``EstimateToAction`` (env step +
  filter step per iteration),
* FilterTuning-v0 with the baseline (paper) action,
* ActiveLocalization-v0 with the straight-line policy (includes ray casting the ping),

at 100 particles x 32 beams on the bundled UI map, with the raster and the compiled predictor.
Episodes are reset as they end (reset time is included, as in training). Goals: >= 1000 steps/s
for TerrainLocalization+PF and FilterTuning, >= 500 for ActiveLocalization. When a goal is missed,
a cProfile of that configuration shows where the time goes. Last line: one JSON object.

    python benchmarks/bench_env.py [--quick]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import platform
import pstats
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402
import torch  # noqa: E402

import auvgp_env  # noqa: E402,F401
from auvgp_env.envs.active_localization import ActiveLocalizationEnv  # noqa: E402
from auvgp_env.envs.filter_tuning import FilterTuningEnv  # noqa: E402
from auvgp_env.envs.terrain_localization import EstimateToAction  # noqa: E402
from auvgp_env.sim.sonar import simulate_pings  # noqa: E402

GOALS = {"TerrainLocalization+PF": 1000.0, "FilterTuning": 1000.0, "ActiveLocalization": 500.0}


def _loop(name: str, predictor: str, steps: int) -> float:
    """Steps/s of ``steps`` steps (episodes reset as they end; construction and first reset excluded)."""
    kw = dict(predictor=predictor, n_particles=100, beams_per_ping=32)
    if name == "TerrainLocalization+PF":
        env = gym.make("auvgp_env/TerrainLocalization-v0", **kw)
        pol = EstimateToAction.svgp_pf(env)
        obs, info = env.reset(seed=0)
        pol.reset(obs, info)
        act = pol.act
    elif name == "FilterTuning":
        env = gym.make("auvgp_env/FilterTuning-v0", **kw)
        obs, info = env.reset(seed=0)
        a = FilterTuningEnv.baseline_action()
        act = lambda o: a  # noqa: E731
        pol = None
    else:
        env = gym.make("auvgp_env/ActiveLocalization-v0", **kw)
        obs, info = env.reset(seed=0)
        a = ActiveLocalizationEnv.straight_action()
        act = lambda o: a  # noqa: E731
        pol = None
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, r, te, tr, info = env.step(act(obs))
        if te or tr:
            obs, info = env.reset()
            if pol is not None:
                pol.reset(obs, info)
    sps = steps / (time.perf_counter() - t0)
    env.close()
    return sps


def _active_breakdown(steps: int) -> dict[str, float]:
    """ms per ActiveLocalization step and per on-line ping simulation (``sonar.simulate_pings``) at the
    poses the straight policy flies, timed without a profiler (whose per-call cost inflates small calls)."""

    env = gym.make("auvgp_env/ActiveLocalization-v0", n_particles=100, beams_per_ping=32)
    base = env.unwrapped
    env.reset(seed=0)
    poses = []
    a = ActiveLocalizationEnv.straight_action()
    t0 = time.perf_counter()
    for _ in range(steps):
        *_, te, tr, info = env.step(a)
        poses.append(info["pose_gt"])
        if te or tr:
            env.reset()
    step_ms = (time.perf_counter() - t0) / steps * 1e3
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for p in poses:
        simulate_pings(base.terrain, p[None], base.sonar, rng)
    ping_ms = (time.perf_counter() - t0) / len(poses) * 1e3
    env.close()
    return {"step_ms": round(step_ms, 3), "simulate_pings_ms": round(ping_ms, 3),
            "simulate_pings_fraction": round(ping_ms / step_ms, 3)}


def _profile(name: str, predictor: str, steps: int, top: int = 12) -> str:
    pr = cProfile.Profile()
    pr.enable()
    _loop(name, predictor, steps)
    pr.disable()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(top)
    return s.getvalue()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="few steps (smoke run)")
    ap.add_argument("--steps", type=int, default=2000, help="steps per configuration")
    ap.add_argument("--no-profile", action="store_true", help="skip the profile of missed goals")
    args = ap.parse_args()
    torch.set_num_threads(1)
    steps = 200 if args.quick else args.steps
    # Warm up: terrain, map, raster (cached on disk) and imports, so timing is the steady state.
    for name in GOALS:
        for pred in ("raster", "compiled"):
            _loop(name, pred, 5)
    res: dict[str, dict[str, float]] = {}
    print(f"{'configuration':28s} {'raster steps/s':>15s} {'compiled steps/s':>17s} {'goal':>6s}")
    # Interleave the configurations twice and keep the best, so a load spike on the shared
    # machine does not land on one configuration only.
    for name in GOALS:
        res[name] = {}
        for pred in ("raster", "compiled"):
            res[name][pred] = max(_loop(name, pred, steps // 2) for _ in range(2))
        print(f"{name:28s} {res[name]['raster']:15.0f} {res[name]['compiled']:17.0f} {GOALS[name]:6.0f}")
    missed = [n for n in GOALS if res[n]["raster"] < GOALS[n]]
    profiles = {}
    if missed and not args.no_profile:
        for n in missed:
            print(f"\nprofile of {n} (raster), top functions by own time:")
            profiles[n] = _profile(n, "raster", max(steps // 4, 100))
            print(profiles[n])
    brk = _active_breakdown(max(steps // 4, 100))
    print(f"\nActiveLocalization: {brk['step_ms']:.2f} ms per step, of which simulate_pings "
          f"{brk['simulate_pings_ms']:.2f} ms ({100 * brk['simulate_pings_fraction']:.0f} %)")
    out = {
        "benchmark": "bench_env",
        "particles": 100,
        "beams": 32,
        "steps": steps,
        "steps_per_s": {n: {p: round(v, 1) for p, v in d.items()} for n, d in res.items()},
        "goal_steps_per_s": GOALS,
        "ratio_to_goal_raster": {n: round(res[n]["raster"] / GOALS[n], 3) for n in GOALS},
        "goals_met_raster": {n: res[n]["raster"] >= GOALS[n] for n in GOALS},
        "active_localization_breakdown": brk,
        "raster_vs_compiled": {n: round(res[n]["raster"] / res[n]["compiled"], 2) for n in GOALS},
        "machine": platform.processor() or platform.machine(),
        "threads": 1,
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
