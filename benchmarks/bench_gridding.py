"""Benchmark the SVGP map against verde's gridders on the same soundings and the same held-out split.

Methods (each fitted on the same training soundings, scored on the same held-out ones):

* SVGP: ``maps.train.train_map`` in DI mode (inputs standardised as train_map does, one σ for
  both axes), NGD (lr 1, decaying, τ 100) from the collapsed-bound start, k-means inducing start
  (``--inducing-init``), a modest S so it runs on a CPU; the paper's Matérn ν = 0.5 unless ``--nu``. Its predictive mean and variance. With
  ``--calibrate K`` the map calibrates its own variance (``TrainConfig.calibration_holdout``):
  every K-th run of consecutive training soundings is held out (runs as long as the split's gaps,
  ``--calibration-runs``), scored against the sensor's noise (the sonar's range noise; 0.5 % of
  depth for the ship), and the map is retrained on all training soundings with that calibration.
  The test split is never seen by it.
* verde ``KNeighbors`` (k = 10, mean), ``Linear`` (Delaunay) and ``Spline`` (biharmonic
  Green's functions, small damping), each on block medians (``verde.BlockReduce(np.median,
  spacing)``): the usual verde recipe.

Datasets:

1. Simulated AUV multibeam over two terrain families (``make_terrain("sand_waves")``,
   ``make_terrain("trench_ridges")``; ``simulate_survey``, ground-truth georeferencing, 20 m
   altitude): the mission cut into segments of 60 pings, every 5th segment held out whole
   (``--auv-split segments``, default), or the mission's own split: trained on the outer
   loops, tested on the whole centre lawnmower (``--auv-split centre``, a hole to fill).
2. Simulated sparse ship-track soundings over a 200 km square of deep, large-scale seabed (a
   shelf at ~200 m, a continental slope, an abyssal plain at ~4000 m, seamounts and abyssal
   hills; noise σ = 0.5 % of depth, as single-beam echo sounders): a few dozen straight tracks,
   every 4th track held out whole.

Scores: test RMSE against the noise-free seabed at the held-out soundings (m), also split into
test points with a training sounding within one block spacing ("near") and the rest ("gap");
1σ/2σ coverage of the seabed by the SVGP's latent band (and of the noisy held-out soundings by
its predictive band); wall time of each fit + prediction. Points where ``Linear`` gives NaN (outside the
training hull) are left out of every method's score alike (the fraction is printed).

The last line is one JSON object with the figures and ``svgp_over_best_verde`` (SVGP RMSE /
best verde RMSE) per dataset.

``--detrend-experiment`` (labelled EXPERIMENT in the output): the ship-track SVGP on the residuals
of a regional spline, to measure what a mean function would give (the map format has a constant mean).

Usage: ``python benchmarks/bench_gridding.py [--quick] [--calibrate 5] [--datasets ship --detrend-experiment]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from auvgp_env.sim.simulate import simulate_survey  # noqa: E402
from auvgp_env.sim.sonar import SonarConfig  # noqa: E402
from auvgp_env.sim.terrain_gen import make_terrain  # noqa: E402
from maps.train import TrainConfig, train_map  # noqa: E402

Dataset = dict[str, np.ndarray]


# ----------------------------------------------------------------------------- datasets
def auv_dataset(name: str, size: float, beams: int, split: str, spacing: float, seed: int = 0) -> tuple[Dataset, float]:
    """Soundings of a simulated survey split into train and test, and the block spacing.

    ``split="segments"``: all pings, cut into segments of 60 consecutive pings (~90 m of track);
    every 5th segment held out whole (a gap between the neighbouring swaths). ``"centre"``: the
    mission's own split, outer loops train, the whole centre lawnmower held out.
    """
    terrain = make_terrain(name, seed=seed, size_m=(size, size), resolution_m=2.0)
    margin = 0.08 * size
    m = simulate_survey(terrain, seed=seed, sonar=SonarConfig(n_beams=beams),
                        extent=(margin, size - margin, margin, size - margin))
    if split == "centre":
        tr = m.point_cloud("gt", "train")
        te = m.point_cloud("gt", "validation")
    elif split == "segments":
        pts, ping, _ = m.point_cloud("gt", return_index=True)
        test = (ping // 60) % 5 == 2
        tr, te = pts[~test], pts[test]
    else:
        raise ValueError(f"AUV split must be 'segments' or 'centre', got {split!r}")
    data = {"xy": tr[:, :2], "z": tr[:, 2], "xt": te[:, :2], "zt_obs": te[:, 2],
            "zt": terrain.height(te[:, 0], te[:, 1])}
    return data, spacing


def deep_seabed(x: np.ndarray, y: np.ndarray, seed: int = 0) -> np.ndarray:
    """A smooth deep seabed over [0, 200 km]²: shelf, slope, abyssal plain, seamounts, abyssal hills (m, z up)."""
    rng = np.random.default_rng(seed)
    a = np.deg2rad(rng.uniform(20.0, 40.0))
    u = np.cos(a) * x + np.sin(a) * y  # across the margin
    z = -200.0 - 3800.0 / (1.0 + np.exp(-(u - 90e3) / 12e3))
    for _ in range(6):  # seamounts
        cx, cy = rng.uniform(20e3, 180e3, 2)
        h, r = rng.uniform(500.0, 2000.0), rng.uniform(5e3, 15e3)
        z = z + h * np.exp(-0.5 * ((x - cx) ** 2 + (y - cy) ** 2) / r**2) / (1.0 + np.exp((u - 90e3) / 20e3))
    for _ in range(12):  # abyssal hills, stronger in deep water
        k = 2.0 * np.pi / rng.uniform(8e3, 40e3)
        d = rng.uniform(0.0, 2.0 * np.pi)
        z = z + rng.uniform(30.0, 120.0) * np.sin(k * (np.cos(d) * x + np.sin(d) * y) + rng.uniform(0, 2 * np.pi)) \
            * np.clip(-z / 4000.0, 0.05, 1.0)
    return np.minimum(z, -20.0)


def ship_dataset(n_tracks: int, step: float, seed: int = 0) -> tuple[Dataset, float]:
    """Straight ship tracks across a 200 km square; every 4th track held out whole. Block spacing 2 km."""
    side = 200e3
    rng = np.random.default_rng(seed + 1)
    xs, ys, tid = [], [], []
    for t in range(n_tracks):
        p = rng.uniform(0.0, side, 2)
        h = rng.uniform(0.0, np.pi)
        d = np.array([np.cos(h), np.sin(h)])
        # the chord of the square through p along d
        with np.errstate(divide="ignore"):
            lo = np.where(d != 0, (np.where(d > 0, 0.0, side) - p) / d, -np.inf)
            hi = np.where(d != 0, (np.where(d > 0, side, 0.0) - p) / d, np.inf)
        s = np.arange(lo.max(), hi.min(), step)
        pts = p + s[:, None] * d
        xs.append(pts[:, 0])
        ys.append(pts[:, 1])
        tid.append(np.full(s.size, t))
    x, y, track = np.concatenate(xs), np.concatenate(ys), np.concatenate(tid)
    truth = deep_seabed(x, y, seed)
    obs = truth + 0.005 * np.abs(truth) * rng.standard_normal(truth.size)
    test = track % 4 == 3
    xy = np.column_stack([x, y])
    data = {"xy": xy[~test], "z": obs[~test], "xt": xy[test], "zt_obs": obs[test], "zt": truth[test]}
    return data, 2000.0


# ----------------------------------------------------------------------------- methods
def timed(fn: Callable[[], np.ndarray]) -> tuple[np.ndarray, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def verde_predictions(d: Dataset, spacing: float) -> dict[str, tuple[np.ndarray, float]]:
    """Block medians, then KNeighbors / Linear / Spline; predictions at the test points and wall (s)."""
    import verde as vd  # dev extra; only this benchmark needs it

    out = {}
    coords = (d["xy"][:, 0], d["xy"][:, 1])
    query = (d["xt"][:, 0], d["xt"][:, 1])
    gridders = {"kneighbors": lambda: vd.KNeighbors(k=10), "linear": lambda: vd.Linear(),
                "spline": lambda: vd.Spline(damping=1e-8)}
    for name, make in gridders.items():
        def run(make=make):
            bc, bz = vd.BlockReduce(np.median, spacing=spacing).filter(coords, d["z"])
            return make().fit(bc, bz).predict(query)
        out[name] = timed(run)
    return out


def regional_trend(d: Dataset, block: float) -> tuple[np.ndarray, np.ndarray]:
    """EXPERIMENT (``--detrend-experiment``): a smooth regional surface at the training and test points.

    verde ``Spline`` (damping 1e-4) on block medians of ``block`` m, fitted on the training
    soundings only: what a mean function / prior grid would give the SVGP. The map format has a
    constant mean, so this is measured here and not offered by ``train_map``.
    """
    import verde as vd

    bc, bz = vd.BlockReduce(np.median, spacing=block).filter((d["xy"][:, 0], d["xy"][:, 1]), d["z"])
    sp = vd.Spline(damping=1e-4).fit(bc, bz)
    return (sp.predict((d["xy"][:, 0], d["xy"][:, 1])), sp.predict((d["xt"][:, 0], d["xt"][:, 1])))


def svgp_prediction(d: Dataset, S: int, steps: int, nu: float, calibrate: int | None = None,
                    noise_var: float | None = None, trend_block: float | None = None, chunks: int = 50,
                    inducing_init: str = "kmeans") -> tuple[np.ndarray, np.ndarray, np.ndarray, float, dict]:
    """Train the SVGP map (DI, NGD) and predict: mean, latent variance, predictive variance, wall, metadata.

    ``calibrate`` K: ``TrainConfig.calibration_holdout`` (every K-th of ``chunks`` runs of consecutive
    training soundings held out to fit the variance calibration, then retrained on all), scored
    with the sensor noise ``noise_var`` (m²). ``trend_block``: the labelled detrending experiment.
    """
    cfg = TrainConfig(mode="di", num_inducing=S, batch_size=min(2000, d["z"].size), optimizer="ngd", ngd_lr=1.0,
                      ngd_decay_steps=100.0, hyper_init="collapsed", max_steps=steps, nu=nu, seed=0,
                      calibration_holdout=calibrate, calibration_noise_var_m2=noise_var if calibrate else None,
                      calibration_chunks=chunks, inducing_init=inducing_init)  # type: ignore[arg-type]
    t0 = time.perf_counter()
    z, trend_t = d["z"], np.zeros(d["xt"].shape[0])
    if trend_block is not None:
        trend_xy, trend_t = regional_trend(d, trend_block)
        z = z - trend_xy
    smap = train_map(d["xy"], z, config=cfg, progress=False)
    mu, var = smap.predict(d["xt"])
    _, var_y = smap.predict(d["xt"], include_noise=True)
    mu = mu + trend_t
    wall = time.perf_counter() - t0
    md = smap.metadata
    out = {"steps": md["steps"], "stopped_by": md["stopped_by"]}
    if "self_calibration" in md:
        c = md["calibration"]
        out["calibration"] = {"variance_scale": c["variance_scale"], "model_error_var_m2": c["model_error_var_m2"],
                              "error_correlation_m": c["error_correlation_m"],
                              "learned_noise_var_m2": md["self_calibration"]["learned_noise_var_m2"],
                              "noise_var_m2": md["self_calibration"]["noise_var_m2"]}
    return mu, var, var_y, wall, out


# ----------------------------------------------------------------------------- metrics
def rmse(pred: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean((pred - truth) ** 2)))


def coverage(pred: np.ndarray, var: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Fractions of ``truth`` inside the 1σ and 2σ bands (Gaussian: 0.683, 0.954)."""
    z = np.abs(pred - truth) / np.sqrt(np.maximum(var, 1e-300))
    return float(np.mean(z <= 1.0)), float(np.mean(z <= 2.0))


