"""Benchmark of the sigma-point uncertainty propagation (auvgp_env.uncertainty.sigma_points), side by side with the
straightforward per-beam reference (the way the paper's original ROS node did it: for each beam build Xi,
Cholesky, 19 sigma points, exp map, transform, mean/cov), on the same beams, checking both agree.

Also (``--se3``, on by default) the SE(3) library decision: pypose vs the closed-form numpy maps in
auvgp_env.sim.se3, speed and accuracy in float64 at the batch sizes the propagation uses; and (``--figure``)
the noise sweep of the unscented transform against brute-force Monte Carlo written to
docs/figures/unscented_vs_mc.png.

Usage: python benchmarks/bench_propagate.py [--quick] [--no-se3] [--figure]
The last line printed is one JSON object with the figures and ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

# Single-threaded BLAS: the machine is shared, and CPU-time figures are only meaningful per thread.
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from auvgp_env.sim.geometry import pose_to_matrix, rotation_matrix  # noqa: E402
from auvgp_env.sim.se3 import hat, se3_exp, se3_log  # noqa: E402
from auvgp_env.uncertainty import ekf  # noqa: E402
from auvgp_env.uncertainty import sigma_points as U  # noqa: E402
from auvgp_env.uncertainty.inputs import sigma_xy  # noqa: E402

MOUNT_XYZ = (0.8, 0.0, -0.3)
MOUNT_RPY = (0.0, 0.0, 0.0)
RANGE_STD = 0.05  # m
ANGULAR_STD = float(np.deg2rad(0.1))  # rad


def synthetic_survey(T: int, B: int, seed: int = 0):
    """A survey leg with yaw-rate noise 1e-3 rad/s: DR poses, odometry, times, flat-seabed beams (sensor frame)."""
    rng = np.random.default_rng(seed)
    t = np.arange(T, dtype=float)
    odom = np.zeros((T, 6))
    odom[1:, 0] = 1.5
    odom[1:, 5] = 0.01 * np.sin(t[1:] / 200.0) + 1e-3 * rng.standard_normal(T - 1)
    poses = np.empty((T, 6))
    poses[0] = [300.0, -200.0, -20.0, 0.0, 0.0, 0.7]
    for k in range(1, T):  # tiny T-step loop only to make the data; not timed
        poses[k] = ekf.motion_model(poses[k - 1], odom[k], 1.0)
    th = np.radians(np.linspace(-60.0, 60.0, B))
    r = (20.0 + 3.0 * rng.standard_normal((T, B))) / np.cos(th)
    beams = np.stack([0.2 * rng.standard_normal((T, B)), r * np.sin(th), -r * np.cos(th)], axis=-1)
    valid = rng.random((T, B)) > 0.02
    beams[~valid] = np.nan
    return t, odom, poses, beams, valid


def reference_one_beam(pose, W_t, beam_sensor, kappa=0.0):
    """The per-beam reference: Xi, Cholesky, 19 sigma points, exp map, MBES model, mean and covariance."""
    R_m = rotation_matrix(*MOUNT_RPY)
    e = R_m @ beam_sensor + np.asarray(MOUNT_XYZ)
    Om = U.beam_noise_covariance(beam_sensor[None], MOUNT_RPY, RANGE_STD, ANGULAR_STD)[0]
    Xi = np.zeros((9, 9))
    Xi[:6, :6] = W_t
    Xi[6:, 6:] = Om
    C = np.linalg.cholesky(Xi)
    L = 9
    s = np.sqrt(L + kappa)
    T = pose_to_matrix(pose)
    pts = np.empty((2 * L + 1, 3))
    for i in range(2 * L + 1):
        if i == 0:
            lam = np.zeros(9)
        elif i <= L:
            lam = s * C[:, i - 1]
        else:
            lam = -s * C[:, i - L - 1]
        T_i = se3_exp(lam[:6]) @ T
        e_i = np.append(e + lam[6:], 1.0)
        pts[i] = (T_i @ e_i)[:3]
    w0, w = kappa / (L + kappa), 0.5 / (L + kappa)
    mean = w0 * pts[0] + w * pts[1:].sum(axis=0)
    d = pts - mean
    cov = w0 * np.outer(d[0], d[0]) + w * d[1:].T @ d[1:]
    return mean, cov


def bench_propagation(quick: bool) -> dict:
    T, B = (600, 256) if quick else (4000, 256)
    n_ref_pings = 2 if quick else 6
    t, odom, poses, beams, valid = synthetic_survey(T, B)
    t0 = time.perf_counter()
    W = ekf.ekf_dr_covariance(poses, odom, t, ekf.odometry_noise_covariance(1e-3), P0=np.full(6, 1e-6))
    ekf_s = time.perf_counter() - t0

    kw = dict(range_std=RANGE_STD, angular_std=ANGULAR_STD, mount_xyz=MOUNT_XYZ, mount_rpy=MOUNT_RPY)
    U.propagate_beams(poses[:50], W[:50], beams[:50], valid[:50], **kw)  # warm-up
    best = best_cpu = np.inf
    for _ in range(2 if quick else 3):
        t0, c0 = time.perf_counter(), time.process_time()
        ui = U.propagate_beams(poses, W, beams, valid, **kw)
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    n = len(ui)
    batched_bps = n / best

    sel = ui.ping_index < n_ref_pings
    t0, c0 = time.perf_counter(), time.process_time()
    ref = [reference_one_beam(poses[p], W[p], beams[p, b]) for p, b in zip(ui.ping_index[sel], ui.beam_index[sel])]
    ref_s = time.perf_counter() - t0
    ref_cpu = time.process_time() - c0
    ref_mean = np.array([m for m, _ in ref])
    ref_cov = np.array([c for _, c in ref])
    ref_bps = len(ref) / ref_s
    d_mean = float(np.abs(ref_mean - ui.mean[sel]).max())
    d_cov = float((np.linalg.norm(ref_cov - ui.cov[sel], axis=(1, 2)) / np.linalg.norm(ref_cov, axis=(1, 2))).max())
    # The reference subtracts ~500 m coordinates, so it carries ~1e-13 m of rounding; 1e-8 is generous.
    np.testing.assert_allclose(ui.mean[sel], ref_mean, rtol=0, atol=1e-8)
    np.testing.assert_allclose(ui.cov[sel], ref_cov, rtol=1e-8, atol=1e-12)

    # Generic 9x9 path on a subset, for the record.
    Tg = max(1, min(T, 40000 // B))
    t0 = time.perf_counter()
    gen = U.propagate_beams(poses[:Tg], W[:Tg], beams[:Tg], valid[:Tg], method="generic", **kw)
    generic_bps = len(gen) / (time.perf_counter() - t0)

    print(f"propagation: {n} beams ({T} pings x {B}), EKF {ekf_s * 1e3:.1f} ms for {T} pings")
    print(f"  batched (fast path)   : {batched_bps:12,.0f} beams/s  ({best:.3f} s)")
    print(f"  batched (generic 9x9) : {generic_bps:12,.0f} beams/s")
    print(f"  per-beam reference    : {ref_bps:12,.0f} beams/s  ({len(ref)} beams)")
    print(f"  ratio fast/reference  : {batched_bps / ref_bps:12,.0f} x")
    print(f"  per CPU second (robust to other jobs on a shared machine): batched {n / best_cpu:,.0f} beams/s, "
          f"reference {len(ref) / ref_cpu:,.0f} beams/s, ratio {(n / best_cpu) / (len(ref) / ref_cpu):,.0f} x")
    print(f"  agreement on {len(ref)} beams: max |d mean| = {d_mean:.2e} m, max rel |d cov|_F = {d_cov:.2e}")
    print(f"  mean sigma_xy {ui.stats['mean_sigma_xy']:.3f} m, max {ui.stats['max_sigma_xy']:.3f} m")
    return {
        "n_beams": n,
        "batched_beams_per_s": batched_bps,
        "generic_beams_per_s": generic_bps,
        "reference_beams_per_s": ref_bps,
        "ratio_vs_reference": batched_bps / ref_bps,
        "batched_beams_per_cpu_s": n / best_cpu,
        "reference_beams_per_cpu_s": len(ref) / ref_cpu,
        "ratio_vs_reference_cpu": (n / best_cpu) / (len(ref) / ref_cpu),
        "n_reference_beams": len(ref),
        "max_abs_diff_mean_m": d_mean,
        "max_rel_diff_cov": d_cov,
        "ekf_seconds": ekf_s,
        "goal_1M_beams_per_s": bool(batched_bps >= 1e6),
        "goal_1M_beams_per_cpu_s": bool(n / best_cpu >= 1e6),
        "goal_300x": bool(batched_bps / ref_bps >= 300),
    }


def _time(fn, repeat=3):
    """Best CPU time (s) of ``fn`` over ``repeat`` calls; both libraries run single-threaded, and CPU
    time is robust to the other jobs of a shared machine."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def bench_se3(quick: bool) -> dict:
    """pypose vs closed-form numpy: exp/log speed (float64, CPU) and accuracy against scipy.linalg.expm."""
    import scipy.linalg

    out: dict = {}
    try:
        import pypose as pp
        import torch
    except ImportError:  # pragma: no cover
        print("se3: pypose not installed, comparison skipped")
        return {"pypose": "not installed"}
    torch.set_num_threads(1)  # fair against single-threaded numpy on a shared machine
    rng = np.random.default_rng(0)
    # Accuracy: 2000 twists (angles up to 3 rad, a third of them tiny), float64 both.
    n_acc = 2000
    xi = np.c_[rng.normal(size=(n_acc, 3)) * 100.0, rng.normal(size=(n_acc, 3)) * 0.8]
    xi[: n_acc // 3, 3:] *= 1e-6
    ref = np.stack([scipy.linalg.expm(hat(x)) for x in xi])
    ours = se3_exp(xi)
    theirs = pp.se3(torch.from_numpy(xi)).Exp().matrix().numpy()
    ok = np.linalg.norm(xi[:, 3:], axis=1) < np.pi - 1e-3
    out["exp_max_err_numpy"] = float(np.abs(ours - ref).max())
    out["exp_max_err_pypose"] = float(np.abs(theirs - ref).max())
    out["log_max_err_numpy"] = float(np.abs(se3_log(ref[ok]) - xi[ok]).max())
    pp_log = pp.mat2SE3(torch.from_numpy(ref[ok]), check=False).Log().tensor().numpy()
    out["log_max_err_pypose"] = float(np.abs(pp_log - xi[ok]).max())
    print("se3 accuracy vs scipy.linalg.expm (float64, 2000 twists, |t| ~ 100 m):")
    print(f"  exp: numpy {out['exp_max_err_numpy']:.1e}  pypose {out['exp_max_err_pypose']:.1e}   (max abs entry error)")
    print(f"  log: numpy {out['log_max_err_numpy']:.1e}  pypose {out['log_max_err_pypose']:.1e}   (max abs twist error)")
    sizes = {"per-ping pose points (12 x 4000 pings)": 48_000, "generic path chunk (18 x 4096 beams)": 73_728}
    if not quick:
        sizes["large (1M twists)"] = 1_000_000
    for label, n in sizes.items():
        x = np.c_[rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) * 0.01]
        xt = torch.from_numpy(x)
        t_np = _time(lambda: se3_exp(x))
        # pypose returns [t, q]; the propagation needs matrices, so .matrix() is part of the cost.
        t_pp = _time(lambda: pp.se3(xt).Exp().matrix().numpy())
        Tm = se3_exp(x)
        Tt = torch.from_numpy(Tm)
        t_np_log = _time(lambda: se3_log(Tm))
        t_pp_log = _time(lambda: pp.mat2SE3(Tt, check=False).Log().tensor().numpy())
        print(f"  {label} (per CPU-second): exp numpy {n / t_np / 1e6:.2f} M/s, pypose {n / t_pp / 1e6:.2f} M/s; "
              f"log numpy {n / t_np_log / 1e6:.2f} M/s, pypose {n / t_pp_log / 1e6:.2f} M/s")
        out[f"exp_per_s_numpy_{n}"] = n / t_np
        out[f"exp_per_s_pypose_{n}"] = n / t_pp
        out[f"log_per_s_numpy_{n}"] = n / t_np_log
        out[f"log_per_s_pypose_{n}"] = n / t_pp_log
    return out


