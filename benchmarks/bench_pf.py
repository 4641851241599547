"""Benchmark of the SVGP particle-filter update against a reference written like the paper's ROS node.

Ours: ``ParticleFilter.update`` (batched georeferencing of the ping into all particles, one
map query, log-domain weights, ESS-triggered residual resampling) with the raster and the
compiled predictors of an SVGP map. Reference (same map, same ping, same particles): a Python
loop over particle objects, each transforming the ping into its pose; all points packed into
ONE GPyTorch predictive call (as the paper's implementation does, section V); then one
``scipy.stats.multivariate_normal.pdf`` per particle and normalisation of the weights.

The map is a ``maps.svgp_model`` model (``make_model`` + ``init_hyperparameters``) fitted for a few
dozen Adam steps to simulated soundings of a procedural terrain, wrapped in ``SVGPMap``.
Prints a table and, as its last line, one JSON object with the figures and ratios.

    python benchmarks/bench_pf.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

# One BLAS thread, like torch below: the filter's matrices are small (32 x 32), and BLAS threads
# spinning on a shared 2-core machine make them 10-50x slower and the timings meaningless.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402
from scipy.stats import multivariate_normal  # noqa: E402

from agents.correlated_measurement_model import CorrelatedGPMeasurementModel  # noqa: E402
from agents.measurement_model import GPMeasurementModel  # noqa: E402
from agents.motion_model import OdometryMotionModel  # noqa: E402
from agents.particle_filter import FilterConfig, ParticleFilter  # noqa: E402
from auvgp_env.sim.geometry import rotation_matrix  # noqa: E402
from auvgp_env.sim.sonar import SonarConfig  # noqa: E402
from auvgp_env.sim.terrain_gen import make_terrain  # noqa: E402
from maps.svgp_map import SVGPMap  # noqa: E402
from maps.train import TrainConfig, train_map  # noqa: E402

Q_Z = 0.5 ** 2  # beam depth noise variance (m²)


def build_map(terrain, n_points: int, n_inducing: int, steps: int, seed: int = 0) -> SVGPMap:
    """A quick DI SVGP fit (``maps.train.train_map``, full-batch Adam) on noisy soundings of ``terrain``.

    Timings do not depend on how well the map is trained, only on S and the query count.
    """
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = terrain.extent
    xy = np.column_stack([rng.uniform(x0, x1, n_points), rng.uniform(y0, y1, n_points)])
    z = terrain.height(xy[:, 0], xy[:, 1]) + rng.normal(0, 0.1, n_points)
    cfg = TrainConfig(mode="di", num_inducing=n_inducing, batch_size=n_points, lr=0.05, max_steps=steps,
                      use_stopping=False, seed=seed, dtype="float64")
    return train_map(xy, z, config=cfg, progress=False)


def make_ping(terrain, pose: np.ndarray, n_beams: int) -> np.ndarray:
    """One ray-cast ping ``(B, 3)`` in the sensor frame at ``pose`` (identity mount)."""
    sonar = SonarConfig(n_beams=n_beams)
    th = np.radians(np.linspace(-sonar.swath_deg / 2, sonar.swath_deg / 2, n_beams))
    d = np.stack([np.zeros_like(th), np.sin(th), -np.cos(th)], axis=-1)
    R = rotation_matrix(pose[3], pose[4], pose[5])
    _, r = terrain.raycast(np.repeat(pose[None, :3], n_beams, 0), d @ R.T, sonar.max_range)
    return r[:, None] * d


class RefParticle:
    """A particle object as in the ROS node: a pose and a weight."""

    def __init__(self, pose: np.ndarray) -> None:
        self.pose = pose.copy()
        self.w = 1.0

    def meas(self, ping: np.ndarray) -> np.ndarray:
        """The ping in the map frame at this particle's pose."""
        R = rotation_matrix(self.pose[3], self.pose[4], self.pose[5])
        return ping @ R.T + self.pose[:3]


