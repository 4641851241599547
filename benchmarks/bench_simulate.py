"""Benchmark: simulate a full survey (>= 1,000,000 MBES beams) on the embedded default terrain.

Reference: the goal of issue 2, at most 30 s wall time on the 2-core CI machine. Prints the
time of each stage (plan + vehicle, dead reckoning, ray casting, assembly), beams/s and the peak
resident memory; the last line is one JSON object with the figures.

    python benchmarks/bench_simulate.py            # full survey of the default 1 km x 1 km terrain
    python benchmarks/bench_simulate.py --quick    # a 400 m x 400 m survey, a few seconds
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from auvgp_env.sim.dead_reckoning import corrupt_odometry, integrate_odometry  # noqa: E402
from auvgp_env.sim.planner import outer_loops_then_centre  # noqa: E402
from auvgp_env.sim.simulate import simulate_survey  # noqa: E402
from auvgp_env.sim.sonar import SonarConfig, simulate_pings  # noqa: E402
from auvgp_env.sim.terrain_gen import make_terrain  # noqa: E402
from auvgp_env.sim.vehicle import VehicleConfig, follow_plan  # noqa: E402

GOAL_WALL_S = 30.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small survey (400 m x 400 m) for a smoke run")
    ap.add_argument("--beams", type=int, default=256, help="MBES beams per ping")
    ap.add_argument("--altitude", type=float, default=20.0, help="survey altitude (m)")
    args = ap.parse_args(argv)

    terrain = make_terrain("default", seed=0)
    extent = (0.0, 400.0, 0.0, 400.0) if args.quick else terrain.extent
    sonar = SonarConfig(n_beams=args.beams)

    # End-to-end run (this is the figure the goal is about).
    t0 = time.perf_counter()
    m = simulate_survey(terrain, seed=0, yaw_rate_std=1e-3, altitude=args.altitude, sonar=sonar, extent=extent)
    wall = time.perf_counter() - t0
    n_beams = m.n_pings * m.n_beams

    # Stage profile (re-run each stage alone; same inputs).
    stages = {}
    t = time.perf_counter()
    plan = outer_loops_then_centre(extent, sonar.swath_deg, args.altitude, 0.2, 0.5)
    traj = follow_plan(plan, VehicleConfig(altitude=args.altitude), sonar.ping_period, terrain)
    stages["plan_vehicle_s"] = time.perf_counter() - t
    t = time.perf_counter()
    odom = corrupt_odometry(traj.odometry, np.random.default_rng(0), 1e-3)
    integrate_odometry(traj.poses[0], odom, traj.t)
    stages["dead_reckoning_s"] = time.perf_counter() - t
    t = time.perf_counter()
    simulate_pings(terrain, traj.poses, sonar, np.random.default_rng(0))
    stages["sonar_raycast_s"] = time.perf_counter() - t
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB

    print(f"terrain: {terrain!r}")
    print(f"survey extent: {extent} m, pings: {m.n_pings}, beams/ping: {m.n_beams}, beams: {n_beams}, "
          f"valid: {m.n_valid} ({m.n_valid / n_beams:.1%})")
    print(f"end-to-end wall: {wall:.2f} s  ->  {n_beams / wall:,.0f} beams/s (goal <= {GOAL_WALL_S:.0f} s)")
    for k, v in stages.items():
        print(f"  {k:18s} {v:7.3f} s")
    print(f"final DR drift: {m.dr_drift()[-1]:.2f} m at yaw noise 1e-3 rad/s; peak RSS {peak_mb:.0f} MB")
    goal = bool(wall <= GOAL_WALL_S) if not args.quick else None
    print(json.dumps({
        "beams": int(n_beams),
        "pings": int(m.n_pings),
        "wall_s": round(wall, 3),
        "beams_per_s": round(n_beams / wall, 1),
        "peak_rss_mb": round(peak_mb, 1),
        **{k: round(v, 3) for k, v in stages.items()},
        "goal_wall_s": GOAL_WALL_S,
        "goal_met": goal,
        "quick": bool(args.quick),
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
