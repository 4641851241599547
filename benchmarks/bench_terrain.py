"""Ray-casting throughput of Terrain.raycast on the survey workload.

Workload: the default procedural seabed (1 km x 1 km, 2 m cells, -80 ... -15 m), multibeam
pings of 256 beams over a 120 degree swath from a vehicle 20-30 m above the local seabed
with random headings, 60 m maximum range. Reference: the survey simulator's requirement of
1,000,000 beams in at most 30 s (33,333 beams/s).

Small batches: one ping of 32 beams over the 120 degree swath from 20 m above the local seabed,
200 m maximum range (the ActiveLocalization-v0 step), microseconds per ``raycast`` call on the
dense small-batch path against the ray marcher forced on the same rays (reference for the
ratio), and their largest range difference. Prints the figures and, last, one JSON line.

    python benchmarks/bench_terrain.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import auvgp_env.sim.raycast as raycast_mod
from auvgp_env.sim.terrain_gen import make_terrain

REQUIRED_BEAMS_PER_S = 1_000_000 / 30.0


def _one_ping_rays(terrain, n_pings: int, beams: int, rng: np.random.Generator):
    """Origins and directions ``(n_pings, beams, 3)`` of one-ping casts from 20 m altitude."""
    x0, x1, y0, y1 = terrain.extent
    px = rng.uniform(x0 + 100, x1 - 100, n_pings)
    py = rng.uniform(y0 + 100, y1 - 100, n_pings)
    pz = terrain.height(px, py) + 20.0
    yaw = rng.uniform(-np.pi, np.pi, n_pings)
    theta = np.radians(np.linspace(-60.0, 60.0, beams))
    by = np.sin(theta)[None, :]
    bz = -np.cos(theta)[None, :] * np.ones((n_pings, 1))
    dirs = np.stack([-np.sin(yaw)[:, None] * by, np.cos(yaw)[:, None] * by, bz], axis=-1)
    origins = np.broadcast_to(np.column_stack([px, py, pz])[:, None, :], dirs.shape).copy()
    return origins, dirs


def _us_per_ping(terrain, origins, dirs, max_range: float, budget: int, repeats: int) -> tuple[float, np.ndarray]:
    """Best-of-``repeats`` mean microseconds per one-ping raycast with the dense budget set."""
    saved = raycast_mod._DENSE_BUDGET
    raycast_mod._DENSE_BUDGET = budget
    try:
        for k in range(min(10, origins.shape[0])):
            terrain.raycast(origins[k], dirs[k], max_range)  # warm up
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            for k in range(origins.shape[0]):
                terrain.raycast(origins[k], dirs[k], max_range)
            best = min(best, (time.perf_counter() - t0) / origins.shape[0])
        ranges = np.stack([terrain.raycast(origins[k], dirs[k], max_range)[1]
                           for k in range(origins.shape[0])])
    finally:
        raycast_mod._DENSE_BUDGET = saved
    return best * 1e6, ranges


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="250 pings instead of 4000")
    ap.add_argument("--beams", type=int, default=256, help="beams per ping")
    ap.add_argument("--max-range", type=float, default=60.0, help="maximum beam range (m)")
    args = ap.parse_args()

    terrain = make_terrain("default", seed=0)
    pings = 250 if args.quick else 4000
    rng = np.random.default_rng(0)
    x0, x1, y0, y1 = terrain.extent
    px = rng.uniform(x0 + 100, x1 - 100, pings)
    py = rng.uniform(y0 + 100, y1 - 100, pings)
    pz = terrain.height(px, py) + rng.uniform(20.0, 30.0, pings)
    yaw = rng.uniform(-np.pi, np.pi, pings)
    theta = np.radians(np.linspace(-60.0, 60.0, args.beams))
    # Beam k of a ping: [0, sin θ, -cos θ] in the body frame, rotated by the heading.
    by = np.sin(theta)[None, :]
    bz = -np.cos(theta)[None, :] * np.ones((pings, 1))
    dx = -np.sin(yaw)[:, None] * by
    dy = np.cos(yaw)[:, None] * by
    dirs = np.stack([dx, dy, bz], axis=-1).reshape(-1, 3)
    origins = np.repeat(np.column_stack([px, py, pz]), args.beams, axis=0)

    # --- one ping (small batch): dense path vs the marcher on the same rays, interleaved.
    po, pd = _one_ping_rays(terrain, 50 if args.quick else 200, 32, np.random.default_rng(1))
    us_dense = us_march = np.inf
    for _ in range(2):
        ud, r_dense = _us_per_ping(terrain, po, pd, 200.0, 1 << 62, 3)
        um, r_march = _us_per_ping(terrain, po, pd, 200.0, 0, 3)
        us_dense, us_march = min(us_dense, ud), min(us_march, um)
    same_hits = bool(np.array_equal(np.isfinite(r_dense), np.isfinite(r_march)))
    both = np.isfinite(r_dense) & np.isfinite(r_march)
    ping_diff = float(np.max(np.abs(r_dense[both] - r_march[both]))) if both.any() else 0.0
    print(f"one 32-beam ping (200 m range, 20 m altitude): dense path {us_dense:.0f} us/call, "
          f"marcher {us_march:.0f} us/call, speed-up {us_march / us_dense:.2f}x; "
          f"same hits {same_hits}, max range difference {ping_diff:.2e} m")

    terrain.raycast(origins[:1000], dirs[:1000], args.max_range)  # warm up
    t0 = time.perf_counter()
    c0 = time.process_time()
    points, ranges = terrain.raycast(origins, dirs, args.max_range)
    cpu = time.process_time() - c0
    elapsed = time.perf_counter() - t0
    n = origins.shape[0]
    rate = n / elapsed
    hit = np.isfinite(ranges)
    resid = np.abs(points[hit, 2] - terrain.height(points[hit, 0], points[hit, 1]))
    print(f"beams: {n} ({pings} pings x {args.beams}), elapsed {elapsed:.2f} s")
    print(f"throughput: {rate:,.0f} beams/s wall, {n / cpu:,.0f} beams/s per CPU second "
          f"(required {REQUIRED_BEAMS_PER_S:,.0f})")
    print(f"valid returns: {hit.mean():.3f}, max |z - height| at hits: {resid.max():.2e} m")
    print(f"time for 1e6 beams: {1e6 / rate:.2f} s (budget 30 s)")
    print(
        json.dumps(
            {
                "bench": "terrain_raycast",
                "beams": n,
                "elapsed_s": round(elapsed, 3),
                "beams_per_s": round(rate),
                "beams_per_cpu_s": round(n / cpu),
                "reference": "1e6 beams in 30 s",
                "ratio_vs_required": round(rate / REQUIRED_BEAMS_PER_S, 2),
                "valid_fraction": round(float(hit.mean()), 4),
                "max_surface_residual_m": float(resid.max()),
                "ping32_us_dense": round(us_dense, 1),
                "ping32_us_march": round(us_march, 1),
                "ping32_speedup_vs_march": round(us_march / us_dense, 2),
                "ping32_same_hits": same_hits,
                "ping32_max_range_diff_m": ping_diff,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
