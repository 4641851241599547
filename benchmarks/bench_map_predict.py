"""Map prediction throughput: plain GPyTorch predictive vs CompiledPredictor vs RasterPredictor.

Same model (``make_model`` + ``init_hyperparameters``, S = 1000 inducing points, a few ELBO
steps so that q(u) is not the prior), same 6,400 queries (an 80 × 80 grid over the extent),
posterior mean + latent variance. Each thread count in ``--threads`` (default 1 and 2) runs in
its own child process with torch *and* BLAS (MKL/OpenBLAS) limited to that many threads, so
GPyTorch and the compiled predictor always get the same cores. The reference is GPyTorch's
own predictive in its best normal usage (``model.eval()``, ``no_grad``, ``fast_pred_var``
off, cached Cholesky warm): both one call with all queries and calls of 1,024 queries are
timed and the *faster* is the reference. Methods run round-robin (one call each per round,
``--repeats`` rounds, after a warm-up round); the best round per method gives the queries/s,
and the per-round ratios give the spread.

``--raster-table`` additionally trains a small map for real and prints the raster error
against resolution (max / RMS vs the compiled predictor) for docs/maps-prediction.md.

Last line: one JSON object with the figures and the ratios against GPyTorch per thread count.
"""

from __future__ import annotations

import os

# BLAS threads must be fixed before numpy is imported; a child gets them from its parent.
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gpytorch  # noqa: E402

from maps.compiled import CompiledPredictor  # noqa: E402
from maps.raster import RasterPredictor  # noqa: E402
from maps.svgp_map import SVGPMap  # noqa: E402
from maps.svgp_model import init_hyperparameters, make_model  # noqa: E402


def _seabed(xy: np.ndarray) -> np.ndarray:
    """Synthetic seabed (m, z up): two sand-wave systems over a slope."""
    x, y = xy[..., 0], xy[..., 1]
    return -40 + 0.01 * x + 3 * np.sin(x / 25) * np.cos(y / 40) + 1.5 * np.sin((x + 2 * y) / 11)


def build_map(S: int, side_m: float, n_data: int, steps: int, nu: float, seed: int) -> SVGPMap:
    """A map built with make_model + init_hyperparameters and ``steps`` Adam/ELBO steps."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, side_m, (n_data, 2))
    z = _seabed(xy) + rng.normal(0, 0.1, n_data)
    xy_t, z_t = torch.tensor(xy), torch.tensor(z)
    model, lik = make_model(xy_t[rng.choice(n_data, S, replace=False)].clone(), nu=nu)
    init_hyperparameters(model, lik, xy_t, z_t)
    if steps:
        model.train()
        lik.train()
        opt = torch.optim.Adam(list(model.parameters()) + list(lik.parameters()), lr=0.03)
        elbo = gpytorch.mlls.VariationalELBO(lik, model, num_data=n_data)
        for _ in range(steps):
            idx = torch.randint(0, n_data, (512,))
            opt.zero_grad()
            (-elbo(model(xy_t[idx]), z_t[idx])).backward()
            opt.step()
    model.eval()
    lik.eval()
    return SVGPMap(model, lik, {"extent": [0.0, side_m, 0.0, side_m], "input_mode": "di", "steps": steps})


def gpytorch_predict(m: SVGPMap, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plain GPyTorch predictive: one call, eval mode, no_grad, fast_pred_var off."""
    x = torch.as_tensor(q, dtype=torch.float64)
    with torch.no_grad(), gpytorch.settings.fast_pred_var(False):
        f = m.model(x)
        return f.mean.numpy(), f.variance.numpy()


