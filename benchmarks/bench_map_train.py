"""Benchmark SVGP map training: the project loop vs the plain GPyTorch loop, Adam vs NGD, inducing inits, dtypes.

Data: a synthetic survey over the project's default procedural seabed (``make_terrain("default")``,
a 1 km square, depths -80…-15 m): N random xy, z = terrain height + N(0, 0.1²) m, and 5000
held-out points whose error is measured against the noise-free terrain (test RMSE, m).

Figures (all in one run, same data, same seed, one torch thread each):

1. ``train_map`` (Adam, paper settings) vs a plain GPyTorch Adam loop (same model, init and
   minibatch indices) for K steps: identical parameters? wall-time ratio (bookkeeping overhead).
2. Adam (paper: lr 0.1, ExpMA stopping) vs NGD (natural gradients for q(u), Adam for the rest):
   Adam runs to its stopping criterion (or ``--adam-steps``); NGD runs until its exact full-data
   ELBO reaches Adam's final one (goal: NGD ≤ ¼ of Adam's steps). Three setups: both from the
   data-scaled start; NGD from the collapsed-bound start (``hyper_init="collapsed"``) against
   the paper's Adam; both from the collapsed start. Steps, wall time (fit included), ratios.
3. Inducing inits (random, k-means, greedy variance) with Adam for a fixed budget: final smoothed
   ELBO, test RMSE, wall (including the init itself).
4. float32 vs float64: Adam to convergence in both; steps, time per step, ELBO, test RMSE.
5. The paper's size (S=1000, m=4000) to convergence: Adam vs NGD (data-scaled and collapsed starts)
   to Adam's final full-data ELBO; s/step per dtype.

The last line is one JSON object with the figures and ratios.

``--survey-scale`` runs only the survey-scale case instead: the paper's 2.65 M beams (an
MC-UI survey: every beam with its 2 × 2 input covariance), S = 1000, m = 4000, for a few steps
(``--survey-steps``, default 5) on ``--device``: seconds per step, setup time and peak memory
(the process's peak RSS; on CUDA also torch's peak GPU allocation). Not run to convergence: the
figures are per-step costs only (the output says so).

Usage: ``python benchmarks/bench_map_train.py [--quick] [--survey-scale [--device cpu|cuda|auto]]``.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gpytorch  # noqa: E402

from auvgp_env.sim.terrain_gen import make_terrain  # noqa: E402
from maps.compiled import resolve_device  # noqa: E402
from maps.inducing import init_inducing  # noqa: E402
from maps.svgp_model import init_hyperparameters, make_model  # noqa: E402
from maps.train import TrainConfig, train_map  # noqa: E402
from maps.train_data import input_scaling  # noqa: E402
from maps.train_result import to_metres  # noqa: E402


def make_data(n: int, area: float, seed: int = 0):
    """N noisy soundings and 5000 noise-free test points on an ``area`` × ``area`` m square of the seabed."""
    terrain = make_terrain("default", seed=0)
    x0, _, y0, _ = terrain.extent
    x0, y0 = x0 + 100.0, y0 + 100.0
    x1, y1 = x0 + area, y0 + area
    rng = np.random.default_rng(seed)
    xy = rng.uniform([x0 + 10, y0 + 10], [x1 - 10, y1 - 10], (n, 2))
    z = terrain.height(xy[:, 0], xy[:, 1]) + 0.1 * rng.standard_normal(n)
    xt = rng.uniform([x0 + 20, y0 + 20], [x1 - 20, y1 - 20], (5000, 2))
    zt = terrain.height(xt[:, 0], xt[:, 1])
    return xy, z, xt, zt


def rmse(smap, xt, zt) -> float:
    mu, _ = smap.predict(xt)
    return float(np.sqrt(np.mean((mu - zt) ** 2)))


def plain_gpytorch_loop(xy, z, cfg: TrainConfig, steps: int):
    """The GPyTorch tutorial SVGP loop, reproducing train_map's init and minibatch stream."""
    dtype = torch.float64 if cfg.dtype == "float64" else torch.float32
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        rng = np.random.default_rng(cfg.seed)
        # the paper code's input standardisation (one scale for both axes, as train_map)
        mu = xy.mean(0)
        sc = float(np.sqrt(np.mean(xy.var(0))))
        xs = (xy - mu) / sc
        Z0 = init_inducing(xs, cfg.num_inducing, cfg.inducing_init, seed=rng, nu=cfg.nu)
        model, lik = make_model(torch.as_tensor(Z0), nu=cfg.nu, ard=cfg.ard, dtype=dtype)
        X = torch.as_tensor(xs, dtype=dtype)
        Y = torch.as_tensor(z, dtype=dtype)
        init_hyperparameters(model, lik, X, Y)
        gen = torch.Generator().manual_seed(cfg.seed)
        model.train()
        lik.train()
        mll = gpytorch.mlls.VariationalELBO(lik, model, num_data=X.shape[0])
        opt = torch.optim.Adam(list(model.parameters()) + list(lik.parameters()), lr=cfg.lr)
        n, m = X.shape[0], cfg.batch_size
        perm, pos = torch.randperm(n, generator=gen), 0
        t0 = time.perf_counter()
        for _ in range(steps):
            if pos + m > n:
                perm, pos = torch.randperm(n, generator=gen), 0
            idx = perm[pos : pos + m]
            pos += m
            opt.zero_grad(set_to_none=True)
            loss = -mll(model(X[idx]), Y[idx])
            loss.backward()
            opt.step()
        wall = time.perf_counter() - t0
    return model, lik, wall


