"""``auvgp demo`` (``make demo``): the whole method, end to end, on the embedded default terrain.

Stages, each printed with its wall time (and a progress bar where one helps):

1. terrain: ``make_terrain("default")`` (through ``auvgp_env.experiments.survey.build_terrain``);
2. survey + uncertain inputs: the paper's lawnmower survey (outer loops = training, centre =
   unseen) with DR yaw-rate noise 1e-3 rad/s, then the EKF + sigma-point propagation of every
   beam (``auvgp_env.experiments.survey.simulate_survey_data``);
3. maps: a DI and a UI SVGP map on the training beams (``auvgp_env.experiments.table1.train_pair``), saved
   under ``<out>/maps`` with the names ``auvgp table1`` uses;
4. Table I: reconstruction/prediction consistency errors, steps, Tr(K_ss)
   (``auvgp_env.experiments.table1.evaluate_pair``, ``auvgp_env.experiments.table1_result.Table1Result``)
   and the map figures;
5. Table II: the SVGP-PF on both maps and dead reckoning over straight transects across the
   unseen centre (``auvgp_env.experiments.table2.table2`` reading the maps of stage 3) and the track figure;
6. environments: a few steps of each Gymnasium environment on the demo's own UI map with its
   baseline agent (SVGP-PF through ``EstimateToAction``, ``FilterTuningEnv.baseline_action``,
   ``ActiveLocalizationEnv.straight_action``; ``auvgp_env.experiments.demo_envs``);
7. RL: PPO trained on ``FilterTuning-v1`` for a small budget with the RL runner and evaluated
   against its baselines on held-out test episodes, paired (``auvgp_env.experiments.demo_rl``;
   the bundled UI map, as the runner's splits set the map themselves);
8. ``<out>/report.md`` with the tables, the figures, the stage timings and every parameter,
   with each reduction against the paper stated (``auvgp_env.experiments.demo_report``).

Sizes: ``tiny`` (seconds; the test), ``small`` (default; a few minutes on two cores),
``full`` (the paper's training settings; long on a CPU). ``--inducing/--steps/--beams``
override the preset (``auvgp_env.experiments.demo_config``).
"""


from __future__ import annotations

import argparse
import contextlib
import shlex
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import torch
from gpytorch.utils.warnings import NumericalWarning

from auvgp_env.experiments.demo_config import PRESETS, DemoConfig, DemoResult, preset
from auvgp_env.experiments.demo_envs import run_envs, save_terrain_npz
from auvgp_env.experiments.demo_figures import env_frames_figure, means_figure
from auvgp_env.experiments.demo_report import write_report
from auvgp_env.experiments.demo_rl import ENV_ID as RL_ENV_ID
from auvgp_env.experiments.demo_rl import run_rl_stage
from auvgp_env.experiments.figures import table1_figures
from auvgp_env.experiments.report import markdown_table
from auvgp_env.experiments.survey import SurveyData, SurveyOptions, build_terrain, simulate_survey_data
from auvgp_env.experiments.table1 import evaluate_pair, map_filename, train_pair
from auvgp_env.experiments.table1_result import Table1Result
from auvgp_env.experiments.table2 import Table2Result, table2
from auvgp_env.fileio import ensure_output_dir
from auvgp_env.sim.terrain import Terrain
from maps.svgp_map import SVGPMap

__all__ = ["run_demo", "add_cli_arguments", "config_from_args", "cli_main"]


class _Stages:
    """Times named stages and prints one line per stage (start and end)."""

    def __init__(self, log: Callable[[str], None], total: int) -> None:
        self.log = log
        self.total = total
        self.timings: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        i = len(self.timings) + 1
        self.log(f"[demo] {i}/{self.total} {name} ...")
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dt = time.perf_counter() - t0
            self.timings[name] = dt
            self.log(f"[demo] {i}/{self.total} {name}: {dt:.1f} s")