def raster_table(quick: bool, seed: int) -> list[dict]:
    """Raster vs compiled error for several resolutions on a trained ν = 0.5 map."""
    side = 200.0
    m = build_map(S=100 if quick else 300, side_m=side, n_data=4000 if quick else 20000,
                  steps=60 if quick else 300, nu=0.5, seed=seed)
    comp = m.compiled()
    q = np.random.default_rng(seed + 1).uniform(0, side, (5000 if quick else 20000, 2))
    ref_m, ref_v = comp.predict(q)
    rows = []
    for res in (0.25, 0.5, 1.0, 2.0, 4.0, 8.0):
        t0 = time.perf_counter()
        ras = RasterPredictor(comp, resolution_m=res)
        build = time.perf_counter() - t0
        rm, rv = ras.predict(q)
        dm = rm - ref_m
        dv = rv / ref_v - 1
        rows.append({
            "resolution_m": res,
            "nodes": int(ras.mean_grid.size),
            "build_s": round(build, 3),
            "mean_max_m": float(np.max(np.abs(dm))),
            "mean_rms_m": float(np.sqrt(np.mean(dm * dm))),
            "var_max_rel": float(np.max(np.abs(dv))),
            "var_max_abs_m2": float(np.max(np.abs(rv - ref_v))),
            "var_rms_rel": float(np.sqrt(np.mean(dv * dv))),
        })
    ls = [round(float(v), 2) for v in m.lengthscale]
    print(f"raster table: nu=0.5, S={m.num_inducing}, lengthscale={ls} m, outputscale={m.outputscale:.3g} m², "
          f"noise={m.noise:.3g} m²")
    print("| resolution (m) | nodes | build (s) | mean max (m) | mean RMS (m) | var max (m²) | var max rel | var RMS rel |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['resolution_m']} | {r['nodes']} | {r['build_s']} | {r['mean_max_m']:.2e} | {r['mean_rms_m']:.2e} "
              f"| {r['var_max_abs_m2']:.2e} | {r['var_max_rel']:.2e} | {r['var_rms_rel']:.2e} |")
    return rows