def ngd_to_target(xy, z, xt, zt, cfg: TrainConfig, target: float, ref_md: dict, start: str, label: str) -> dict:
    """Train NGD (``cfg``) until its full-data ELBO reaches ``target`` (Adam's final, run ``ref_md``).

    Capped at Adam's own step count: past it the goal is lost anyway. Prints one line and
    returns steps, wall time, ratios against Adam and the test RMSE.
    """
    mapn = train_map(xy, z, config=TrainConfig(**{**cfg.__dict__, "full_elbo_target": target,
                                                  "max_steps": ref_md["steps"]}), progress=False)
    mn = mapn.metadata
    r_n = rmse(mapn, xt, zt)
    reached = mn["stopped_by"] == "target"
    ns = mn["steps"] if reached else None
    ratio = ns / ref_md["steps"] if reached else None
    wall_ratio = mn["wall_s"] / ref_md["wall_s"] if reached else None
    print(f"    NGD ({label}; {start} start) to {target:.4f}: "
          + (f"{ns} steps ({ratio:.2f}x Adam's {ref_md['steps']}), {mn['wall_s']:.1f} s ({wall_ratio:.2f}x)"
             if reached else f"not reached in {mn['steps']} steps") + f", test RMSE {r_n:.3f} m")
    return {"ngd_start": start, "target_full_elbo": target, "adam_steps": ref_md["steps"], "ngd_steps": ns,
            "ngd_wall_s": mn["wall_s"] if reached else None, "adam_wall_s": ref_md["wall_s"], "ngd_rmse_m": r_n,
            "steps_ratio_ngd_over_adam": ratio, "wall_ratio_ngd_over_adam": wall_ratio,
            "goal_quarter_steps_met": bool(reached and ns <= ref_md["steps"] / 4)}


