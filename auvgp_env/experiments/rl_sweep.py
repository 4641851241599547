"""``auvgp sweep-agents``: ``train-agent`` over seeds × env ids × algorithms, in a local process pool or on Ray.

A sweep is a YAML mapping (``--config``) and/or flags (a flag given overrides the file's key):

| key | meaning (default) |
|---|---|
| ``seeds`` | list of training seeds (``[0]``) |
| ``envs`` | list of env ids (required) |
| ``algos`` | list of ``ppo`` / ``sac`` (``[ppo]``) |
| ``conf`` | the rl-zoo3 YAML: one path, ``{algo}`` replaced (``hyperparams/{algo}.yml``), or a mapping algo → path |
| ``maps``, ``env_kwargs``, ``n_timesteps``, ``eval_freq``, ``n_eval_episodes``, ``vec_env`` | as ``train-agent`` (shared by every run) |
| ``checkpoint_freq`` | as ``train-agent``; null: ``eval_freq`` (a sweep checkpoints, so that it can resume) |
| ``workers`` | processes of the local pool (null: min(CPU cores, runs to do); 0: no pool, runs one after another in this process); Ray ignores it |
| ``threads`` | torch / OpenMP threads per worker process or Ray task (1; 0: leave the environment's setting) |
| ``backend`` | ``process`` (``ProcessPoolExecutor``, spawn) or ``ray`` (the ``ray`` extra) |

Any other key is a ValueError naming it. Run ``(env, algo, seed)`` trains into
``OUT/<env name>/<algo>/seed<seed>`` (the env id without its ``auvgp_env/`` namespace) with
``train-agent --resume``: a finished run is skipped (after checking that its manifest matches),
an interrupted one continues from its latest checkpoint, a new one starts. A run that raises is
recorded with its error line and the others go on; a worker process that dies (killed, out of
memory) breaks a process pool, so its unfinished runs are retried one per fresh process and only
the one that dies again is recorded as failed. ``OUT/sweep.json`` (rewritten atomically after
every run) lists each run's ``status`` — ``done`` (trained now), ``resumed``, ``skipped``
(finished before), ``failed`` (with ``error``) or ``not run`` (the sweep was interrupted) — and
its seconds. Exit code 0 when no run failed, else 1.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import multiprocessing
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from auvgp_env.experiments.rl_config import ALGOS
from auvgp_env.experiments.splits import MAP_SETTINGS
from auvgp_env.fileio import ensure_output_dir, read_text, write_text

__all__ = ["SWEEP_KEYS", "BACKENDS", "load_sweep", "expand_runs", "run_sweep", "add_cli_arguments", "cli_main"]

BACKENDS = ("process", "ray")
_VEC_ENVS = ("auto", "native", "dummy")  # rl_vector.VEC_ENVS, without importing gymnasium here
_DEFAULTS: dict[str, Any] = {
    "seeds": [0], "envs": None, "algos": ["ppo"], "conf": "hyperparams/{algo}.yml", "maps": "oracle",
    "env_kwargs": {}, "n_timesteps": None, "eval_freq": 1000, "n_eval_episodes": 5, "checkpoint_freq": None,
    "vec_env": "auto", "workers": None, "threads": 1, "backend": "process"}
SWEEP_KEYS = tuple(_DEFAULTS)
SWEEP_FILE = "sweep.json"
_RAY_MISSING = '--backend ray needs Ray, which is not installed: pip install "auvgp-env[ray]"'


def _int(name: str, v: Any, lo: int, none_ok: bool = False) -> int | None:
    if v is None and none_ok:
        return None
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ValueError(f"sweep: {name} must be an integer >= {lo}{' or null' if none_ok else ''}, got {v!r}")
    return v


def _list(name: str, v: Any, kind: type) -> list[Any]:
    items = v if isinstance(v, list) else [v]
    if not items or any(isinstance(x, bool) or not isinstance(x, kind) for x in items):
        raise ValueError(f"sweep: {name} must be a non-empty list of {kind.__name__}s, got {v!r}")
    if len(set(items)) != len(items):
        raise ValueError(f"sweep: {name} lists a value twice: {v!r}")
    return list(items)


def load_sweep(path: str | os.PathLike[str] | None = None, **overrides: Any) -> dict[str, Any]:
    """The sweep spec: defaults, then the YAML at ``path``, then ``overrides`` that are not None; validated.

    Raises ValueError for an unknown key (named, with the valid ones) or a bad value.
    """
    spec = dict(_DEFAULTS)
    if path is not None:
        data = yaml.safe_load(read_text(path, what="sweep file"))
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise ValueError(f"{path}: a sweep file is a mapping of {', '.join(SWEEP_KEYS)}")
        unknown = sorted(set(map(str, data)) - set(SWEEP_KEYS))
        if unknown:
            raise ValueError(f"{path}: unknown sweep key(s) {unknown}; valid keys: {', '.join(SWEEP_KEYS)}")
        spec.update(data)
    unknown = sorted(set(overrides) - set(SWEEP_KEYS))
    if unknown:
        raise ValueError(f"unknown sweep option(s) {unknown}; valid: {', '.join(SWEEP_KEYS)}")
    spec.update({k: v for k, v in overrides.items() if v is not None})
    if spec["envs"] is None:
        raise ValueError("sweep: no env ids; give envs in the sweep file or --envs")
    spec["seeds"] = _list("seeds", spec["seeds"], int)
    spec["envs"] = _list("envs", spec["envs"], str)
    spec["algos"] = [a.lower() for a in _list("algos", spec["algos"], str)]
    bad = sorted(set(spec["algos"]) - set(ALGOS))
    if bad:
        raise ValueError(f"sweep: unknown algorithm(s) {bad}; valid: {', '.join(ALGOS)}")
    conf = spec["conf"]
    if isinstance(conf, dict):
        missing = sorted(set(spec["algos"]) - set(conf))
        if missing:
            raise ValueError(f"sweep: conf maps algorithms to YAML files but has none for {missing}")
    elif not isinstance(conf, str):
        raise ValueError(f"sweep: conf must be a path (with an optional {{algo}}) or a mapping algo -> path, got {conf!r}")
    for name, choices in (("maps", MAP_SETTINGS), ("vec_env", _VEC_ENVS), ("backend", BACKENDS)):
        if spec[name] not in choices:
            raise ValueError(f"sweep: {name} must be one of {list(choices)}, got {spec[name]!r}")
    if not isinstance(spec["env_kwargs"], dict):
        raise ValueError(f"sweep: env_kwargs must be a mapping, got {spec['env_kwargs']!r}")
    _int("n_timesteps", spec["n_timesteps"], 1, none_ok=True)
    _int("eval_freq", spec["eval_freq"], 1)
    _int("n_eval_episodes", spec["n_eval_episodes"], 1)
    _int("checkpoint_freq", spec["checkpoint_freq"], 0, none_ok=True)
    _int("workers", spec["workers"], 0, none_ok=True)
    _int("threads", spec["threads"], 0)
    if spec["checkpoint_freq"] is None:
        spec["checkpoint_freq"] = spec["eval_freq"]
    names = [e.split("/")[-1] for e in spec["envs"]]
    if len(set(names)) != len(names):
        raise ValueError(f"sweep: env ids {spec['envs']} share a name without their namespace (the run folder)")
    return spec


def expand_runs(spec: dict[str, Any], out: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """One ``train_or_resume`` keyword set per (env, algo, seed), in that nesting order."""
    runs = []
    for env_id in spec["envs"]:
        for algo in spec["algos"]:
            conf = spec["conf"][algo] if isinstance(spec["conf"], dict) else spec["conf"].replace("{algo}", algo)
            for seed in spec["seeds"]:
                runs.append({"algo": algo, "env_id": env_id, "seed": int(seed), "conf": str(conf),
                             "out_dir": os.fspath(Path(out) / env_id.split("/")[-1] / algo / f"seed{seed}"),
                             "maps": spec["maps"], "env_kwargs": dict(spec["env_kwargs"]),
                             "n_timesteps": spec["n_timesteps"], "eval_freq": spec["eval_freq"],
                             "n_eval_episodes": spec["n_eval_episodes"], "checkpoint_freq": spec["checkpoint_freq"],
                             "vec_env": spec["vec_env"]})
    return runs


def _set_threads(threads: int) -> None:
    """``threads`` torch / OpenMP threads in this process (0: as the environment says).

    Set before torch is imported where possible (a pool worker's initializer): OpenMP reads its
    variable once; ``torch.set_num_threads`` covers a process where torch is already loaded.
    """
    if threads > 0:
        for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            os.environ[var] = str(threads)
        import torch

        torch.set_num_threads(threads)


def _error_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}".rstrip(": ")


def run_one(run: dict[str, Any], threads: int | None = None) -> dict[str, Any]:
    """Train or resume one run (``expand_runs``' keywords); its record, never raising for the run's own errors.

    ``threads``: set this process's threads first (the Ray task; a pool sets them in its initializer).
    """
    t0 = time.perf_counter()
    rec: dict[str, Any] = {k: run[k] for k in ("env_id", "algo", "seed")}
    rec["out"] = run["out_dir"]
    try:
        if threads is not None:
            _set_threads(threads)
        from auvgp_env.experiments.rl_train import train_or_resume

        Path(run["out_dir"]).parent.mkdir(parents=True, exist_ok=True)
        _, what = train_or_resume(**run, resume=True)
        rec["status"] = {"trained": "done", "resumed": "resumed", "finished": "skipped"}[what]
        rec["error"] = ""
    except Exception as exc:  # one run's failure is its record; the sweep goes on
        rec["status"], rec["error"] = "failed", _error_line(exc)
    rec["seconds"] = round(time.perf_counter() - t0, 3)
    return rec


def _not_run(run: dict[str, Any], status: str = "not run", error: str = "") -> dict[str, Any]:
    return {"env_id": run["env_id"], "algo": run["algo"], "seed": run["seed"], "out": run["out_dir"],
            "status": status, "error": error, "seconds": 0.0}


_DIED = "the worker process died (killed, crashed or out of memory) while training this run"


def _pool(workers: int, threads: int) -> cf.ProcessPoolExecutor:
    # spawn: a fresh interpreter per worker (fork would copy the parent's torch threads and locks)
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                  initializer=_set_threads, initargs=(threads,))


def _stop(pool: cf.ProcessPoolExecutor) -> None:
    """Cancel what has not started and end the workers, so no run goes on training after the sweep stops."""
    processes = dict(getattr(pool, "_processes", None) or {})  # pid -> Process; the executor has no public list
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes.values():
        if proc.is_alive():
            proc.terminate()


def _run_process(todo: list[int], runs: list[dict[str, Any]], workers: int, threads: int,
                 done: Callable[[int, dict[str, Any]], None],
                 task: Callable[[dict[str, Any]], dict[str, Any]] = run_one) -> None:
    """``task(runs[i])`` for each ``i`` in ``todo`` in a pool of ``workers``; ``done(i, record)`` as each ends."""
    broken: list[int] = []
    pool = _pool(workers, threads)
    try:
        futures = {pool.submit(task, runs[i]): i for i in todo}
        for fut in cf.as_completed(futures):
            try:
                done(futures[fut], fut.result())
            except cf.process.BrokenProcessPool:
                broken.append(futures[fut])
    except BaseException:
        _stop(pool)
        raise
    pool.shutdown(wait=True)
    for i in sorted(broken):  # alone in a fresh process each: only the run that kills its process fails
        solo = _pool(1, threads)
        try:
            done(i, solo.submit(task, runs[i]).result())
        except cf.process.BrokenProcessPool:
            done(i, _not_run(runs[i], "failed", _DIED))
        except BaseException:
            _stop(solo)
            raise
        solo.shutdown(wait=True)


def _run_ray(todo: list[int], runs: list[dict[str, Any]], threads: int,
             done: Callable[[int, dict[str, Any]], None]) -> None:
    try:
        import ray
    except ImportError:
        raise ValueError(_RAY_MISSING) from None
    if not ray.is_initialized():
        ray.init()  # a local cluster, or the one RAY_ADDRESS names
    task = ray.remote(num_cpus=max(threads, 1), max_retries=1)(run_one)
    refs = {task.remote(runs[i], threads): i for i in todo}
    pending = list(refs)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                try:
                    rec = ray.get(ref)
                except Exception as exc:  # the task's worker died: run_one itself never raises
                    rec = _not_run(runs[refs[ref]], "failed", f"{_DIED} ({_error_line(exc)})")
                done(refs[ref], rec)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise


def run_sweep(spec: dict[str, Any], out: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Run every run of ``spec`` (``load_sweep``) under ``out``; the records, also in ``out/sweep.json``."""
    from auvgp_env.experiments.rl_train import run_finished

    if spec["backend"] == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ValueError(_RAY_MISSING) from None
    root = ensure_output_dir(out)
    runs = expand_runs(spec, root)
    records: list[dict[str, Any]] = [_not_run(r) for r in runs]

    def write() -> None:
        counts = {s: sum(r["status"] == s for r in records) for s in ("done", "resumed", "skipped", "failed", "not run")}
        doc = {"backend": spec["backend"], "spec": spec, "counts": counts, "runs": records}
        write_text(root / SWEEP_FILE, json.dumps(doc, indent=2) + "\n", force=True, what="sweep status")

    def done(i: int, rec: dict[str, Any]) -> None:
        records[i] = rec
        write()

    write()
    # Finished runs are checked here (manifest comparison only), not in a worker that would import torch.
    todo = []
    for i, r in enumerate(runs):
        try:
            finished = run_finished(r["out_dir"])
        except (ValueError, OSError):  # an unreadable manifest: the worker tries the run and records its error
            finished = False
        if finished:
            done(i, run_one(r))
        else:
            todo.append(i)
    if todo:
        try:
            if spec["backend"] == "ray":
                _run_ray(todo, runs, int(spec["threads"]), done)
            elif spec["workers"] == 0:  # in this process, one after another (debuggers, tests)
                for i in todo:
                    done(i, run_one(runs[i]))
            else:
                workers = spec["workers"] or min(os.cpu_count() or 1, len(todo))
                _run_process(todo, runs, int(workers), int(spec["threads"]), done)
        finally:
            write()
    return records


def add_cli_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``auvgp sweep-agents`` (each overrides the ``--config`` file's key; absent: the file's or
    the default, which the help states, so argparse's own default is suppressed)."""
    from auvgp_env.experiments.rl_train import _json_kwargs

    p.add_argument("--config", default=argparse.SUPPRESS, help=f"sweep YAML with keys {', '.join(SWEEP_KEYS)}")
    p.add_argument("--out", required=True, help="sweep folder: runs in OUT/<env>/<algo>/seed<k>, OUT/sweep.json")
    p.add_argument("--seeds", type=int, nargs="+", default=argparse.SUPPRESS, help="training seeds (default 0)")
    p.add_argument("--envs", nargs="+", default=argparse.SUPPRESS, help="env ids, e.g. auvgp_env/FilterTuning-v1")
    p.add_argument("--algos", nargs="+", choices=ALGOS, default=argparse.SUPPRESS, help="algorithms (default ppo)")
    p.add_argument("--conf", default=argparse.SUPPRESS, help="rl-zoo3 YAML; {algo} is replaced (default hyperparams/{algo}.yml)")
    p.add_argument("--maps", choices=MAP_SETTINGS, default=argparse.SUPPRESS, help="split setting (default oracle)")
    p.add_argument("--env-kwargs", type=_json_kwargs, default=argparse.SUPPRESS, help="other gym.make arguments as JSON")
    p.add_argument("--n-timesteps", type=int, default=argparse.SUPPRESS, help="override the YAML's n_timesteps")
    p.add_argument("--eval-freq", type=int, default=argparse.SUPPRESS, help="validation every this many steps (default 1000)")
    p.add_argument("--n-eval-episodes", type=int, default=argparse.SUPPRESS, help="validation episodes (default 5)")
    p.add_argument("--checkpoint-freq", type=int, default=argparse.SUPPRESS, help="checkpoint every this many steps "
                   "(default: --eval-freq; 0: none, an interrupted run then starts over)")
    p.add_argument("--vec-env", choices=_VEC_ENVS, default=argparse.SUPPRESS, help="training vector env (default auto)")
    p.add_argument("--workers", type=int, default=argparse.SUPPRESS, help="local pool size (default min(cores, runs to do); 0: in this process, one run after another)")
    p.add_argument("--threads", type=int, default=argparse.SUPPRESS, help="torch/OpenMP threads per run (default 1; 0: unset)")
    p.add_argument("--backend", choices=BACKENDS, default=argparse.SUPPRESS,
                   help='process: local ProcessPoolExecutor (default); ray: needs pip install "auvgp-env[ray]"')


def cli_main(args: argparse.Namespace) -> int:
    """Run ``auvgp sweep-agents``; exit code 1 when a run failed."""
    keys = {k: getattr(args, k, None) for k in SWEEP_KEYS}
    spec = load_sweep(getattr(args, "config", None), **keys)
    records = run_sweep(spec, args.out)
    for r in records:
        tail = f": {r['error']}" if r["error"] else ""
        print(f"{r['status']:>8}  {r['out']}  ({r['seconds']:.1f} s){tail}")
    failed = sum(r["status"] == "failed" for r in records)
    print(f"wrote {Path(args.out) / SWEEP_FILE}: {len(records)} runs, {failed} failed")
    return 1 if failed else 0