def _sweep_rows(pose, e_sensor, base_sd, scales, n_samples, seed0):
    e_base = rotation_matrix(*MOUNT_RPY) @ e_sensor + np.asarray(MOUNT_XYZ)
    Om = U.beam_noise_covariance(e_sensor[None], MOUNT_RPY, RANGE_STD, ANGULAR_STD)
    J = ekf.euler_to_twist_jacobian(pose[0])
    R = rotation_matrix(pose[0, 3], pose[0, 4], pose[0, 5])
    p0 = R @ e_base + pose[0, :3]
    rows = []
    for k, sc in enumerate(scales):
        sd = base_sd * sc
        W = J @ np.diag(sd**2) @ J.T
        W = 0.5 * (W + W.T)
        Xi = np.zeros((1, 9, 9))
        Xi[0, :6, :6] = W
        Xi[0, 6:, 6:] = Om[0]
        ui = U.propagate_beams(pose, W[None], e_sensor[None, None], Omega=Om[None], mount_xyz=MOUNT_XYZ, mount_rpy=MOUNT_RPY)
        m, c = U.monte_carlo_moments(pose, Xi, e_base[None], n_samples, rng=seed0 + k)
        # first-order (EKF-style) linearisation: dp = [I, -p^] xi + R zeta
        Jp = np.zeros((3, 9))
        Jp[:, :3] = np.eye(3)
        Jp[:, 3:6] = -np.array([[0, -p0[2], p0[1]], [p0[2], 0, -p0[0]], [-p0[1], p0[0], 0]])
        Jp[:, 6:] = R
        c_lin = Jp @ Xi[0] @ Jp.T
        fro = np.linalg.norm(c[0])
        rows.append({
            "yaw_std_rad": float(sd[5]),
            "pos_std_m": float(sd[0]),
            "mc_sigma_xy_m": float(sigma_xy(c)[0]),
            "ut_cov_rel_err": float(np.linalg.norm(ui.cov[0] - c[0]) / fro),
            "lin_cov_rel_err": float(np.linalg.norm(c_lin - c[0]) / fro),
            "ut_mean_err_m": float(np.linalg.norm(ui.mean[0] - m[0])),
            "lin_mean_err_m": float(np.linalg.norm(p0 - m[0])),
        })
    return rows


