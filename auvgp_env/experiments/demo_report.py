"""The demo's ``report.md``: what ran, a summary read off the numbers, both tables, figures, timings and
every parameter against the paper's, with each reduction stated."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from auvgp_env.experiments.demo_config import DemoResult
from auvgp_env.experiments.report import Report, markdown_table

__all__ = ["write_report"]

_PAPER = {
    "area": "≈1.4 km² real survey (Hugin AUV, EM2040 MBES)",
    "beams": "4.04 M beams (2.65 M training)",
    "num_inducing": "1000", "batch_size": "4000", "optimizer": "Adam, lr 0.1", "inducing_init": "random",
    "max_steps": "until the ExpMA criterion", "dtype": "float64 (GPU)",
    "seeds": "several DR corruptions per noise level", "noise": "0, 1e-3, 2e-3 rad/s",
    "particles": "60", "transect": "≈500 m", "pf_runs": "several",
}


def _param_rows(res: DemoResult) -> list[list[Any]]:
    c = res.config
    d = res.table1.rows[0]
    t2cfg = res.table2.config
    area = (f"{c.terrain_size_m[0]:g} × {c.terrain_size_m[1]:g} m" if c.terrain_size_m else "1000 × 1000 m")
    res_m = f"{c.terrain_resolution_m:g} m" if c.terrain_resolution_m else "2 m"
    pf = res.table2.settings
    tc = c.train_config(res.seed)
    stop = "ExpMA criterion, cap " if c.use_stopping else "fixed "
    return [
        ["terrain", f"embedded default (`make_terrain('default')`), {area} at {res_m}", _PAPER["area"]],
        ["MBES beams per ping", c.n_beams, "EM2040 full swath"],
        ["beams (training / unseen centre)", f"{int(d['n_train_beams'])} / {int(d['n_centre_beams'])}", _PAPER["beams"]],
        ["DR yaw-rate noise (rad/s)", f"{c.yaw_noise:g}", _PAPER["noise"]],
        ["largest DR drift over the survey (m)", f"{d['dr_drift_max_m']:.1f}", "not stated"],
        ["survey seeds (Table I rows)", f"1 (seed {res.seed})", _PAPER["seeds"]],
        ["inducing points S", c.num_inducing, _PAPER["num_inducing"]],
        ["minibatch m", c.batch_size, _PAPER["batch_size"]],
        ["optimiser", (f"NGD for q(u) (step {tc.ngd_lr:g}), Adam lr {tc.lr:g} for the rest" if c.optimizer == "ngd"
                       else f"Adam, lr {tc.lr:g}"), _PAPER["optimizer"]],
        ["inducing init", c.inducing_init, _PAPER["inducing_init"]],
        ["learning steps", f"{stop}{c.max_steps}", _PAPER["max_steps"]],
        ["training precision", c.dtype, _PAPER["dtype"]],
        ["evaluation grid", f"{c.grid} × {c.grid}", "100 × 100"],
        ["PF particles J", pf.particles, _PAPER["particles"]],
        ["PF beams per update", pf.beams_per_ping, "full swath"],
        ["PF measurement noise sqrt(Q_z) (m)", f"{pf.measurement_noise_std:g}"
         + (f" (tuned over {', '.join(sorted(res.table2.tuning, key=float))} m)" if res.table2.tuning else ""),
         "not stated"],
        ["PF map query", f"{pf.predictor} grid at {pf.raster_resolution:g} m", "exact SVGP on the GPU"],
        ["transect", f"{t2cfg['transect']['length_m']:.0f} m over the centre, {t2cfg['transect']['n_pings']} pings",
         _PAPER["transect"]],
        ["initial offset (m)", f"{c.init_offset_m:g}", "≈20"],
        ["filter seeds (Table II runs per method)", c.pf_seeds, _PAPER["pf_runs"]],
        ["environment steps", c.env_steps if res.envs else "skipped", "—"],
        ["RL: PPO training steps / test episodes", f"{c.rl.timesteps} / {c.rl.test_episodes}" if res.rl else "skipped",
         "— (not in the paper)"],
        ["torch threads", c.threads, "—"],
    ]


def _reductions(res: DemoResult) -> list[str]:
    c = res.config
    out = ["a simulated survey of the embedded default seabed replaces the real Hugin survey; "
           f"{c.n_beams} beams per ping instead of the EM2040's full swath, so far fewer training beams"]
    if c.terrain_size_m:
        out.append(f"a smaller area: {c.terrain_size_m[0]:g} × {c.terrain_size_m[1]:g} m instead of ≈1.4 km²")
    if c.num_inducing < 1000:
        out.append(f"S = {c.num_inducing} inducing points instead of 1000: the maps are smoother than the paper's")
    if c.batch_size < 4000:
        out.append(f"minibatch m = {c.batch_size} instead of 4000")
    if not c.use_stopping:
        out.append(f"a fixed {c.max_steps} learning steps instead of training to the ExpMA criterion "
                   "(the 'Learning steps' column therefore shows the cap, not a convergence count)")
    if c.optimizer != "adam":
        out.append("natural-gradient updates of q(u) (converge in far fewer steps) instead of Adam for every parameter")
    if c.inducing_init != "random":
        out.append(f"{c.inducing_init} initial inducing locations instead of random ones")
    if c.dtype != "float64":
        out.append(f"{c.dtype} training")
    out.append("one survey seed and one noise level (1e-3 rad/s) instead of several seeds at 0, 1e-3 and 2e-3 rad/s: "
               "no confidence intervals in Table I")
    if c.grid < 100:
        out.append(f"a {c.grid} × {c.grid} evaluation grid instead of 100 × 100")
    if c.particles != 60:
        out.append(f"{c.particles} particles instead of 60")
    length = float(res.table2.config["transect"]["length_m"])
    if length < 450.0:
        out.append(f"a {length:.0f} m transect (capped at 90 % of the centre's diagonal) instead of ≈500 m")
    out.append(f"{c.pf_seeds} filter seed(s) over one map pair in Table II; the PF queries a "
               f"{c.raster_resolution_m:g} m raster of the map instead of the exact SVGP predictive")
    return out


def _summary(res: DemoResult) -> list[str]:
    """Plain statements read off this run's numbers (one seed: no significance claimed)."""
    r = res.table1.rows[0]

    def better(a: float, b: float) -> str:
        return "UI" if b < a else ("DI" if a < b else "neither")

    lines = [
        f"Reconstruction RMSE: DR point cloud {r['recon_dr_pcl']:.2f} m, DI map {r['recon_di']:.2f} m, "
        f"UI map {r['recon_ui']:.2f} m.",
        f"Prediction RMSE (paper's definition, full-cloud minus reconstruction error, so it can be negative): "
        f"DI {r['pred_di']:.2f} m, UI {r['pred_ui']:.2f} m (lower: {better(r['pred_di'], r['pred_ui'])}).",
        f"RMSE against the true seabed over the unseen centre: DI {r['gt_centre_di']:.2f} m, "
        f"UI {r['gt_centre_ui']:.2f} m (lower: {better(r['gt_centre_di'], r['gt_centre_ui'])}).",
    ]
    t2 = res.table2
    dr = t2.stats("DR", "rmse_xyz")[0]
    di = t2.stats("DI SVGP-PF", "rmse_xyz")[0]
    ui = t2.stats("UI SVGP-PF", "rmse_xyz")[0]
    verdict = ("both filters beat DR" if di < dr and ui < dr else "only the UI filter beats DR" if ui < dr
               else "only the DI filter beats DR" if di < dr else "neither filter beats DR on these maps")
    lines.append(f"Localization RMSE_xyz over the unseen centre: DR {dr:.2f} m, DI SVGP-PF {di:.2f} m, "
                 f"UI SVGP-PF {ui:.2f} m: {verdict}.")
    if any(x["method"] == "PF on true seabed" for x in t2.runs):
        gt = t2.stats("PF on true seabed", "rmse_xyz")[0]
        lines.append(f"The same filter on the exact seabed reaches {gt:.2f} m: the gap between that and the SVGP-PF "
                     "rows is what the maps cost, the gap between it and 0 is the filter's own limit on this transect.")
    lines.append("One survey seed and few filter seeds: differences of this size are within run-to-run spread "
                 "unless the confidence intervals in Table II say otherwise; `auvgp table1`/`table2` run the full protocol.")
    return lines