def run_demo(config: DemoConfig | None = None, out_dir: str | Path = "demo_out", seed: int = 0, envs: bool = True,
             progress: bool = True, log: Callable[[str], None] | None = None,
             command: str | None = None, rl: bool = True) -> DemoResult:
    """Run the demo (module docstring) and write ``<out_dir>/report.md`` with tables and figures.

    Args:
        config: settings (default the ``small`` preset).
        out_dir: output folder (created; files of an earlier run with the same names are replaced).
        seed: seeds the survey's DR/sonar noise, both maps' training, the first filter seed
            (seeds ``seed … seed + pf_seeds − 1``) and the environments' resets.
        envs: run the Gymnasium stages (the environments, and RL unless ``rl`` is False).
        progress: tqdm progress bars (training steps, environment steps).
        log: where stage lines go (default: print to stdout, flushed).
        command: the command line quoted in the report (default: a ``run_demo(...)`` call).
        rl: run the RL stage (PPO against the baselines; also needs ``envs`` and ``config.rl.timesteps`` > 0).
    """
    cfg = config if config is not None else PRESETS["small"]
    cfg.validate()
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    say = log if log is not None else (lambda s: print(s, flush=True))
    # The demo's own folder (its parent must exist); a rerun replaces the demo's files in it, each atomically.
    out = ensure_output_dir(out_dir)
    t_start = time.perf_counter()
    do_envs = bool(envs) and cfg.env_steps > 0
    do_rl = bool(envs) and bool(rl) and cfg.rl.timesteps > 0
    stage = _Stages(say, 5 + int(do_envs) + int(do_rl))
    threads = torch.get_num_threads()
    torch.set_num_threads(int(cfg.threads))
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")  # every occurrence, so the count below is a true count
            res = _pipeline(cfg, out, seed, do_envs, progress, say, stage)
            if do_rl:
                with stage(f"RL: PPO on {RL_ENV_ID.split('/')[1]} ({cfg.rl.timesteps} steps) vs baselines on "
                           f"{cfg.rl.test_episodes} test episodes (bundled UI map)"):
                    res.rl = run_rl_stage(cfg.rl, seed, out, say, threads=cfg.threads)
                res.files.update(res.rl.files)
                res.timings = dict(stage.timings)
    finally:
        torch.set_num_threads(threads)
    # GPyTorch's rounding of tiny negative variances is counted; anything else is shown once.
    shown: set[tuple[Any, ...]] = set()
    for w in caught:
        if issubclass(w.category, NumericalWarning):
            res.numerical_warnings += 1
            continue
        key = (w.category, str(w.message), w.filename, w.lineno)
        if key not in shown:
            shown.add(key)
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    res.command = command if command is not None else f"run_demo(size={cfg.size!r}, seed={seed})"
    t0 = time.perf_counter()
    res.seconds = t0 - t_start
    write_report(res, out)
    res.files["report.md"] = out / "report.md"
    res.report = out / "report.md"
    say(f"[demo] wrote {res.report} in {time.perf_counter() - t0:.1f} s")
    res.seconds = time.perf_counter() - t_start
    return res


def _train_maps(cfg: DemoConfig, data: SurveyData, seed: int, out: Path, files: dict[str, Path], progress: bool,
                say: Callable[[str], None]) -> tuple[SVGPMap, SVGPMap, dict[str, dict[str, dict[str, str]]]]:
    """Stage 3: the DI and UI maps, saved under ``<out>/maps`` with ``auvgp table1``'s names → (di, ui, map_files)."""
    di, ui = train_pair(data, cfg.train_config(seed), progress=progress)
    (out / "maps").mkdir(exist_ok=True)
    map_files: dict[str, dict[str, dict[str, str]]] = {}
    for kind, m in (("di", di), ("ui", ui)):
        p = out / "maps" / map_filename(kind, cfg.yaw_noise, seed)
        m.save(p)
        files[f"{kind}_map"] = p
        map_files[kind] = {f"{cfg.yaw_noise:g}": {str(seed): str(p.relative_to(out))}}
    say(f"       DI {di.metadata.get('steps')} steps in {di.metadata.get('wall_s', float('nan')):.1f} s, "
        f"UI {ui.metadata.get('steps')} steps in {ui.metadata.get('wall_s', float('nan')):.1f} s")
    return di, ui, map_files


def _table1(cfg: DemoConfig, opts: SurveyOptions, data: SurveyData, terrain: Terrain, maps: tuple[SVGPMap, SVGPMap],
            map_files: dict[str, dict[str, dict[str, str]]], seed: int, out: Path, files: dict[str, Path],
            seconds: float) -> Table1Result:
    """Stage 4: evaluate both maps, draw the map figures and write Table I as ``auvgp table1`` would."""
    row, grids = evaluate_pair(data, terrain, maps[0], maps[1], grid=int(cfg.grid), seed=seed)
    row = {"yaw_noise": float(cfg.yaw_noise), "seed": float(seed), **row}
    tag = f"yaw{cfg.yaw_noise:g}_seed{seed}"
    figs = table1_figures(data, grids, out, tag=tag)
    files["fig_maps"], files["fig_variance"] = figs[0], figs[1]
    files["fig_means"] = means_figure(grids, data.extent, data.centre_extent, out / f"means_{tag}.png")
    t1 = Table1Result(
        rows=[row], yaw_noises=[float(cfg.yaw_noise)],
        config={"survey": opts.to_dict(),
                "train": {k: v for k, v in asdict(cfg.train_config(seed)).items() if k not in ("mode", "seed")},
                "train_seed": "= survey seed", "grid": int(cfg.grid), "seeds": [seed],
                "extent": list(data.extent), "centre_extent": list(data.centre_extent),
                "figures": [str(p) for p in figs], "made_by": "auvgp demo"},
        map_files=map_files, seconds=seconds,
    )
    for p in t1.save(out):
        files[p.name] = p
    return t1