def survey_scale(n: int, S: int, m: int, steps: int, device: str, dtype: str, converge: bool = False) -> dict:
    """The survey-scale case: ``n`` MC-UI beams, S inducing points, a few fixed steps (not to convergence),
    or with ``converge`` natural gradients until the ExpMA stopping rule fires (at most ``steps``)."""
    dev = resolve_device(device)
    t0 = time.perf_counter()
    terrain = make_terrain("default", seed=0)  # its whole 1 km square: ~2.65 beams per m² at 2.65 M
    x0, x1, y0, y1 = terrain.extent
    rng = np.random.default_rng(7)
    xy = rng.uniform([x0, y0], [x1, y1], (n, 2))
    z = terrain.height(xy[:, 0], xy[:, 1]) + 0.1 * rng.standard_normal(n)
    # DR-like input uncertainty: 0.5-3 m standard deviation, random orientation (the MC-UI inputs).
    sd = rng.uniform(0.5, 3.0, (n, 2))
    th = rng.uniform(0, np.pi, n)
    c, s_ = np.cos(th), np.sin(th)
    R = np.stack([np.stack([c, -s_], -1), np.stack([s_, c], -1)], -2)
    cov = R @ (sd[:, :, None] ** 2 * np.eye(2)) @ R.transpose(0, 2, 1)
    data_s = time.perf_counter() - t0
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)
    cfg = TrainConfig(mode="ui", num_inducing=S, batch_size=m, max_steps=steps, use_stopping=converge, trace_every=1,
                      seed=0, dtype=dtype, device=str(dev), optimizer="ngd" if converge else "adam")
    t1 = time.perf_counter()
    smap = train_map(xy, z, cov, config=cfg, progress=False)
    total = time.perf_counter() - t1
    w = smap.metadata["elbo_trace"]["wall_s"]
    per = (w[-1] - w[0]) / max(len(w) - 1, 1)
    ran, stopped = int(smap.metadata["steps"]), str(smap.metadata["stopped_by"])
    note = (f"NGD until the ExpMA stopping rule: {ran} steps, stopped by {stopped}" if converge
            else f"{steps} fixed steps, not run to convergence: per-step cost only")
    out = {"N": n, "S": S, "m": m, "mode": "ui (MC-UI)", "device": str(dev), "dtype": dtype, "steps": ran,
           "optimizer": "ngd" if converge else "adam", "converged": bool(converge and stopped == "criterion"),
           "stopped_by": stopped, "time_to_convergence_s": float(w[-1]) if converge and stopped == "criterion" else None,
           "final_elbo": float(smap.metadata["final_elbo"]), "note": note,
           "data_s": data_s, "train_call_s": total, "setup_s": total - w[-1], "s_per_step": per,
           "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}
    if dev.type == "cuda":
        out["peak_gpu_bytes"] = int(torch.cuda.max_memory_allocated(dev))
        out["gpu"] = torch.cuda.get_device_name(dev)
    print(f"[survey scale] N={n} MC-UI beams, S={S}, m={m}, {dtype} on {dev}: {per:.2f} s/step over {ran} steps "
          f"({note}), setup {total - w[-1]:.1f} s, peak RSS {out['peak_rss_bytes'] / 2**30:.2f} GiB" +
          (f", peak GPU {out['peak_gpu_bytes'] / 2**30:.2f} GiB ({out['gpu']})" if dev.type == "cuda" else ""))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small run (S=64, N=6000)")
    ap.add_argument("--area", type=float, default=None, help="side of the square survey area (m)")
    ap.add_argument("--n", type=int, default=None, help="training points")
    ap.add_argument("--inducing", type=int, default=None, help="inducing points S")
    ap.add_argument("--batch", type=int, default=None, help="minibatch size m")
    ap.add_argument("--adam-steps", type=int, default=None, help="cap on Adam steps (stopping criterion may end it earlier)")
    ap.add_argument("--init-steps", type=int, default=None, help="fixed Adam budget for the inducing-init comparison")
    ap.add_argument("--overhead-steps", type=int, default=None, help="steps for the train_map vs plain-loop check")
    ap.add_argument("--ngd-lr", type=float, default=1.0, help="NGD step size at step 0 (sections 2 and 5)")
    ap.add_argument("--ngd-decay-steps", type=float, default=100.0,
                    help="NGD step decays as lr / (1 + t / this) (sections 2 and 5)")
    ap.add_argument("--dtype", choices=("float32", "float64"), default=None, help="dtype of sections 1-3")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    ap.add_argument("--paper", action=argparse.BooleanOptionalAction, default=None,
                    help="section 5: Adam vs NGD to convergence at the paper's S=1000, m=4000 (~8 min; "
                         "default on, off with --quick)")
    ap.add_argument("--survey-scale", action="store_true",
                    help="only the survey-scale case: 2.65 M MC-UI beams, S=1000, m=4000, a few steps (not to convergence)")
    ap.add_argument("--survey-steps", type=int, default=5,
                    help="steps of the survey-scale case (with --survey-converge: the most steps)")
    ap.add_argument("--survey-converge", action="store_true",
                    help="run the survey-scale case with natural gradients until the stopping rule fires")
    ap.add_argument("--survey-n", type=int, default=2_650_000, help="beams of the survey-scale case")
    ap.add_argument("--device", choices=("cpu", "cuda", "auto"), default="cpu", help="device of the survey-scale case")
    args = ap.parse_args()
    if args.survey_scale:
        torch.set_num_threads(args.threads)
        res = survey_scale(args.survey_n, args.inducing or 1000, args.batch or 4000, args.survey_steps, args.device,
                           args.dtype or "float64", converge=args.survey_converge)
        print(json.dumps({"bench": "map_train", "quick": bool(args.quick), "survey_scale": res}))
        return 0
    if args.paper is None:
        args.paper = not args.quick
    torch.set_num_threads(args.threads)
    if args.quick:
        d = dict(area=200.0, n=6000, inducing=64, batch=1000, adam_steps=3000, init_steps=300, overhead_steps=100)
    else:
        # Runs to convergence at S=256 (~0.06 s/step); the paper's S=1000 costs ~2-8 s per step on
        # the shared 2-core CPU, so section 5 measures it on a fixed step budget only.
        d = dict(area=400.0, n=20000, inducing=256, batch=2000, adam_steps=2000, init_steps=300, overhead_steps=50)
    n = args.n or d["n"]
    S = args.inducing or d["inducing"]
    m = args.batch or d["batch"]
    adam_steps = args.adam_steps or d["adam_steps"]
    init_steps = args.init_steps or d["init_steps"]
    ov_steps = args.overhead_steps or d["overhead_steps"]
    base = TrainConfig(num_inducing=S, batch_size=m, trace_every=1, seed=0)
    dtype = args.dtype or base.dtype
    area = args.area or d["area"]
    xy, z, xt, zt = make_data(n, area)
    print(f"data: {area:.0f} m square, N={n} train, 5000 test, S={S}, m={m}, dtype={dtype}, threads={args.threads}")
    out: dict = {"bench": "map_train", "quick": bool(args.quick), "area_m": area, "N": n, "S": S, "m": m, "dtype": dtype}

    # 1. train_map vs the plain GPyTorch loop -------------------------------------------------
    cfg = TrainConfig(**{**base.__dict__, "max_steps": ov_steps, "use_stopping": False, "dtype": dtype})
    ref_model, ref_lik, ref_wall = plain_gpytorch_loop(xy, z, cfg, ov_steps)
    ours = train_map(xy, z, config=cfg, progress=False)
    # train_map returns the map converted to metres: compare with the reference converted alike
    mu, sc = input_scaling(xy)
    ref_m = to_metres(ref_model.double(), mu, sc, False, torch.float64, torch.device("cpu"))
    pairs = list(zip(ref_m.state_dict().values(), ours.model.state_dict().values()))
    same = all(torch.equal(a, b) for a, b in pairs)
    maxrel = max(float((a.double() - b.double()).abs().max() / b.double().abs().max().clamp_min(1e-300))
                 for a, b in pairs if a.numel())
    loop_wall = ours.metadata["elbo_trace"]["wall_s"][-1]
    print(f"[1] {ov_steps} steps: plain GPyTorch loop {ref_wall:.2f} s, train_map loop {loop_wall:.2f} s "
          f"(ratio {loop_wall / ref_wall:.3f}), identical parameters: {same} (max rel. diff {maxrel:.1e})")
    out["overhead"] = {"steps": ov_steps, "plain_wall_s": ref_wall, "train_map_wall_s": loop_wall,
                       "ratio": loop_wall / ref_wall, "identical_parameters": bool(same), "max_rel_param_diff": maxrel}

    # 2. Adam vs NGD ----------------------------------------------------------------------------
    # "The same ELBO" is the exact full-data ELBO per datum of the parameters (train_map's
    # monitor), not the criterion's moving average of minibatch ELBOs: that average lags a fast
    # optimiser by tens of steps and carries the minibatch noise. Adam's final ELBO is its
    # returned map's; each NGD run stops at the first monitored step that reaches it. Three
    # setups separate what NGD itself gives from what the hyperparameter start gives.
    every = 5
    cfg_a = TrainConfig(**{**base.__dict__, "max_steps": adam_steps, "dtype": dtype, "full_elbo_every": 50})
    adam = train_map(xy, z, config=cfg_a, progress=False)
    ma = adam.metadata
    target = ma["final_full_elbo"]
    a_wall = ma["wall_s"]
    cfg_ac = TrainConfig(**{**cfg_a.__dict__, "hyper_init": "collapsed"})
    adam_c = train_map(xy, z, config=cfg_ac, progress=False)
    mac = adam_c.metadata
    r_a, r_ac = rmse(adam, xt, zt), rmse(adam_c, xt, zt)
    print(f"[2] Adam (paper: data-scaled start, lr 0.1, ExpMA stop): {ma['steps']} steps ({ma['stopped_by']}), "
          f"{a_wall:.1f} s, full-data ELBO {target:.4f}/datum, test RMSE {r_a:.3f} m")
    print(f"    Adam, collapsed-bound start: {mac['steps']} steps ({mac['stopped_by']}), {mac['wall_s']:.1f} s "
          f"(fit {mac['hyper_init']['wall_s']:.1f} s), full-data ELBO {mac['final_full_elbo']:.4f}, test RMSE {r_ac:.3f} m")
    ngd_kw = {"optimizer": "ngd", "ngd_lr": args.ngd_lr, "ngd_decay_steps": args.ngd_decay_steps, "use_stopping": False,
              "dtype": dtype, "full_elbo_every": every}
    setups = {
        "scaled_start_both": ("data-scaled", target, ma, {}),
        "ngd_collapsed_vs_paper_adam": ("collapsed", target, ma, {"hyper_init": "collapsed"}),
        "collapsed_start_both": ("collapsed", mac["final_full_elbo"], mac, {"hyper_init": "collapsed"}),
    }
    out["adam_vs_ngd"] = {"elbo": "exact full-data ELBO per datum (train_map full_elbo_every)", "ngd_lr": args.ngd_lr,
                          "ngd_decay_steps": args.ngd_decay_steps, "monitor_every": every,
                          "paper_adam": {"steps": ma["steps"], "stopped_by": ma["stopped_by"], "wall_s": a_wall,
                                         "full_elbo": target, "smoothed_elbo": ma["final_elbo"], "rmse_m": r_a},
                          "collapsed_adam": {"steps": mac["steps"], "stopped_by": mac["stopped_by"], "wall_s": mac["wall_s"],
                                             "full_elbo": mac["final_full_elbo"], "rmse_m": r_ac,
                                             "fit_s": mac["hyper_init"]["wall_s"]}}
    label = f"lr {args.ngd_lr:g} decaying, tau {args.ngd_decay_steps:g}"
    for key, (start, tgt, ref_md, kw) in setups.items():
        cfg_n = TrainConfig(**{**base.__dict__, **ngd_kw, **kw})
        out["adam_vs_ngd"][key] = ngd_to_target(xy, z, xt, zt, cfg_n, tgt, ref_md, start, label)

    # 3. inducing inits ---------------------------------------------------------------------------
    out["inducing_init"] = {}
    for init in ("random", "kmeans", "greedy"):
        cfg_i = TrainConfig(**{**base.__dict__, "max_steps": init_steps, "use_stopping": False,
                               "inducing_init": init, "dtype": dtype})
        t0 = time.perf_counter()
        mi = train_map(xy, z, config=cfg_i, progress=False)
        wall = time.perf_counter() - t0
        init_s = wall - mi.metadata["elbo_trace"]["wall_s"][-1]
        r = rmse(mi, xt, zt)
        e = mi.metadata["final_elbo"]
        print(f"[3] init {init:7s}: {init_steps} Adam steps, smoothed ELBO {e:.4f}, test RMSE {r:.3f} m, "
              f"wall {wall:.1f} s (setup+init {init_s:.2f} s)")
        out["inducing_init"][init] = {"steps": init_steps, "elbo": e, "rmse_m": r, "wall_s": wall, "setup_init_s": init_s}

    # 4. float32 vs float64, both to convergence ------------------------------------------------------
    other = "float64" if dtype == "float32" else "float32"
    mo = train_map(xy, z, config=TrainConfig(**{**cfg_a.__dict__, "dtype": other}), progress=False)
    res = {}
    for dt, mm in ((dtype, adam), (other, mo)):
        w = mm.metadata["elbo_trace"]["wall_s"]
        res[dt] = {"steps": mm.metadata["steps"], "per_step_s": (w[-1] - w[0]) / max(len(w) - 1, 1),
                   "elbo": mm.metadata["final_elbo"], "rmse_m": rmse(mm, xt, zt)}
    speed = res["float64"]["per_step_s"] / res["float32"]["per_step_s"]
    print(f"[4] Adam to convergence: float64 {res['float64']['steps']} steps, {res['float64']['per_step_s'] * 1e3:.1f} ms/step, "
          f"ELBO {res['float64']['elbo']:.4f}, RMSE {res['float64']['rmse_m']:.3f} m; float32 {res['float32']['steps']} steps, "
          f"{res['float32']['per_step_s'] * 1e3:.1f} ms/step, ELBO {res['float32']['elbo']:.4f}, RMSE {res['float32']['rmse_m']:.3f} m "
          f"(x{speed:.2f})")
    out["dtype"] = {**res, "speedup_float32": speed,
                    "elbo_abs_diff": abs(res["float64"]["elbo"] - res["float32"]["elbo"])}

    # 5. the paper's size, to convergence -------------------------------------------------------
    # S = 1000, m = 4000 (the paper's) on its own larger survey (an 800 m square, 60 000
    # soundings: 60 per inducing point). Adam runs to its criterion; NGD from the same
    # data-scaled start (and from the collapsed start) until it reaches Adam's final full-data
    # ELBO. About 8 min on one core of the benchmark CPU.
    if args.paper:
        pxy, pz, pxt, pzt = make_data(60000, 800.0, seed=3)
        pb = TrainConfig(num_inducing=1000, batch_size=4000, trace_every=1, seed=3, dtype=dtype, max_steps=3000)
        pa = train_map(pxy, pz, config=TrainConfig(**{**pb.__dict__, "full_elbo_every": 200}), progress=False)
        pam = pa.metadata
        ptgt = pam["final_full_elbo"]
        ra = rmse(pa, pxt, pzt)
        print(f"[5] S=1000, m=4000, 800 m square, N=60000: Adam (paper) {pam['steps']} steps ({pam['stopped_by']}), "
              f"{pam['wall_s']:.0f} s, full-data ELBO {ptgt:.4f}, test RMSE {ra:.3f} m")
        out["paper_size"] = {"S": 1000, "m": 4000, "N": 60000, "area_m": 800.0, "adam_steps": pam["steps"],
                             "adam_stopped_by": pam["stopped_by"], "adam_wall_s": pam["wall_s"], "adam_full_elbo": ptgt,
                             "adam_rmse_m": ra}
        for start in ("scaled", "collapsed"):
            cfg_p = TrainConfig(**{**pb.__dict__, **ngd_kw, "full_elbo_every": 10, "hyper_init": start})
            out["paper_size"][f"ngd_{start}_start"] = ngd_to_target(pxy, pz, pxt, pzt, cfg_p, ptgt, pam, start, label)
        # Per-step cost at this size, float64 vs float32.
        per = {}
        for dt in ("float64", "float32"):
            md = train_map(pxy, pz, config=TrainConfig(**{**pb.__dict__, "max_steps": 4, "dtype": dt,
                                                          "use_stopping": False}), progress=False).metadata
            w = md["elbo_trace"]["wall_s"]
            per[dt] = (w[-1] - w[0]) / 3
        out["paper_size"]["s_per_step"] = per
        out["paper_size"]["speedup_float32"] = per["float64"] / per["float32"]
        print(f"    s/step float64 {per['float64']:.2f}, float32 {per['float32']:.2f}")
    print(json.dumps(out, default=lambda v: None if isinstance(v, float) and not math.isfinite(v) else v))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