def gpytorch_predict_chunked(m: SVGPMap, q: np.ndarray, chunk: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """GPyTorch's predictive called on blocks of ``chunk`` queries (its eval path builds the
    (S + n)² prior covariance lazily; smaller blocks are often faster than one big call)."""
    out = [gpytorch_predict(m, q[s : s + chunk]) for s in range(0, q.shape[0], chunk)]
    return np.concatenate([o[0] for o in out]), np.concatenate([o[1] for o in out])


def run_one(a: argparse.Namespace) -> dict:
    """All timings at one thread count (torch and BLAS both at ``a.threads``)."""
    torch.set_num_threads(a.threads)
    m = build_map(a.inducing, a.side, n_data=max(5000, 5 * a.inducing), steps=a.steps, nu=a.nu, seed=a.seed)
    g = np.linspace(0, a.side, a.grid)
    gx, gy = np.meshgrid(g, g)
    q = np.stack([gx.ravel(), gy.ravel()], axis=1)
    n = q.shape[0]
    print(f"S={m.num_inducing} queries={n} nu={a.nu} steps={a.steps} threads={a.threads} "
          f"(torch {torch.get_num_threads()}, BLAS env {os.environ.get('OMP_NUM_THREADS')}) "
          f"lengthscale={[round(float(v), 2) for v in m.lengthscale]} m")

    ref_m, ref_v = gpytorch_predict(m, q)
    figures: dict[str, float] = {}
    errors: dict[str, float] = {}
    comps: dict[str, CompiledPredictor] = {}
    variants = [
        ("compiled_f64", np.float64, "torch", a.chunk, False),
        ("compiled_f64_numpy", np.float64, "numpy", a.chunk, False),
        ("compiled_f64_dense", np.float64, "torch", 1024, True),  # the previous method: 2·n·S² flops
        ("compiled_f32", np.float32, "torch", a.chunk, False),
        ("compiled_f32_numpy", np.float32, "numpy", a.chunk, False),
    ]
    for ch in a.chunk_sweep:
        variants.append((f"compiled_f64_chunk{ch}", np.float64, "torch", ch, False))
    for name, dt, backend, chunk, dense in variants:
        t0 = time.perf_counter()
        c = CompiledPredictor(m, dtype=dt, backend=backend, chunk_size=chunk)
        if dense:
            c._use_dense_form()
        figures[f"{name}_build_s"] = time.perf_counter() - t0
        mm, vv = c.predict(q)
        errors[f"{name}_mean_max_m"] = float(np.max(np.abs(mm - ref_m)))
        errors[f"{name}_var_max_rel"] = float(np.max(np.abs(vv / ref_v - 1)))
        comps[name] = c
    c64 = comps["compiled_f64"]
    print(f"variance form: {c64.variance_form} (LDL self-check gap {c64.ldl_check_rel:.1e}); "
          f"float32 measured at build: {comps['compiled_f32'].float32_error}")
    gm, gv = gpytorch_predict_chunked(m, q)
    errors["gpytorch_chunked_var_max_rel"] = float(np.max(np.abs(gv / ref_v - 1)))
    t0 = time.perf_counter()
    ras = RasterPredictor(c64, resolution_m=a.resolution)
    figures["raster_build_s"] = time.perf_counter() - t0
    rm, rv = ras.predict(q)
    errors["raster_mean_max_m"] = float(np.max(np.abs(rm - ref_m)))
    errors["raster_mean_rms_m"] = float(np.sqrt(np.mean((rm - ref_m) ** 2)))
    errors["raster_var_max_rel"] = float(np.max(np.abs(rv / ref_v - 1)))
    # The raster is O(1) per query: time it on 100× more queries for a stable figure.
    qr = np.tile(q, (100, 1)) + np.random.default_rng(a.seed).uniform(-0.5, 0.5, (100 * n, 2))
    qr = np.clip(qr, 0, a.side)

    # Round-robin (one run of each method per round) so that load from other processes on a
    # shared machine hits all methods alike; best round per method, ratios also per round.
    runs = {"gpytorch": (lambda: gpytorch_predict(m, q), n),
            "gpytorch_chunked": (lambda: gpytorch_predict_chunked(m, q), n)}
    for name, c in comps.items():
        runs[name] = (lambda c=c: c.predict(q), n)
    runs["compiled_f64_mean_only"] = (lambda: c64.predict_mean(q), n)
    runs["raster"] = (lambda: ras.predict(qr), qr.shape[0])
    times: dict[str, list[float]] = {k: [] for k in runs}
    for fn, _ in runs.values():
        fn()  # warm-up (GPyTorch caches its Cholesky here)
    for _ in range(a.repeats):
        for k, (fn, _) in runs.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    best = {k: min(v) for k, v in times.items()}
    for k, (_, count) in runs.items():
        figures[f"{k}_qps"] = count / best[k]
    ref_name = "gpytorch" if best["gpytorch"] <= best["gpytorch_chunked"] else "gpytorch_chunked"
    ref_t = np.minimum(np.array(times["gpytorch"]), np.array(times["gpytorch_chunked"]))
    ref_qps = figures[f"{ref_name}_qps"]
    ratios = {f"{k}_vs_gpytorch": figures[f"{k}_qps"] / ref_qps for k in runs if not k.startswith("gpytorch")}
    spread = {}
    for k in runs:
        if k.startswith("gpytorch"):
            continue
        per_round = ref_t / np.array(times[k]) * (runs[k][1] / n)
        spread[f"{k}_vs_gpytorch_rounds"] = [round(float(np.min(per_round)), 2), round(float(np.median(per_round)), 2),
                                             round(float(np.max(per_round)), 2)]
    # Share of the compiled float64 time spent on the kernel rows (+ the O(S) mean).
    figures["kernel_share_f64"] = best["compiled_f64_mean_only"] / best["compiled_f64"]
    # The exact-variance floor, measured: any exact dense method needs >= n·S² flops for the
    # quadratic forms k M kᵀ (a triangular factor of the S × S middle term, half a dense GEMM).
    # At this CPU's own dense float64 GEMM rate (same threads), and with the kernel rows for
    # free, that bounds the exact speed-up over GPyTorch from above.
    S_ = m.num_inducing
    A = torch.randn(n, S_, dtype=torch.float64)
    B = torch.randn(S_, S_, dtype=torch.float64)
    gemm_t = []
    for _ in range(a.repeats + 1):
        t0 = time.perf_counter()
        A @ B
        gemm_t.append(time.perf_counter() - t0)
    gemm_gflops = 2.0 * n * S_ * S_ / min(gemm_t[1:]) / 1e9
    figures["gemm_f64_gflops"] = gemm_gflops
    staircase_flops = 2.0 * sum(n * tb.shape[0] * tb.shape[1] for _, tb, _ in c64._parts["blocks"]) \
        if c64.variance_form == "ldl" else 4.0 * n * S_ * S_
    figures["compiled_f64_products_gflops"] = staircase_flops / max(best["compiled_f64"] - best["compiled_f64_mean_only"], 1e-12) / 1e9
    floor_s = n * S_ * S_ / (gemm_gflops * 1e9)
    ratios["exact_f64_ceiling_vs_gpytorch"] = (n / ref_qps) / floor_s
    for k, v in figures.items():
        print(f"{k:34s} {v:14.1f}" if k.endswith("qps") else f"{k:34s} {v:14.3f}")
    print(f"reference: {ref_name} ({ref_qps:.1f} q/s)")
    for k, v in ratios.items():
        if k + "_rounds" in spread:
            print(f"{k:34s} {v:14.2f}x   rounds min/median/max {spread[k + '_rounds']}")
        else:
            print(f"{k:34s} {v:14.2f}x   (n·S² flops at the dense GEMM rate, kernel rows free)")
    for k, v in errors.items():
        print(f"{k:34s} {v:14.3e}")
    goals = {"compiled_f64_ge_10x": ratios["compiled_f64_vs_gpytorch"] >= 10,
             "compiled_f32_ge_10x": ratios["compiled_f32_vs_gpytorch"] >= 10,
             "compiled_f64_within_1e-5": errors["compiled_f64_mean_max_m"] < 1e-5 and errors["compiled_f64_var_max_rel"] < 1e-5,
             "compiled_f32_within_1e-5": errors["compiled_f32_mean_max_m"] < 1e-5 and errors["compiled_f32_var_max_rel"] < 1e-5,
             "raster_ge_1000x": ratios["raster_vs_gpytorch"] >= 1000}
    print("goals:", goals)
    return {"threads": a.threads, "reference_method": ref_name, "variance_form": c64.variance_form,
            **{k: round(v, 4) for k, v in figures.items()}, **{k: round(v, 2) for k, v in ratios.items()},
            **spread, **errors, "goals": goals}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small run (S = 200, 1,600 queries, 3 rounds)")
    p.add_argument("--inducing", type=int, default=1000, help="number of inducing points S")
    p.add_argument("--grid", type=int, default=80, help="queries = grid × grid points over the extent")
    p.add_argument("--side", type=float, default=400.0, help="side of the square map extent (m)")
    p.add_argument("--steps", type=int, default=10, help="ELBO training steps before timing")
    p.add_argument("--nu", type=float, default=0.5, help="Matérn smoothness (paper: 0.5)")
    p.add_argument("--resolution", type=float, default=2.0, help="raster resolution (m)")
    p.add_argument("--repeats", type=int, default=5, help="timed rounds (the best round per method is reported)")
    p.add_argument("--threads", type=str, default="1,2",
                   help="comma-separated thread counts; each runs in a child process with torch and BLAS at that count")
    p.add_argument("--chunk", type=int, default=512, help="queries per block of the compiled predictor")
    p.add_argument("--chunk-sweep", type=str, default="",
                   help="extra comma-separated chunk sizes to time (float64, torch backend)")
    p.add_argument("--raster-table", action="store_true", help="also print raster error vs resolution")
    p.add_argument("--seed", type=int, default=0, help="seed for data, inducing points and queries")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    argv = list(sys.argv[1:] if argv is None else argv)
    a = p.parse_args(argv)
    if a.quick:
        a.inducing, a.grid, a.steps, a.repeats = 200, 40, 5, 3
    a.chunk_sweep = [int(v) for v in a.chunk_sweep.split(",") if v.strip()]
    if a.child:
        a.threads = int(a.threads)
        print(json.dumps(run_one(a)))
        return 0
    counts = [int(v) for v in a.threads.split(",") if v.strip()]
    rest = [v for i, v in enumerate(argv) if v != "--threads" and (i == 0 or argv[i - 1] != "--threads")
            and not v.startswith("--threads=") and v != "--raster-table"]
    results = {}
    for t in counts:
        env = dict(os.environ, OPENBLAS_NUM_THREADS=str(t), OMP_NUM_THREADS=str(t), MKL_NUM_THREADS=str(t))
        proc = subprocess.run([sys.executable, __file__, *rest, "--threads", str(t), "--child"], env=env,
                              capture_output=True, text=True)
        sys.stdout.write(proc.stdout.rsplit("\n", 2)[0] + "\n")
        if proc.returncode != 0:
            sys.stderr.write(proc.stderr)
            return proc.returncode
        results[str(t)] = json.loads(proc.stdout.strip().splitlines()[-1])
    table = raster_table(a.quick, a.seed) if a.raster_table else None
    first = results[str(counts[0])]
    out = {"benchmark": "map_predict",
           "reference": "gpytorch VariationalStrategy predictive (eval, no_grad, cache warm; faster of 1 call / 1024-query calls)",
           "S": a.inducing, "queries": a.grid * a.grid, "nu": a.nu, "raster_resolution_m": a.resolution,
           "compiled_f64_vs_gpytorch": {t: r["compiled_f64_vs_gpytorch"] for t, r in results.items()},
           "compiled_f32_vs_gpytorch": {t: r["compiled_f32_vs_gpytorch"] for t, r in results.items()},
           "exact_f64_ceiling_vs_gpytorch": {t: r["exact_f64_ceiling_vs_gpytorch"] for t, r in results.items()},
           "goals": {t: r["goals"] for t, r in results.items()},
           "by_threads": results}
    if table is not None:
        out["raster_table"] = table
    del first
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
