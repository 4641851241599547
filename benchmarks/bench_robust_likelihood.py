"""Robust beam likelihoods against the paper's Gaussian one under gross outlier beams (issue 16).

Setup (paired, seeded): procedural seabeds (``make_terrain``), the true seabed as the map
(``maps.ground_truth.GroundTruthPredictor``, an oracle, so the only error source is the
ping), straight transects through the map (``simulate_transect``), the SVGP-PF
(``make_pf_agent``, 60 particles, 32 beams per ping) started 20 m off. Each transect is
localized clean and with a fraction (5 %) of its beams turned into gross range outliers by
``auvgp_env.sim.faults.inject_faults`` (``outlier_beam_rate``; the range changes by ±20 m, the
end point moves along the beam: a false bottom detection, 10-20 m in depth across the 120°
swath). The same missions, faults, start offsets and filter seeds are used for every likelihood.

Reported per likelihood: the mean position RMSE over the transects, clean and with outliers,
and their ratio (the Must-show asks the robust one to stay within 1.5× of its clean value).
Prints a table; the last line is one JSON object.

    python benchmarks/bench_robust_likelihood.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.localize import run_localization  # noqa: E402
from agents.measurement_model import BEAM_LIKELIHOODS  # noqa: E402
from agents.pf_agent import PFSettings, make_pf_agent  # noqa: E402
from auvgp_env.sim.faults import FaultConfig, inject_faults  # noqa: E402
from auvgp_env.sim.mission import Mission  # noqa: E402
from auvgp_env.sim.simulate import simulate_transect  # noqa: E402
from auvgp_env.sim.sonar import SonarConfig  # noqa: E402
from auvgp_env.sim.terrain_gen import make_terrain  # noqa: E402
from maps.ground_truth import GroundTruthPredictor  # noqa: E402


def with_outliers(mission: Mission, fraction: float, outlier_m: float, seed: int) -> Mission:
    """A copy of ``mission`` with ``fraction`` of its returned beams turned into ±``outlier_m`` (m) range outliers."""
    faulty, _ = inject_faults(mission, FaultConfig(outlier_beam_rate=fraction, outlier_magnitude_m=outlier_m), seed)
    return faulty


def transects(n: int, length_m: float, seed0: int = 0) -> list[tuple[GroundTruthPredictor, Mission]]:
    """``n`` (oracle map, transect) pairs: a procedural seabed per pair, a seeded heading through its centre."""
    out = []
    for i in range(n):
        ter = make_terrain("default", seed=seed0 + i, size_m=(600.0, 600.0))
        x0, x1, y0, y1 = ter.extent
        heading = float(np.random.default_rng(1000 + seed0 + i).uniform(-np.pi, np.pi))
        c = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        start = c - 0.5 * length_m * np.array([np.cos(heading), np.sin(heading)])
        m = simulate_transect(ter, (float(start[0]), float(start[1])), heading, length_m, seed=seed0 + i,
                              sonar=SonarConfig(n_beams=64, max_range=120.0))
        out.append((GroundTruthPredictor(ter, variance=0.05), m))
    return out


def experiment(n_transects: int = 8, length_m: float = 300.0, fraction: float = 0.05, outlier_m: float = 20.0,
               likelihoods: tuple[str, ...] = BEAM_LIKELIHOODS, particles: int = 60) -> dict[str, Any]:
    """Mean position RMSE (m), clean and with outliers, per likelihood; and their ratios."""
    pairs = transects(n_transects, length_m)
    res: dict[str, Any] = {"n_transects": n_transects, "length_m": length_m, "outlier_fraction": fraction,
                           "outlier_m": outlier_m, "particles": particles}
    for lik in likelihoods:
        # Per-beam densities: the paper's (independent-beam) likelihood is the one they plug into.
        st = PFSettings(particles=particles, beam_likelihood=lik, likelihood="paper")
        clean, dirty = [], []
        for i, (pred, m) in enumerate(pairs):
            bad = with_outliers(m, fraction, outlier_m, seed=500 + i)
            for mis, acc in ((m, clean), (bad, dirty)):
                agent = make_pf_agent(pred, st, mis.sonar)
                acc.append(run_localization(mis, agent, init_offset=20.0, seed=i).rmse_xyz)
        c, d = float(np.mean(clean)), float(np.mean(dirty))
        res[lik] = {"rmse_clean_m": c, "rmse_outliers_m": d, "ratio": d / c,
                    "per_transect_clean_m": clean, "per_transect_outliers_m": dirty}
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 short transects (a smoke run, not the reported figures)")
    ap.add_argument("--transects", type=int, default=8)
    args = ap.parse_args()
    t0 = time.perf_counter()
    r = experiment(n_transects=2 if args.quick else args.transects, length_m=150.0 if args.quick else 300.0)
    print(f"{r['n_transects']} transects x {r['length_m']:g} m, {100 * r['outlier_fraction']:g} % outlier beams "
          f"(±{r['outlier_m']:g} m), {r['particles']} particles, oracle map")
    print(f"{'likelihood':<16} {'RMSE clean (m)':>15} {'RMSE outliers (m)':>18} {'ratio':>7}")
    for lik in BEAM_LIKELIHOODS:
        e = r[lik]
        print(f"{lik:<16} {e['rmse_clean_m']:>15.2f} {e['rmse_outliers_m']:>18.2f} {e['ratio']:>7.2f}")
    r["seconds"] = time.perf_counter() - t0
    print(json.dumps({"ratios": {k: r[k]["ratio"] for k in BEAM_LIKELIHOODS},
                      **{f"{k}_rmse_clean_m": r[k]["rmse_clean_m"] for k in BEAM_LIKELIHOODS},
                      **{f"{k}_rmse_outliers_m": r[k]["rmse_outliers_m"] for k in BEAM_LIKELIHOODS},
                      "n_transects": r["n_transects"], "seconds": r["seconds"]}))


if __name__ == "__main__":
    main()