def reference_update(particles: list[RefParticle], ping: np.ndarray, svgp: SVGPMap) -> None:
    """Algorithm 1 lines 4-5 the ROS way: loop over particles, one packed GPyTorch call, scipy pdfs."""
    pts = [p.meas(ping) for p in particles]
    packed = np.concatenate(pts, axis=0)
    x = torch.as_tensor(packed[:, :2])
    with torch.no_grad():
        f = svgp.model(x)
        mu = f.mean.numpy()
        var = f.variance.numpy()
    B = ping.shape[0]
    for j, p in enumerate(particles):
        m = mu[j * B:(j + 1) * B]
        v = var[j * B:(j + 1) * B]
        p.w = multivariate_normal.pdf(pts[j][:, 2], mean=m, cov=np.diag(v + Q_Z))
    tot = sum(p.w for p in particles)
    for p in particles:
        p.w = p.w / tot if tot > 0 else 1.0 / len(particles)


def time_it(fn, min_time: float, min_reps: int = 3) -> float:
    """Seconds per call: repeat until ``min_time`` has passed, best of 3 such rounds."""
    best = np.inf
    for _ in range(3):
        n, t0 = 0, time.perf_counter()
        while True:
            fn()
            n += 1
            el = time.perf_counter() - t0
            if n >= min_reps and el >= min_time:
                break
        best = min(best, el / n)
    return best


def ours(pred, pose, ping, J: int, B: int, seed: int = 0):
    """A filter at ``pose`` with J particles using B beams; returns (update fn, step fn)."""
    pf = ParticleFilter(OdometryMotionModel(), GPMeasurementModel(pred, np.sqrt(Q_Z), beams_per_ping=B),
                        FilterConfig(n_particles=J, gate_sigma=np.inf, respread_after=0), seed=seed)
    pf.reset(pose, [3.0, 3.0, 0.0, 0.0, 0.0, 0.02])
    valid = np.isfinite(ping).all(axis=1)
    odom = np.array([1.0, 0, 0, 0, 0, 0])

    def upd() -> None:
        pf.update(ping, valid)

    def step() -> None:
        pf.step(odom, 0.0, ping, valid, pose[2:5])  # dt = 0 keeps the cloud at the ping pose

    return upd, step


def correlated_rates(raster: Any, pose: np.ndarray, ping: np.ndarray, J: int, B: int, min_time: float,
                     speed_m: float = 1.5) -> dict[str, float]:
    """Seconds per predict+update step of the paper's and the correlated likelihood on ``raster``,
    the vehicle moving ``speed_m`` metres per ping (so the correlated model rebuilds its shared
    correlation at its own refresh distance), plus the correlated update rebuilt on every ping."""
    out: dict[str, float] = {}
    odom = np.array([speed_m, 0, 0, 0, 0, 0])
    valid = np.isfinite(ping).all(axis=1)
    for name, mm in (
        ("paper", GPMeasurementModel(raster, np.sqrt(Q_Z), beams_per_ping=B)),
        ("correlated", CorrelatedGPMeasurementModel(raster, np.sqrt(Q_Z), beams_per_ping=B)),
        ("correlated_rebuild_every_ping", CorrelatedGPMeasurementModel(raster, np.sqrt(Q_Z), beams_per_ping=B,
                                                                       refresh_m=0.0)),
    ):
        pf = ParticleFilter(OdometryMotionModel(), mm, FilterConfig(n_particles=J, gate_sigma=np.inf, respread_after=0),
                            seed=0)
        state = {"k": 0}

        def step(pf: ParticleFilter = pf) -> None:
            # Back to the start every 40 pings (60 m) so the cloud stays over the map.
            if state["k"] % 40 == 0:
                pf.reset(pose, [3.0, 3.0, 0.0, 0.0, 0.0, 0.02], seed=0)
            state["k"] += 1
            pf.step(odom, 1.0, ping, valid, pose[2:5])

        out[f"{name}_step_s"] = time_it(step, min_time)
    return out


