"""Raster build time against the compiled predictor's own speed, and where the time goes.

A map with S inducing points over a 1.2 km × 1 km extent (random but well-posed parameters: the
data-scaled hyperparameter start on synthetic soundings, a random whitened q(u) so that the
variance term is not the prior's), rastered at 1 m (1201 × 1001 = 1.2 M nodes). Timed side by
side in one run, on the CPU (``--threads`` torch threads):

* ``compile``: building the ``CompiledPredictor`` (caches, LDLᵀ factorisation, self-check);
* ``predict_latent``: one batched float64 ``predict_latent`` (mean and variance) over all the
  nodes on an already compiled predictor: the compiled predictor's speed, the target;
* ``raster_build``: ``RasterPredictor(map, 1.0)`` as the env builds it (compile + the batched
  call + grid bookkeeping);
* ``predict_latent_chunk8192`` (``--quick`` or ``--chunk-compare``): the same call in blocks of 8192
  instead of 512 (larger blocks are what a GPU wants; on the CPU they are slower: the
  (chunk × S) block leaves the cache);
* ``cache_write`` / ``cache_read``: the env's on-disk raster cache (``.npz``, atomic write) of
  the same raster, and reading it back verified (``RasterPredictor.from_arrays``);
* a profile of the raster build (cumulative seconds of the kernel rows and of the GEMMs).

``--device cuda`` times the same on a GPU (chunks of ``CUDA_CHUNK``). Last line: one JSON object.

Usage: ``python benchmarks/bench_raster_build.py [--quick] [--inducing S] [--device cpu|cuda|auto]``.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from maps.compiled import CUDA_CHUNK, CompiledPredictor, resolve_device  # noqa: E402
from maps.raster import RasterPredictor  # noqa: E402
from maps.svgp_map import SVGPMap  # noqa: E402
from maps.svgp_model import init_hyperparameters, make_model  # noqa: E402


def build_map(S: int, width_m: float, height_m: float, seed: int = 0) -> SVGPMap:
    """A map over ``width_m × height_m`` with S inducing points and a random (non-prior) q(u)."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    n = max(4 * S, 4000)
    xy = rng.uniform([0.0, 0.0], [width_m, height_m], (n, 2))
    z = -40 + 0.01 * xy[:, 0] + 3 * np.sin(xy[:, 0] / 25) * np.cos(xy[:, 1] / 40) + rng.normal(0, 0.1, n)
    xy_t, z_t = torch.tensor(xy), torch.tensor(z)
    model, lik = make_model(xy_t[rng.choice(n, S, replace=False)].clone(), nu=2.5)
    init_hyperparameters(model, lik, xy_t, z_t)
    vd = model.variational_strategy._variational_distribution
    with torch.no_grad():
        vd.variational_mean.copy_(torch.randn(S, dtype=torch.float64))
        chol = 0.3 * torch.eye(S, dtype=torch.float64) + 0.01 * torch.randn(S, S, dtype=torch.float64).tril(-1)
        vd.chol_variational_covar.copy_(chol)
    model.eval()
    lik.eval()
    return SVGPMap(model, lik, {"extent": [0.0, width_m, 0.0, height_m], "input_mode": "di", "steps": 0})