def _table2(cfg: DemoConfig, seed: int, out: Path, files: dict[str, Path], progress: bool) -> Table2Result:
    """Stage 5: Table II on the maps and the geometry just written, exactly as ``auvgp table2 --from <out>`` would."""
    tune = tuple(float(q) for q in cfg.measurement_noise) if len(cfg.measurement_noise) > 1 else ()
    t2 = table2(from_dir=out, map_seeds=[seed], pf_seeds=list(range(seed, seed + int(cfg.pf_seeds))),
                yaw_noise=float(cfg.yaw_noise), length_m=float(cfg.transect_length_m),
                init_offset=float(cfg.init_offset_m), settings=cfg.pf_settings(), tune_measurement_noise=tune,
                out_dir=out, figures=True, progress=progress)
    for name in ("table2.md", "table2.csv", "table2.json", "trajectory.png"):
        files[name] = out / name
    return t2


def _envs(cfg: DemoConfig, seed: int, terrain: Terrain, out: Path, files: dict[str, Path], measurement_noise: float,
          progress: bool, say: Callable[[str], None]) -> list[dict[str, Any]]:
    """Stage 6: the environments on the demo's UI map (and its terrain) → one row per environment."""
    if cfg.terrain_size_m is None and cfg.terrain_resolution_m is None:
        terrain_arg = "default"
    else:  # a resized default terrain has no name the envs know: hand them the grid itself
        terrain_arg = str(save_terrain_npz(terrain, out / "terrain.npz").resolve())
        files["terrain.npz"] = Path(terrain_arg)
    env_rows, frames = run_envs(cfg, seed, files["ui_map"].resolve(), terrain_arg, measurement_noise, progress)
    for r in env_rows:
        say(f"       {r['env']}: {r['steps']} steps, return {r['return']:.1f}, final position error "
            f"{r['final_position_error_m']:.1f} m ({r['seconds']:.1f} s)")
    files["fig_envs"] = env_frames_figure(frames, out / "environments.png")
    return env_rows


def _pipeline(cfg: DemoConfig, out: Path, seed: int, do_envs: bool, progress: bool, say: Callable[[str], None],
              stage: _Stages) -> DemoResult:
    """Stages 1-6 (see the module docstring); the report is written by the caller."""
    opts = cfg.survey()
    files: dict[str, Path] = {}
    with stage("terrain (embedded default seabed)"):
        terrain = build_terrain(opts)
        say(f"       {terrain.name}: extent {tuple(round(v, 1) for v in terrain.extent)} m, grid {terrain.shape}, "
            f"depth {terrain.depth_range[0]:.1f} … {terrain.depth_range[1]:.1f} m")
    with stage(f"simulate survey (DR yaw noise {cfg.yaw_noise:g} rad/s) + propagate uncertain inputs"):
        data = simulate_survey_data(terrain, cfg.yaw_noise, seed, opts)
        say(f"       {data.mission.n_pings} pings, {int(data.train.sum())} training beams (outer loops), "
            f"{int((~data.train).sum())} unseen centre beams, max DR drift {float(data.mission.dr_drift().max()):.1f} m")
    with stage(f"train DI and UI SVGP maps (S={cfg.num_inducing}, {cfg.max_steps} steps)"):
        di, ui, map_files = _train_maps(cfg, data, seed, out, files, progress, say)
    with stage("evaluate both maps (Table I) + map figures"):
        t1 = _table1(cfg, opts, data, terrain, (di, ui), map_files, seed, out, files,
                     seconds=float(sum(stage.timings.values())))
    with stage(f"localize over the unseen centre: SVGP-PF on DI and UI maps + DR (Table II, {cfg.pf_seeds} seed(s))"):
        t2 = _table2(cfg, seed, out, files, progress)
    env_rows: list[dict[str, Any]] = []
    if do_envs:
        with stage(f"Gymnasium environments ({cfg.env_steps} steps each, baseline agents, demo UI map)"):
            env_rows = _envs(cfg, seed, terrain, out, files, t2.settings.measurement_noise_std, progress, say)
    return DemoResult(config=cfg, seed=seed, table1=t1, table2=t2, envs=env_rows, files=files,
                      timings=dict(stage.timings))


