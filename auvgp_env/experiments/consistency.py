"""The map-sample test: is the filter consistent when the map's error is what the map says it is?

Take a trained SVGP map, draw posterior samples of it (``maps.map_sample``: seabeds the map's own
uncertainty says are possible), make each the true seabed, fly a straight transect over it with
DR noise, and run the filter on the *map* (its mean and variance). Whatever the filter does wrong
here is the filter's fault, not a miscalibrated map's: a consistent filter has its truth inside
its 95 % ellipse on about 95 % of pings, and a useful one beats dead reckoning started from the
same offset.

Rows per sample: ``DR`` (offset start), one per likelihood (``PF (correlated)``, ``PF (paper)``)
and, with ``mean_seabed=True``, the same filters with the map *mean* as the seabed (a map with no
error at all, but a filter that still believes its variance).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from agents.dr_agent import DeadReckoningAgent
from agents.localize import run_localization
from agents.pf_agent import LIKELIHOODS, PFSettings, make_pf_agent
from auvgp_env.experiments.survey import SurveyOptions, survey_sonar
from auvgp_env.sim.simulate import simulate_transect
from auvgp_env.sim.terrain import Terrain
from maps.map_sample import sample_map
from maps.metrics import mean_ci95
from maps.predictor import make_predictor
from maps.svgp_map import SVGPMap

__all__ = ["MapSampleResult", "map_sample_test", "COVERAGE_GOAL"]

COVERAGE_GOAL = (0.8, 0.99)  # the consistency band for the 95 % ellipse


@dataclass
class MapSampleResult:
    """Runs and summary of :func:`map_sample_test` (m, rad, s).

    Attributes:
        runs: one dict per (sample, method): ``rmse_xyz``, ``rmse_heading``, ``coverage95``,
            ``nees``, ``dr_rmse_xyz`` (the offset-start DR of the same transect), ``beats_dr``.
        sample_rms_m: RMS deviation of each sample from the map mean (m).
        config: the test's settings.
    """

    runs: list[dict[str, Any]]
    sample_rms_m: list[float]
    config: dict[str, Any] = field(default_factory=dict)

    def methods(self) -> list[str]:
        """Methods in run order."""
        seen: dict[str, None] = {}
        for r in self.runs:
            seen.setdefault(r["method"], None)
        return list(seen)

    def summary(self) -> dict[str, dict[str, float]]:
        """Per method: mean ± 95 % CI of RMSE_xyz and coverage, NEES, fraction of runs below DR."""
        out: dict[str, dict[str, float]] = {}
        for m in self.methods():
            rs = [r for r in self.runs if r["method"] == m]
            rm, rh = mean_ci95([r["rmse_xyz"] for r in rs])
            cov = [r["coverage95"] for r in rs if math.isfinite(r["coverage95"])]
            cm, ch = mean_ci95(cov) if cov else (float("nan"), float("nan"))
            nees = [r["nees"] for r in rs if math.isfinite(r["nees"])]
            out[m] = {"n_runs": float(len(rs)), "rmse_xyz_mean": rm, "rmse_xyz_ci95": rh,
                      "coverage95_mean": cm, "coverage95_ci95": ch,
                      "nees_median": float(np.median(nees)) if nees else float("nan"),
                      "fraction_below_dr": float(np.mean([r["beats_dr"] for r in rs])),
                      "rmse_heading_mean": float(np.mean([r["rmse_heading"] for r in rs]))}
        return out

    def goals(self, method: str = "PF (correlated)") -> dict[str, bool]:
        """The issue's goals for ``method``: below DR in ≥ 90 % of runs, mean coverage in ``COVERAGE_GOAL``."""
        s = self.summary().get(method)
        if s is None:
            return {}
        lo, hi = COVERAGE_GOAL
        return {"below_dr_in_90pct_of_runs": s["fraction_below_dr"] >= 0.9,
                "coverage95_in_[0.8,0.99]": lo <= s["coverage95_mean"] <= hi}

    def to_markdown(self) -> str:
        """The summary as a Markdown table."""
        lines = [f"Map-sample test: {len(self.sample_rms_m)} posterior sample(s) of the map as the seabed "
                 f"(RMS {np.mean(self.sample_rms_m):.2f} m from the mean), one transect each.", "",
                 "| method | RMSE_xyz (m) | RMSE_θ (rad) | 95 % coverage | NEES (median) | runs below DR |",
                 "|---|---:|---:|---:|---:|---:|"]
        for m, s in self.summary().items():
            cov = "n/a" if not math.isfinite(s["coverage95_mean"]) else f"{s['coverage95_mean']:.2f} ± {s['coverage95_ci95']:.2f}"
            nees = "n/a" if not math.isfinite(s["nees_median"]) else f"{s['nees_median']:.1f}"
            below = "—" if m == "DR" else f"{100 * s['fraction_below_dr']:.0f} %"
            lines.append(f"| {m} | {s['rmse_xyz_mean']:.2f} ± {s['rmse_xyz_ci95']:.2f} | {s['rmse_heading_mean']:.4f} "
                         f"| {cov} | {nees} | {below} |")
        return "\n".join(lines) + "\n"