def timed(fn):  # noqa: ANN001, ANN201 - a tiny timing helper
    t0 = time.perf_counter()
    out = fn()
    if torch.cuda.is_available():
        torch.cuda.synchronize()
    return out, time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small run (120 m × 100 m, S = 200)")
    ap.add_argument("--inducing", type=int, default=None, help="inducing points S (default 1000, the paper's)")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ap.add_argument("--device", choices=("cpu", "cuda", "auto"), default="cpu", help="device of the build")
    ap.add_argument("--repeats", type=int, default=None, help="timing rounds (default 2 quick, 1 full)")
    ap.add_argument("--chunk-compare", action="store_true", help="also time blocks of 8192 (always with --quick)")
    ap.add_argument("--no-profile", action="store_true", help="skip the profiled build")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    args.repeats = args.repeats or (2 if args.quick else 1)
    dev = resolve_device(args.device)
    S = args.inducing or (200 if args.quick else 1000)
    w, h = (120.0, 100.0) if args.quick else (1200.0, 1000.0)
    smap = build_map(S, w, h)
    chunk = 512 if dev.type == "cpu" else CUDA_CHUNK  # the raster's own choice
    comp, t_compile = timed(lambda: CompiledPredictor(smap, dtype=np.float64, device=dev, chunk_size=chunk))
    gx, gy = np.meshgrid(np.arange(0.0, w + 0.5), np.arange(0.0, h + 0.5))
    nodes = np.stack([gx, gy], axis=-1)
    n = int(gx.size)
    comp.predict_latent(nodes.reshape(-1, 2)[:4096])  # warm-up (thread pools, allocator)
    # Round-robin (``--repeats`` rounds), best round per method: the machine may be shared.
    t_pred = t_raster = float("inf")
    for _ in range(args.repeats):
        (m_ref, v_ref), t = timed(lambda: comp.predict_latent(nodes))
        t_pred = min(t_pred, t)
        r, t = timed(lambda: RasterPredictor(smap, 1.0, device=str(dev)))
        t_raster = min(t_raster, t)
    same = bool(np.array_equal(r.mean_grid, m_ref) and np.array_equal(r.var_grid, v_ref))
    out: dict = {"bench": "raster_build", "quick": bool(args.quick), "device": str(dev), "threads": args.threads,
                 "S": S, "extent_m": [0.0, w, 0.0, h], "resolution_m": 1.0, "nodes": n,
                 "compile_s": t_compile, "predict_latent_s": t_pred, "raster_build_s": t_raster,
                 "predict_latent_q_per_s": n / t_pred, "raster_over_compiled": t_raster / (t_compile + t_pred),
                 "raster_equals_predict_latent": same}
    print(f"{n} nodes ({w:.0f} m × {h:.0f} m at 1 m), S={S}, {dev}, {args.threads} threads: compile {t_compile:.2f} s, "
          f"predict_latent {t_pred:.2f} s ({n / t_pred:,.0f} q/s), raster build {t_raster:.2f} s "
          f"(x{t_raster / (t_compile + t_pred):.3f} of compile + predict_latent), same grid: {same}")
    if dev.type == "cpu" and (args.quick or args.chunk_compare):
        c8 = CompiledPredictor(smap, dtype=np.float64, chunk_size=8192)
        t8 = min(timed(lambda: c8.predict_latent(nodes))[1] for _ in range(args.repeats))
        out["predict_latent_chunk8192_s"] = t8
        print(f"    predict_latent in blocks of 8192: {t8:.2f} s ({n / t8:,.0f} q/s)")
    with tempfile.TemporaryDirectory() as tmp:
        from auvgp_env.fileio import atomic_write, open_npz

        path = os.path.join(tmp, "raster.npz")
        members = r.to_arrays()
        _, t_w = timed(lambda: atomic_write(path, lambda f: np.savez(f, **members), force=True, what="raster cache"))

        def read() -> RasterPredictor:
            with open_npz(path, what="raster cache") as z:
                return RasterPredictor.from_arrays({k: z[k] for k in z.files})

        _, t_r = timed(read)
        out.update(cache_write_s=t_w, cache_read_s=t_r, cache_bytes=os.path.getsize(path))
        print(f"    env cache: write {t_w:.2f} s, verified read {t_r:.2f} s ({os.path.getsize(path) / 1e6:.1f} MB)")
    if not args.no_profile:
        prof = cProfile.Profile()
        prof.enable()
        RasterPredictor(smap, 1.0, device=str(dev))
        prof.disable()
        stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
        total = max(v[3] for v in stats.values())
        top = sorted(((f"{Path(f).name}:{fn}" if f != "~" else fn, v[2]) for (f, _, fn), v in stats.items()),
                     key=lambda kv: -kv[1])[:6]
        out["profile"] = {"total_s": total, "top_tottime_s": [[k, round(v, 4)] for k, v in top]}
        print(f"    profile of the build: total {total:.2f} s; by own time: " +
              ", ".join(f"{k} {v:.2f} s ({100 * v / total:.0f} %)" for k, v in top))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