# ---------------------------------------------------------------------------------------------- CLI
def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``auvgp demo``."""
    s = PRESETS["small"]
    parser.add_argument("--out", default="demo_out", help="output folder (report.md, tables, maps, figures)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the survey noise, the training, the first filter seed and the environments")
    parser.add_argument("--size", choices=sorted(PRESETS), default="small",
                        help="preset: tiny (seconds: 300 m square, 8 beams, S=16, 30 steps), small (about a minute: "
                             f"600 m square of the default seabed, {s.n_beams} beams, S={s.num_inducing}, "
                             f"{s.max_steps} NGD steps), full (the whole 1 km² default terrain and the paper's training: "
                             "S=1000, m=4000, Adam, ExpMA stopping; an hour or more on a CPU)")
    def per_preset(attr: str) -> str:
        return ", ".join(f"{k} {getattr(v, attr)}" for k, v in PRESETS.items())

    # SUPPRESS: an option left out keeps the preset's value (listed in the help instead of "None").
    parser.add_argument("--inducing", type=int, default=argparse.SUPPRESS,
                        help=f"inducing points S per map (count); default: the preset's ({per_preset('num_inducing')})")
    parser.add_argument("--steps", type=int, default=argparse.SUPPRESS,
                        help="learning steps per map (count; the cap under ExpMA stopping); default: the preset's "
                             f"({per_preset('max_steps')})")
    parser.add_argument("--beams", type=int, default=argparse.SUPPRESS,
                        help="MBES beams per ping in the survey and transects, also used per PF update (count); "
                             f"default: the preset's ({per_preset('n_beams')})")
    parser.add_argument("--pf-seeds", type=int, default=argparse.SUPPRESS,
                        help="filter seeds in Table II (count; each also draws a new transect); default: the preset's "
                             f"({per_preset('pf_seeds')})")
    parser.add_argument("--env-steps", type=int, default=argparse.SUPPRESS,
                        help="steps of each Gymnasium environment (count); default: the preset's "
                             f"({per_preset('env_steps')})")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch CPU threads (count; 1 is fastest for S of a few hundred on a shared machine)")
    parser.add_argument("--rl-steps", type=int, default=argparse.SUPPRESS,
                        help="PPO training steps of the RL stage (count; a multiple of the preset's rollout, 0 skips "
                             f"the stage); default: the preset's ({', '.join(f'{k} {v.rl.timesteps}' for k, v in PRESETS.items())})")
    parser.add_argument("--no-envs", action="store_true", help="skip the Gymnasium stages (environments and RL)")
    parser.add_argument("--no-rl", action="store_true", help="skip the RL stage (PPO against the baselines)")
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True,
                        help="tqdm progress bars for training and environment steps")


def config_from_args(args: argparse.Namespace) -> tuple[DemoConfig, str]:
    """The :class:`DemoConfig` of parsed ``auvgp demo`` options and the equivalent command line."""
    if args.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {args.threads}")
    given = {k: getattr(args, k, None) for k in ("inducing", "steps", "beams", "pf_seeds", "env_steps")}
    cfg = preset(args.size, num_inducing=given["inducing"], max_steps=given["steps"], n_beams=given["beams"],
                 pf_beams=given["beams"], pf_seeds=given["pf_seeds"], env_steps=given["env_steps"])
    cfg = replace(cfg, threads=int(args.threads))
    rl_steps = getattr(args, "rl_steps", None)
    if rl_steps is not None and rl_steps != cfg.rl.timesteps:
        cfg = replace(cfg, rl=replace(cfg.rl, timesteps=int(rl_steps)),
                      size=cfg.size if cfg.size.endswith("+custom") else f"{cfg.size}+custom")
        cfg.validate()
    cmd = ["auvgp", "demo", "--out", str(args.out), "--seed", str(args.seed), "--size", args.size]
    for flag, v in (("--inducing", given["inducing"]), ("--steps", given["steps"]), ("--beams", given["beams"]),
                    ("--pf-seeds", given["pf_seeds"]), ("--env-steps", given["env_steps"])):
        if v is not None:
            cmd += [flag, str(v)]
    if rl_steps is not None:
        cmd += ["--rl-steps", str(rl_steps)]
    if args.threads != 1:
        cmd += ["--threads", str(args.threads)]
    if args.no_envs:
        cmd.append("--no-envs")
    if args.no_rl:
        cmd.append("--no-rl")
    return cfg, shlex.join(cmd)


def cli_main(args: argparse.Namespace) -> int:
    """Run the demo, print both tables and the report path."""
    cfg, command = config_from_args(args)
    res = run_demo(cfg, out_dir=args.out, seed=args.seed, envs=not args.no_envs, progress=args.progress,
                   command=command, rl=not args.no_rl)
    print()
    print(res.table1.to_markdown())
    print(res.table2.to_markdown())
    if res.envs:
        print(markdown_table(["environment", "baseline agent", "steps", "return", "final position error (m)"],
                             [[r["env"], r["agent"], r["steps"], r["return"], r["final_position_error_m"]]
                              for r in res.envs], digits=2))
        print()
    if res.rl is not None:
        print(res.rl.table)
    print(f"report: {res.report} ({res.seconds:.1f} s)")
    return 0