def write_report(res: DemoResult, out: Path) -> None:
    """Write ``<out>/report.md``: both tables, the figures, the stage timings, every parameter and each reduction."""
    c = res.config
    rep = Report("auvgp demo: SVGP maps with uncertain inputs and SVGP-PF localization")
    b = rep.section("What ran")
    b.append(f"`{res.command}` (preset `{c.size}`) in {res.seconds:.1f} s wall. One survey of the embedded default terrain with DR drift "
             f"(yaw-rate noise {c.yaw_noise:g} rad/s) → uncertain inputs of every beam → a DI and a UI SVGP map on "
             "the outer (training) loops → Table I → SVGP-PF localization on both maps and dead reckoning over "
             "straight transects across the unseen centre → Table II"
             + (" → a few steps of each Gymnasium environment" if res.envs else "")
             + (" → PPO on FilterTuning-v1 against its baselines on held-out test episodes." if res.rl else "."))
    b = rep.section("Summary")
    b.append("\n".join(f"- {line}" for line in _summary(res)))
    b = rep.section("Stage timings")
    b.append(markdown_table(["stage", "wall time (s)"], [[k, v] for k, v in res.timings.items()]
                            + [["total (`run_demo`, before writing this report)", res.seconds]], digits=1))
    b = rep.section("Table I: map reconstruction and prediction")
    b.append(res.table1.to_markdown())
    b.append("Reconstruction RMSE: consistency error against the ground-truth point cloud of the training beams; "
             "prediction RMSE: against the full GT point cloud minus the reconstruction error (the paper's "
             "definition). Tr(K_ss): prior kernel trace over the inducing points.")
    b.append(Report.image(res.files["fig_maps"], out, "a) ground truth, b) DR point cloud of the training beams, "
                          "c) UI posterior mean, d) consistency error of the UI map (paper Fig. 3)"))
    b.append(Report.image(res.files["fig_means"], out, "true seabed, DI and UI posterior means, consistency errors "
                          "of both maps"))
    b.append(Report.image(res.files["fig_variance"], out, "DI and UI posterior variance (paper Fig. 4; dashed: the "
                          "unseen centre)"))
    b = rep.section("Table II: localization over the unseen centre")
    b.append(res.table2.to_markdown())
    if res.table2.tuning:
        b.append("Measurement-noise tuning (mean RMSE_xyz over DI and UI on a separate seed, m): "
                 + ", ".join(f"{k} m → {v:.3f}" for k, v in res.table2.tuning.items()))
    b.append(Report.image(res.files["trajectory.png"], out, "GT (black), DR (red), SVGP-PF (green) and final PF 2σ "
                          "ellipse (blue) over the DI and UI map means (paper Fig. 6)"))
    if res.envs:
        b = rep.section("Gymnasium environments")
        b.append(markdown_table(
            ["environment", "baseline agent", "steps", "end", "return", "final position error (m)",
             "final DR position error (m)", "wall (s)"],
            [[r["env"], r["agent"], r["steps"], r["end"], r["return"], r["final_position_error_m"],
              r["final_dr_position_error_m"], r["seconds"]] for r in res.envs], digits=2))
        b.append("All three run on the demo's own UI map (`map_path`); rewards are minus the pose error "
                 "(m, heading weighted 10 m/rad). FilterTuning reports no DR error (nan).")
        b.append(Report.image(res.files["fig_envs"], out, "last rendered frame of each environment"))
    if res.rl is not None:
        b = rep.section("RL: PPO on FilterTuning-v1 against the baselines (test split)")
        b.append(res.rl.table.rstrip("\n"))
        b.append("The bundled UI map (`maps='ui'`, the default seabed's full 1 km², seed 0), not the demo's own: the "
                 "runner's splits set `map_path` themselves and refuse it in the env kwargs. Files under `rl/`: the "
                 f"hyperparameters (`ppo.yml`), the run (`run/`), every episode and the full tables (`eval/`). "
                 f"Training took {res.rl.timings['train']:.1f} s, the baselines' search and the test episodes "
                 f"{res.rl.timings['evaluate']:.1f} s.")
    b = rep.section("Parameters (this run vs the paper)")
    b.append(markdown_table(["setting", "this run", "paper"], _param_rows(res), align_right=[False, False, False]))
    b = rep.section("Reductions against the paper")
    b.append("\n".join(f"- {r}" for r in _reductions(res)))
    fb = [k.upper() for k in ("di", "ui") if res.table1.rows[0].get(f"fallback_{k}", 0.0)]
    if fb:
        b.append(f"The float32 training of the {' and '.join(fb)} map broke down numerically and was redone in "
                 "float64 (`maps.train.train_map`'s documented fallback).")
    if res.numerical_warnings:
        b.append(f"GPyTorch rounded tiny negative predictive variances up to 1e-6 in {res.numerical_warnings} "
                 "call(s) (`NumericalWarning`, counted here instead of printed).")
    b = rep.section("Files")
    b.append("\n".join(f"- `{Path(os.path.relpath(Path(p).resolve(), out.resolve())).as_posix()}`"
                       for p in list(res.files.values()) + [out / "report.md"]))
    b.append(f"Reproduce Table II from these maps: `auvgp table2 --from {out} --out {out}/table2_again`.")
    rep.save(out / "report.md")