def _headline(raster: Any, compiled: Any, svgp: SVGPMap, pose: np.ndarray, ping: np.ndarray, J: int, B: int,
              min_time: float) -> tuple[dict[str, float], float]:
    """Seconds per update / step at ``J`` particles x ``B`` beams, and the max weight gap to the reference."""
    res: dict[str, float] = {}
    for name, pred in (("raster", raster), ("compiled", compiled)):
        upd, step = ours(pred, pose, ping, J, B)
        res[f"{name}_update_s"] = time_it(upd, min_time)
        res[f"{name}_step_s"] = time_it(step, min_time)
    rng = np.random.default_rng(0)
    ref_parts = [RefParticle(pose + rng.normal(size=6) * [3, 3, 0, 0, 0, 0.02]) for _ in range(J)]
    res["reference_update_s"] = time_it(lambda: reference_update(ref_parts, ping, svgp), min_time, 2)

    # Sanity: our weights equal the reference's on the same particles through the exact predictor.
    pf = ParticleFilter(OdometryMotionModel(), GPMeasurementModel(svgp, np.sqrt(Q_Z), beams_per_ping=None),
                        FilterConfig(n_particles=J, ess_threshold=1e-9, gate_sigma=np.inf), seed=0)
    pf.reset(pose, np.zeros(6))
    pf._set(np.array([p.pose for p in ref_parts]))
    pf.update(ping, None)
    reference_update(ref_parts, ping, svgp)
    w_ref = np.array([p.w for p in ref_parts])
    weight_err = float(np.max(np.abs(pf.weights - w_ref)))

    print(f"\n{J} particles x {B} beams (seconds per update; updates/s; particle-beam likelihoods/s)")
    rows = [("ours raster", res["raster_update_s"]), ("ours compiled", res["compiled_update_s"]),
            ("ours raster, predict+update", res["raster_step_s"]),
            ("ours compiled, predict+update", res["compiled_step_s"]),
            ("reference (ROS-style loop + GPyTorch + scipy)", res["reference_update_s"])]
    for label, sec in rows:
        print(f"  {label:48s} {sec * 1e3:9.3f} ms {1 / sec:10.0f} /s {J * B / sec:12.3g} /s")
    print(f"  max |w_ours - w_reference| = {weight_err:.2e}")
    return res, weight_err