def _transect(extent: Sequence[float], length_m: float, rng: np.random.Generator) -> tuple[np.ndarray, float, float]:
    """A random straight line through the middle half of ``extent``: ``(start_xy, heading, length)``."""
    x0, x1, y0, y1 = (float(v) for v in extent)
    length = min(float(length_m), 0.6 * min(x1 - x0, y1 - y0))
    heading = float(rng.uniform(-math.pi, math.pi))
    c = np.array([x0 + (x1 - x0) * rng.uniform(0.4, 0.6), y0 + (y1 - y0) * rng.uniform(0.4, 0.6)])
    return c - 0.5 * length * np.array([math.cos(heading), math.sin(heading)]), heading, length


def map_sample_test(
    svgp_map: SVGPMap,
    n_samples: int = 10,
    *,
    settings: PFSettings | None = None,
    likelihoods: Sequence[str] = LIKELIHOODS,
    survey: SurveyOptions | None = None,
    length_m: float = 300.0,
    init_offset: float = 20.0,
    yaw_noise: float = 1e-3,
    resolution_m: float = 2.0,
    mean_seabed: bool = False,
    seed: int = 0,
) -> MapSampleResult:
    """Fly the filter on ``svgp_map`` over ``n_samples`` posterior samples of it (module docstring).

    Args:
        svgp_map: the trained map (its calibration, if any, is used by the filter's predictor).
        n_samples: posterior samples, one seabed and one transect each (sample seeds
            ``seed … seed + n − 1``).
        settings: filter settings (``likelihood`` is set per row); default ``PFSettings()``.
        likelihoods: which likelihoods get rows (``agents.pf_agent.LIKELIHOODS``).
        survey: speed, altitude and sonar of the transects (``SurveyOptions`` defaults).
        length_m: transect length (m; capped at 60 % of the map's shorter side).
        init_offset: distance of the initial estimate from the true start (m).
        yaw_noise: DR yaw-rate noise of the transect (rad/s).
        resolution_m: grid spacing of the sampled seabed (m).
        mean_seabed: also fly each transect over the map mean (rows ``... on map mean``).
        seed: base seed of the samples, the transects, the offsets and the filters.
    """
    if int(n_samples) < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples}")
    for lik in likelihoods:
        if lik not in LIKELIHOODS:
            raise ValueError(f"likelihoods must be among {list(LIKELIHOODS)}, got {lik!r}")
    st = settings if settings is not None else PFSettings()
    st.validate()
    opts = survey if survey is not None else SurveyOptions()
    sonar = survey_sonar(opts)
    comp = svgp_map.compiled()
    pred = make_predictor(st.predictor, svgp_map, resolution_m=st.raster_resolution)
    rng = np.random.default_rng(int(seed))
    runs: list[dict[str, Any]] = []
    rms: list[float] = []
    mean_terrain: Terrain | None = None
    for k in range(int(n_samples)):
        s = sample_map(svgp_map, seed=int(seed) + k, compiled=comp)
        rms.append(s.rms_from_mean())
        z, x, y = s.grid(resolution_m)
        seabeds = [("", Terrain(z, x, y, name=f"map sample {s.seed}"))]
        if mean_seabed:
            if mean_terrain is None:
                gx, gy = np.meshgrid(x, y)
                mean_terrain = Terrain(comp.predict_mean(np.stack([gx, gy], axis=-1)), x, y, name="map mean")
            seabeds.append((" on map mean", mean_terrain))
        start, heading, length = _transect(svgp_map.extent, length_m, rng)
        tseed = int(rng.integers(2**31))
        for suffix, ter in seabeds:
            mission = simulate_transect(ter, start, heading, length, seed=tseed, yaw_rate_std=yaw_noise,
                                        speed=float(opts.speed), altitude=float(opts.altitude), sonar=sonar)
            dr = run_localization(mission, DeadReckoningAgent(), init_offset=init_offset, seed=tseed)
            base = {"sample": s.seed, "seabed": "mean" if suffix else "sample", "dr_rmse_xyz": dr.rmse_xyz}
            runs.append({**base, "method": f"DR{suffix}", "rmse_xyz": dr.rmse_xyz, "rmse_heading": dr.rmse_heading,
                         "coverage95": float("nan"), "nees": float("nan"), "beats_dr": False})
            for lik in likelihoods:
                res = run_localization(mission, make_pf_agent(pred, replace(st, likelihood=lik), mission.sonar),
                                       init_offset=init_offset, seed=tseed)
                runs.append({**base, "method": f"PF ({lik}){suffix}", "rmse_xyz": res.rmse_xyz,
                             "rmse_heading": res.rmse_heading, "coverage95": res.coverage95, "nees": res.nees,
                             "beats_dr": bool(res.rmse_xyz < dr.rmse_xyz)})
    config = {"n_samples": int(n_samples), "likelihoods": list(likelihoods), "length_m": float(length_m),
              "init_offset_m": float(init_offset), "yaw_noise": float(yaw_noise), "resolution_m": float(resolution_m),
              "seed": int(seed), "settings": {k: v for k, v in vars(st).items()}}
    return MapSampleResult(runs, rms, config)