def run_dataset(label: str, d: Dataset, spacing: float, S: int, steps: int, nu: float, calibrate: int | None = None,
                noise_var: float | None = None, trend_block: float | None = None, chunks: int = 50,
                inducing_init: str = "kmeans") -> dict:
    print(f"[{label}] train {d['z'].size} soundings, test {d['zt'].size}, block spacing {spacing:g} m, "
          f"test depth {-d['zt'].max():.0f}..{-d['zt'].min():.0f} m")
    vd_pred = verde_predictions(d, spacing)
    mu, var, var_y, svgp_wall, md = svgp_prediction(d, S, steps, nu, calibrate, noise_var, trend_block,
                                                     chunks, inducing_init)
    ok = np.isfinite(mu) & np.all([np.isfinite(p) for p, _ in vd_pred.values()], axis=0)
    res: dict = {"n_train": int(d["z"].size), "n_test": int(d["zt"].size), "block_spacing_m": spacing,
                 "scored_fraction": float(ok.mean())}
    zt, zo = d["zt"][ok], d["zt_obs"][ok]
    # test points with a training sounding within one block spacing ("near") vs in a gap
    from scipy.spatial import cKDTree  # scipy comes with verde (dev extra)

    near = cKDTree(d["xy"]).query(d["xt"][ok], k=1)[0] <= spacing
    res["near_fraction"] = float(near.mean())

    def split_rmse(p: np.ndarray) -> dict:
        return {"rmse_near_m": rmse(p[near], zt[near]) if near.any() else None,
                "rmse_gap_m": rmse(p[~near], zt[~near]) if (~near).any() else None}

    c1, c2 = coverage(mu[ok], var[ok], zt)
    o1, o2 = coverage(mu[ok], var_y[ok], zo)
    res["svgp"] = {"rmse_m": rmse(mu[ok], zt), "cov1": c1, "cov2": c2, "cov1_obs": o1, "cov2_obs": o2,
                   "wall_s": svgp_wall, "S": S, **md, **split_rmse(mu[ok])}
    print(f"    {'svgp':10s} RMSE {res['svgp']['rmse_m']:8.3f} m  1σ/2σ seabed {c1:.3f}/{c2:.3f}  "
          f"soundings {o1:.3f}/{o2:.3f}  wall {svgp_wall:6.1f} s  ({md['steps']} steps, {md['stopped_by']})"
          + (f"  calibration {md['calibration']}" if "calibration" in md else "")
          + (f"  [EXPERIMENT: GP on residuals of a {trend_block:g} m regional spline]" if trend_block else ""))
    for name, (p, w) in vd_pred.items():
        res[name] = {"rmse_m": rmse(p[ok], zt), "wall_s": w, **split_rmse(p[ok])}
        print(f"    {name:10s} RMSE {res[name]['rmse_m']:8.3f} m  {'(no variance)':>38s}  wall {w:6.1f} s")
    best = min(vd_pred, key=lambda k: res[k]["rmse_m"])
    res["best_verde"] = best
    res["svgp_over_best_verde"] = res["svgp"]["rmse_m"] / res[best]["rmse_m"]
    print(f"    SVGP RMSE / best verde ({best}) = {res['svgp_over_best_verde']:.3f}; scored {ok.mean():.1%} of test points; "
          f"{near.mean():.1%} of them within {spacing:g} m of a training sounding")
    print("    RMSE near / in gaps (m): " + ", ".join(
        f"{k} {res[k]['rmse_near_m'] or math.nan:.3f} / {res[k]['rmse_gap_m'] or math.nan:.3f}"
        for k in ("svgp", *vd_pred)))
    return res


