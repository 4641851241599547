"""Map-sample consistency benchmark of the SVGP-PF (issue 12): the correlated likelihood against the paper's.

A DI SVGP map is trained the way ``auvgp demo`` trains it (the ``small`` preset: the default
seabed on a 600 m square, a simulated survey with DR yaw noise 1e-3 rad/s, S = 256, 300 NGD
steps; ``--quick``: the ``tiny`` preset), or loaded with ``--map PATH``. Then
``auvgp_env.experiments.consistency.map_sample_test``: each of ``--samples`` posterior samples of
the map is the true seabed of one straight transect, DR starts 20 m off, and the PF runs on the
map with the correlated and the paper likelihood. The goals (issue 12) for the correlated PF:
below offset-start DR in >= 90 % of runs, mean 95 % coverage in [0.8, 0.99]. Also measured: how
far the shared covariance (one per ping, at the estimate) moves the normalised weights from the
exact per-particle one, on a transect over one more posterior sample.

Prints a table and, as its last line, one JSON object with the figures and the goals.

    python benchmarks/bench_consistency.py [--quick] [--map PATH] [--samples N] [--seed S]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

# One BLAS thread: the filter's matrices are small (32 x 32) and the machine is shared.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from agents.correlated_measurement_model import CorrelatedGPMeasurementModel  # noqa: E402
from auvgp_env.experiments.consistency import COVERAGE_GOAL, map_sample_test  # noqa: E402
from auvgp_env.experiments.demo_config import DemoConfig, preset  # noqa: E402
from auvgp_env.experiments.survey import build_terrain, simulate_survey_data, survey_sonar  # noqa: E402
from auvgp_env.sim.simulate import simulate_transect  # noqa: E402
from auvgp_env.sim.terrain import Terrain  # noqa: E402
from maps.map_sample import sample_map  # noqa: E402
from maps.predictor import make_predictor  # noqa: E402
from maps.svgp_map import SVGPMap  # noqa: E402
from maps.train import train_map  # noqa: E402

LIKELIHOODS = ("correlated", "paper")


def demo_di_map(cfg: DemoConfig, seed: int) -> SVGPMap:
    """The demo's DI map of ``cfg`` (``auvgp_env.experiments.table1.train_pair``'s DI half: DR points
    of the survey's outer loops, the demo's ``TrainConfig``)."""
    opts = cfg.survey()
    data = simulate_survey_data(build_terrain(opts), cfg.yaw_noise, seed, opts)
    pts = data.ui.dr_points[data.train]
    return train_map(pts[:, :2], pts[:, 2], None, replace(cfg.train_config(seed), mode="di"), progress=False)


def shared_vs_per_particle(svgp: SVGPMap, cfg: DemoConfig, seed: int, length_m: float) -> dict[str, Any]:
    """Normalised-weight difference of the shared and the exact per-particle covariance (one ping).

    A posterior sample of the map is the seabed of one transect through the centre; at every 12th
    ping, 60 particles around the truth (x, y std 5 or 15 m, yaw 0.02 rad) are weighted by both
    forms of the correlated likelihood (tempering off, reference = the truth). Returns, per cloud
    std, the median and max total-variation distance ½ Σ abs(w_shared − w_exact) and shift of the
    weighted mean (m).
    """
    pred = make_predictor("raster", svgp, resolution_m=cfg.raster_resolution_m)
    z, x, y = sample_map(svgp, seed=seed + 1000).grid(cfg.raster_resolution_m)
    x0, x1, y0, y1 = svgp.extent
    start = np.array([(x0 + x1) / 2 - length_m / 2, (y0 + y1) / 2])
    m = simulate_transect(Terrain(z, x, y, name="map sample"), start, 0.3, length_m, seed=seed,
                          sonar=survey_sonar(cfg.survey()), altitude=20.0, speed=1.5)
    out: dict[str, Any] = {}
    for spread in (5.0, 15.0):
        tv, shift = [], []
        for k in range(0, m.poses_gt.shape[0], 12):
            g = np.random.default_rng(k)
            P = np.repeat(m.poses_gt[k][None], 60, axis=0)
            P[:, :2] += g.normal(0.0, spread, (60, 2))
            P[:, 5] += g.normal(0.0, 0.02, 60)
            w = []
            for form in ("shared", "per_particle"):
                lik = CorrelatedGPMeasurementModel(pred, cfg.measurement_noise[0], beams_per_ping=cfg.pf_beams,
                                                   form=form, track_tempering=False)
                lik.set_reference_pose(m.poses_gt[k])
                ll = lik.log_likelihood(P, m.beams[k], m.valid[k]).loglik
                e = np.exp(ll - ll.max())
                w.append(e / e.sum())
            d = w[0] - w[1]
            tv.append(0.5 * float(np.abs(d).sum()))
            shift.append(float(np.linalg.norm(d @ P[:, :2])))
        out[f"std_{spread:g}m"] = {"n_pings": len(tv), "tv_median": float(np.median(tv)), "tv_max": max(tv),
                                   "mean_shift_median_m": float(np.median(shift)), "mean_shift_max_m": max(shift)}
    out["model_error_std_m"] = float(np.sqrt(lik.model_error_var))
    out["error_correlation_m"] = float(lik.error_correlation_m)
    return out


def experiment(quick: bool, map_path: str | None, n_samples: int, seed: int) -> dict[str, Any]:
    """Train (or load) the map, run the map-sample test, return the figures."""
    torch.set_num_threads(1)
    cfg = preset("tiny" if quick else "small")
    t0 = time.perf_counter()
    svgp = SVGPMap.load(map_path) if map_path else demo_di_map(cfg, seed)
    t_map = time.perf_counter() - t0
    res = map_sample_test(svgp, n_samples=n_samples, settings=cfg.pf_settings(), likelihoods=LIKELIHOODS,
                          survey=cfg.survey(), length_m=100.0 if quick else 300.0, mean_seabed=False, seed=seed)
    summ = res.summary()
    spp = shared_vs_per_particle(svgp, cfg, seed, 100.0 if quick else 200.0)
    out: dict[str, Any] = {"preset": cfg.size, "map": map_path or f"demo DI ({cfg.size}, seed {seed})",
                           "n_samples": n_samples, "sample_rms_m": float(sum(res.sample_rms_m) / len(res.sample_rms_m)),
                           "map_seconds": t_map, "test_seconds": time.perf_counter() - t0 - t_map,
                           "dr_rmse_xyz_mean": summ["DR"]["rmse_xyz_mean"], "shared_vs_per_particle": spp,
                           "table": res.to_markdown()}
    for lik in LIKELIHOODS:
        s = summ[f"PF ({lik})"]
        out[lik] = {"rmse_xyz_mean": s["rmse_xyz_mean"], "rmse_xyz_ci95": s["rmse_xyz_ci95"],
                    "fraction_below_dr": s["fraction_below_dr"], "coverage95_mean": s["coverage95_mean"],
                    "nees_median": s["nees_median"], "rmse_heading_mean": s["rmse_heading_mean"],
                    "goals": res.goals(f"PF ({lik})")}
    out["goals"] = out["correlated"]["goals"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny map, 2 samples, 100 m transects (a smoke run)")
    ap.add_argument("--map", default=None, help="a trained .map file instead of training the demo's DI map")
    ap.add_argument("--samples", type=int, default=None, help="posterior samples (default 20; --quick 2)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    n = args.samples if args.samples is not None else (2 if args.quick else 20)
    r = experiment(args.quick, args.map, n, args.seed)
    print(f"map: {r['map']} (trained/loaded in {r['map_seconds']:.0f} s); {n} posterior sample(s), "
          f"RMS {r['sample_rms_m']:.2f} m from the mean; test {r['test_seconds']:.0f} s")
    print(r.pop("table"))
    lo, hi = COVERAGE_GOAL
    print(f"{'likelihood':<12} {'RMSE (m)':>9} {'below DR':>9} {'coverage95':>11}   goals (below DR >= 90 %, "
          f"coverage in [{lo}, {hi}])")
    for lik in LIKELIHOODS:
        e = r[lik]
        print(f"{lik:<12} {e['rmse_xyz_mean']:>9.2f} {100 * e['fraction_below_dr']:>8.0f}% "
              f"{e['coverage95_mean']:>11.2f}   {e['goals']}")
    print(f"DR (offset start) RMSE {r['dr_rmse_xyz_mean']:.2f} m")
    for key, v in r["shared_vs_per_particle"].items():
        if isinstance(v, dict):
            print(f"shared vs per-particle weights, cloud {key}: TV median {v['tv_median']:.3f} (max {v['tv_max']:.3f}), "
                  f"weighted-mean shift median {v['mean_shift_median_m']:.2f} m (max {v['mean_shift_max_m']:.2f} m)")
    print(json.dumps(r))


if __name__ == "__main__":
    main()