def _scaling(raster: Any, compiled: Any, pose: np.ndarray, sub: Callable[[int], np.ndarray], quick: bool,
             min_time: float) -> dict[str, dict[str, float]]:
    """Updates/s over particle counts (32 beams) and beam counts (100 particles)."""
    parts = [10, 100, 1000, 10000] if not quick else [10, 100, 1000]
    beams = [8, 32, 128, 256] if not quick else [8, 32, 256]
    scaling: dict[str, dict[str, float]] = {}
    print("\nscaling (updates/s)           " + "".join(f"{'raster':>12s}{'compiled':>12s}"))
    for Jx in parts:
        key = f"J{Jx}_B32"
        scaling[key] = {}
        for name, pred in (("raster", raster), ("compiled", compiled)):
            upd, _ = ours(pred, pose, sub(32), Jx, 32)
            scaling[key][name] = 1.0 / time_it(upd, min_time / 2, 2)
        print(f"  J={Jx:6d}, B=32              {scaling[key]['raster']:12.0f}{scaling[key]['compiled']:12.0f}")
    for Bx in beams:
        key = f"J100_B{Bx}"
        scaling[key] = {}
        for name, pred in (("raster", raster), ("compiled", compiled)):
            upd, _ = ours(pred, pose, sub(Bx), 100, Bx)
            scaling[key][name] = 1.0 / time_it(upd, min_time / 2, 2)
        print(f"  J=   100, B={Bx:<4d}            {scaling[key]['raster']:12.0f}{scaling[key]['compiled']:12.0f}")
    return scaling


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small map, short timings, fewer scaling points")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    q = args.quick
    min_time = 0.05 if q else 0.3

    t0 = time.perf_counter()
    terrain = make_terrain("default", 0, size_m=(300.0, 300.0)) if not q else make_terrain(
        "default", 0, size_m=(200.0, 200.0))
    n_ind = 200 if q else 500
    svgp = build_map(terrain, n_points=2000 if q else 5000, n_inducing=n_ind, steps=30 if q else 50)
    fit_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    raster = svgp.raster(resolution_m=1.0)
    raster_s = time.perf_counter() - t0
    compiled = svgp.compiled()
    x0, x1, y0, y1 = terrain.extent
    pose = np.array([(x0 + x1) / 2, (y0 + y1) / 2, float(terrain.height((x0 + x1) / 2, (y0 + y1) / 2)) + 20.0,
                     0.0, 0.0, 0.3])
    ping256 = make_ping(terrain, pose, 256)
    print(f"map: {n_ind} inducing points, fit {fit_s:.1f} s, raster {raster.shape} in {raster_s:.2f} s; "
          f"ping {int(np.isfinite(ping256).all(1).sum())}/256 valid beams")

    def sub(B: int) -> np.ndarray:
        return ping256[np.round(np.linspace(0, 255, B)).astype(int)]

    # Headline: 100 particles x 32 beams.
    J, B = 100, 32
    res, weight_err = _headline(raster, compiled, svgp, pose, sub(B), J, B, min_time)
    scaling = _scaling(raster, compiled, pose, sub, q, min_time)
    corr = correlated_rates(raster, pose, sub(B), J, B, min_time)
    ratio_corr = corr["paper_step_s"] / corr["correlated_step_s"]
    print(f"\n{J} particles x {B} beams, vehicle moving 1.5 m per ping (predict+update steps/s):")
    for k, v in corr.items():
        print(f"  raster, {k[:-7]:40s} {1 / v:10.0f} /s")
    print(f"  correlated / paper likelihood: {ratio_corr:.2f}x (goal >= 0.5x)")

    ups_raster = 1.0 / res["raster_update_s"]
    ratio_raster = res["reference_update_s"] / res["raster_update_s"]
    ratio_compiled = res["reference_update_s"] / res["compiled_update_s"]
    goals = {"raster_updates_per_s>=1000": ups_raster >= 1000.0, "raster_vs_reference>=100x": ratio_raster >= 100.0,
             "correlated_vs_paper_raster>=0.5x": ratio_corr >= 0.5}
    print(f"\nraster {ups_raster:.0f} updates/s ({ratio_raster:.0f}x reference), compiled "
          f"{1 / res['compiled_update_s']:.0f} updates/s ({ratio_compiled:.0f}x reference); goals: {goals}")
    out = {
        "benchmark": "bench_pf",
        "quick": q,
        "particles": J,
        "beams": B,
        "inducing_points": n_ind,
        "raster_updates_per_s": ups_raster,
        "compiled_updates_per_s": 1.0 / res["compiled_update_s"],
        "raster_steps_per_s": 1.0 / res["raster_step_s"],
        "compiled_steps_per_s": 1.0 / res["compiled_step_s"],
        "reference_updates_per_s": 1.0 / res["reference_update_s"],
        "raster_likelihoods_per_s": J * B * ups_raster,
        "compiled_likelihoods_per_s": J * B / res["compiled_update_s"],
        "reference_likelihoods_per_s": J * B / res["reference_update_s"],
        "ratio_raster_vs_reference": ratio_raster,
        "ratio_compiled_vs_reference": ratio_compiled,
        "max_weight_abs_diff_vs_reference": weight_err,
        "paper_raster_steps_per_s_moving": 1.0 / corr["paper_step_s"],
        "correlated_raster_steps_per_s_moving": 1.0 / corr["correlated_step_s"],
        "correlated_rebuild_every_ping_steps_per_s": 1.0 / corr["correlated_rebuild_every_ping_step_s"],
        "ratio_correlated_vs_paper_raster": ratio_corr,
        "scaling_updates_per_s": scaling,
        "goals_met": goals,
        "reference": "python loop over particle objects + one packed GPyTorch predictive + scipy multivariate_normal.pdf",
        "torch_threads": torch.get_num_threads(),
        "machine": platform.processor() or platform.machine(),
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