NOTES = {
    "auv": ("AUV multibeam: most held-out soundings lie in gaps between swaths (near fraction above). Across a "
            "gap the SVGP (constant mean, stationary Matérn; ν = 0.5 reverts to the mean within one lengthscale) "
            "flattens the sand waves / ridges that the biharmonic spline continues, and its band is too narrow "
            "there (lengthscale and noise fitted to the dense swaths; S inducing points smooth the metre-scale "
            "relief; the learned noise, ~1.5 m against the sonar's 0.05 m, holds that relief: --calibrate moves it "
            "into the band). The k-means start (--inducing-init) helps trench_ridges. Measured on terrain seed 1 "
            "(not the benchmark's): S = 800 lowers the near-data RMSE "
            "(trench 1.73 -> 0.84 m) but not the gap RMSE (4.22 -> 4.30 m), at 26 -> 417 s (loaded machine); ν = 1.5 worse (sand "
            "1.71 vs 1.50 m); training past 400 steps no better. Fixes beyond train_map's options: a sum of "
            "kernels (ν = 2.5 long + ν = 0.5 short), a trend/mean surface with the GP on the residuals, or "
            "local maps (tiles)."),
    "ship": ("Ship tracks: a stationary Matérn kernel over 200 km must fit both the 200 m shelf and the 4000 m "
             "plain with one lengthscale and one signal variance, and a constant noise while the sounding noise "
             "grows with depth (0.5 %); its variance is then too wide on the shelf and too narrow in deep water, and S inducing points "
             "over the area smooth the seamounts next to the tracks (the near-track RMSE, above). "
             "Measured on seabed seed 1: S = 1000 125.3 -> 121.7 m (spline 116.9), at 72 -> 492 s (loaded machine); ν = 1.5 / 2.5 "
             "worse (131.2, 132.4 m); the GP on the residuals of a 10 or 20 km regional spline no better (125.2, "
             "125.4 m; --detrend-experiment). Fixes: a sum of kernels (long + short lengthscale), depth-dependent "
             "(heteroscedastic) noise, or local maps."),
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small data, few steps (< 60 s)")
    ap.add_argument("--inducing", type=int, default=None, help="SVGP inducing points S")
    ap.add_argument("--steps", type=int, default=None, help="cap on SVGP NGD steps")
    ap.add_argument("--nu", type=float, default=0.5, help="Matérn smoothness of the SVGP (0.5, 1.5, 2.5)")
    ap.add_argument("--inducing-init", choices=("random", "kmeans", "greedy"), default="kmeans",
                    help="SVGP inducing-point start (TrainConfig.inducing_init; default kmeans, chosen on terrain "
                    "seeds 1-2, not the benchmark's: it lowered the worst SVGP/Spline ratio there, 1.15 -> 1.05 and "
                    "1.42 -> 1.29)")
    ap.add_argument("--auv-split", choices=("segments", "centre"), default="segments",
                    help="AUV hold-out: every 5th 60-ping segment, or the centre lawnmower")
    ap.add_argument("--calibrate", type=int, default=5, metavar="K",
                    help="TrainConfig.calibration_holdout K (default 5; 0: off, the raw variance): calibrate the "
                    "SVGP's variance on every K-th run of consecutive training soundings, with the sensor noise "
                    "(AUV: the sonar's range noise; ship: (0.5 %% of depth)² averaged over the training soundings), "
                    "then retrain on all (twice the SVGP's wall time)")
    ap.add_argument("--calibration-runs", choices=("default", "gap"), default="default",
                    help="with --calibrate: TrainConfig's default 50 runs, or runs as long as the split's gaps (AUV: "
                    "60 pings; ship: one track; measured: 1σ/2σ 0.61/0.86, 0.77/0.99, 0.68/0.91 against "
                    "0.60/0.84, 0.71/0.98, 0.70/0.93 with the default)")
    ap.add_argument("--detrend-experiment", action="store_true",
                    help="EXPERIMENT, not a train_map option: ship tracks only, train the SVGP on the residuals of a "
                    "regional spline on 20 km block medians of the training soundings (what a mean function would give)")
    ap.add_argument("--datasets", default="sand_waves,trench_ridges,ship",
                    help="comma-separated subset of sand_waves, trench_ridges, ship")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    args = ap.parse_args()
    if args.calibrate is not None and args.calibrate < 0:
        ap.error(f"--calibrate must be 0 (off) or K >= 2, got {args.calibrate}")
    args.calibrate = args.calibrate or None
    todo = set(args.datasets.split(","))
    if not todo or todo - {"sand_waves", "trench_ridges", "ship"}:
        ap.error(f"--datasets takes sand_waves, trench_ridges, ship; got {args.datasets!r}")
    torch.set_num_threads(args.threads)
    if args.quick:
        cfg = dict(size=300.0, beams=16, spacing=4.0, tracks=12, track_step=2000.0, S=32, steps=60)
    else:
        # block spacing 6 m keeps the Spline's dense system at a few thousand block medians
        cfg = dict(size=500.0, beams=64, spacing=6.0, tracks=36, track_step=500.0, S=400, steps=400)
    S = int(args.inducing or cfg["S"])
    steps = int(args.steps or cfg["steps"])
    out: dict = {"bench": "gridding", "quick": bool(args.quick), "S": S, "max_steps": steps, "nu": args.nu,
                 "threads": args.threads, "calibrate": args.calibrate, "inducing_init": args.inducing_init,
                 "calibration_runs": args.calibration_runs if args.calibrate else None,
                 "detrend_experiment": bool(args.detrend_experiment),
                 "auv_split": args.auv_split, "datasets": {}}
    t0 = time.perf_counter()
    for name in [n for n in ("sand_waves", "trench_ridges") if n in todo]:
        d, spacing = auv_dataset(name, cfg["size"], int(cfg["beams"]), args.auv_split, cfg["spacing"])
        sonar_var = SonarConfig().range_noise_std ** 2  # the sonar's specification, as a user knows it
        # validation runs as long as the gaps the map must fill: 60 pings of `beams` soundings
        chunks = max(2, round(d["z"].size / (60 * int(cfg["beams"])))) if args.calibration_runs == "gap" else 50
        out["datasets"][f"auv_{name}"] = run_dataset(f"AUV {name}, {cfg['size']:.0f} m square", d, spacing, S, steps,
                                                     args.nu, args.calibrate, sonar_var, chunks=chunks,
                                                     inducing_init=args.inducing_init)
    if "ship" in todo:
        n_tracks = int(cfg["tracks"])
        d, spacing = ship_dataset(n_tracks, cfg["track_step"])
        echo_var = float(np.mean((0.005 * d["z"]) ** 2))  # the echo sounder's 0.5 % of depth, one variance
        out["datasets"]["ship_tracks"] = run_dataset(f"ship tracks, {cfg['tracks']} tracks over 200 km", d, spacing,
                                                     S, steps, args.nu, args.calibrate, echo_var,
                                                     20e3 if args.detrend_experiment else None,
                                                     # one run per training track (the test holds out whole tracks)
                                                     chunks=n_tracks - n_tracks // 4 if args.calibration_runs == "gap" else 50,
                                                     inducing_init=args.inducing_init)
    out["svgp_over_best_verde"] = {k: v["svgp_over_best_verde"] for k, v in out["datasets"].items()}
    out["svgp_wins"] = {k: bool(v <= 1.0) for k, v in out["svgp_over_best_verde"].items()}
    out["notes"] = {}
    for k, v in out["svgp_over_best_verde"].items():
        if v > 1.0:
            out["notes"][k] = NOTES["ship" if k.startswith("ship") else "auv"]
            print(f"note ({k}, SVGP loses by {v:.2f}x): {out['notes'][k]}")
    out["wall_s"] = time.perf_counter() - t0
    print(json.dumps(out, default=lambda v: None if isinstance(v, float) and not math.isfinite(v) else v))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