def noise_sweep(path: str, n_samples: int = 200_000) -> dict:
    """UT vs MC vs first-order linearisation as the pose noise grows; writes the figure.

    Two sweeps on one beam (40 m range, 45 deg to port, vehicle 360 m from the map origin):
    (a) position and attitude noise grown together (position std = 200 x yaw std, roll/pitch std =
    yaw std / 5), like DR drift; (b) attitude noise only (position std fixed at 0.1 m), which isolates
    the rotational nonlinearity.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pose = np.array([[300.0, -200.0, -20.0, 0.02, -0.01, 0.7]])
    th = np.radians(45.0)
    e_sensor = np.array([0.0, 40.0 * np.sin(th), -40.0 * np.cos(th)])
    scales = np.logspace(-1, 2, 13)
    sweeps = {
        "drift (position std = 200 x yaw std)": _sweep_rows(
            pose, e_sensor, np.array([1.0, 1.0, 0.05, 1e-3, 1e-3, 5e-3]), scales, n_samples, 0),
    }
    rows_att = []  # attitude grows, position std stays 0.1 m
    for k, sc in enumerate(scales):
        sd = np.array([0.1, 0.1, 0.05, 1e-3 * sc, 1e-3 * sc, 5e-3 * sc])
        rows_att += _sweep_rows(pose, e_sensor, sd, [1.0], n_samples, 100 + k)
    sweeps["attitude only (position std 0.1 m)"] = rows_att
    mc_floor = np.sqrt(2.0 / n_samples)
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for r_i, (name, rows) in enumerate(sweeps.items()):
        ys = [r["yaw_std_rad"] for r in rows]
        ax = axes[r_i, 0]
        ax.loglog(ys, [r["ut_cov_rel_err"] for r in rows], "o-", label="unscented (paper, kappa=0)")
        ax.loglog(ys, [r["lin_cov_rel_err"] for r in rows], "s--", label="first-order linearisation")
        ax.axhline(0.05, color="k", lw=0.8, ls=":", label="5 % test bound")
        ax.axhline(mc_floor, color="grey", lw=0.8, ls="-.", label=f"MC noise ~sqrt(2/n), n={n_samples:,}")
        ax.set_xlabel("yaw std of the DR pose (rad)")
        ax.set_ylabel("rel. Frobenius error of Sigma vs MC (-)")
        ax.set_title(f"covariance, {name}", fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
        ax = axes[r_i, 1]
        ax.loglog(ys, [max(r["ut_mean_err_m"], 1e-8) for r in rows], "o-", label="unscented mean")
        ax.loglog(ys, [max(r["lin_mean_err_m"], 1e-8) for r in rows], "s--", label="DR point T(r) e (first order)")
        ax.axhline(1e-3, color="k", lw=0.8, ls=":", label="1 mm test bound")
        ax.set_xlabel("yaw std of the DR pose (rad)")
        ax.set_ylabel("|mean - MC mean| (m)")
        ax.set_title(f"mean, {name}", fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle("Sigma-point propagation vs brute-force Monte Carlo (one beam: 40 m range, 45 deg to port)")
    fig.tight_layout()
    os.makedirs(os.path.dirname(path), exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"noise sweep (MC n={n_samples:,} antithetic; figure {path}):")
    for name, rows in sweeps.items():
        print(f"  {name}")
        print("  yaw std (rad)  pos std (m)  MC sigma_xy (m)  UT cov err  lin cov err  UT mean err (m)  DR-point mean err (m)")
        for r in rows:
            print(f"  {r['yaw_std_rad']:12.2e}  {r['pos_std_m']:10.2f}  {r['mc_sigma_xy_m']:14.3f}  {r['ut_cov_rel_err']:10.4f}"
                  f"  {r['lin_cov_rel_err']:11.4f}  {r['ut_mean_err_m']:15.2e}  {r['lin_mean_err_m']:15.2e}")
    return {"sweeps": sweeps, "mc_noise_floor": mc_floor}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small run (~10 s)")
    ap.add_argument("--no-se3", action="store_true", help="skip the pypose vs numpy SE(3) comparison")
    ap.add_argument("--figure", action="store_true", help="run the noise sweep and write docs/figures/unscented_vs_mc.png")
    args = ap.parse_args(argv)
    result = {"benchmark": "propagate", "reference": "per-beam numpy loop (Xi, Cholesky, 19 sigma points, exp map)"}
    result.update(bench_propagation(args.quick))
    if not args.no_se3:
        result["se3"] = bench_se3(args.quick)
    if args.figure:
        root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
        result["noise_sweep"] = noise_sweep(os.path.join(root, "docs", "figures", "unscented_vs_mc.png"))
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
