"""Steps per second of the native vector envs against SyncVectorEnv and SB3's DummyVecEnv (issue 14), one thread.

For each id and each E in ``--num-envs`` (default 1, 16, 64, 256), in the same run:

* ``native``: ``gym.make_vec(id, num_envs=E, vectorization_mode="vector_entry_point")``,
* ``sync``: ``gymnasium.vector.SyncVectorEnv`` of ``gym.make(id)`` envs,
* ``dummy``: SB3's ``DummyVecEnv`` of ``gym.make(id)`` envs,
* ``ppo_native`` / ``ppo_dummy``: SB3 PPO training steps/s (collection and update) on
  ``auvgp_env.envs.sb3_vec_env.make_sb3_vec_env`` vs ``DummyVecEnv``, ``n_steps = 16`` per env,
  one epoch of minibatches of ``min(256, 16 E)``.

Configurations: ``TerrainLocalization+PF`` (the env plus the SVGP-PF as the policy: per env
``EstimateToAction.svgp_pf`` on the sync/dummy side; on the native side the batched policy named
by :data:`NATIVE_TL_PF_POLICY`, measured only once that module exists), ``TerrainLocalization``
(env only, zero action), ``FilterTuning`` (the baseline = zero action) and ``ActiveLocalization``
(straight = zero action); 100 particles x 32 beams, the bundled map with the raster predictor,
200-step episodes reset as they end (reset time included, as in training). Each timing covers
at least one full episode of every row (all rows start together, so their resets come in one
burst per episode; a shorter window would or would not hold it by chance); a NEXT_STEP env's
autoreset step is not counted as a transition. An id whose vector module does not import yet is skipped with a note.

Memory: ``tracemalloc`` peak (MiB) of building, resetting and stepping 5 times each vector env
(native and sync) at each E, in a separate pass so the timings run without tracing. It counts
numpy and Python allocations (the filters' particles, replay buffers, infos), not torch's.

Shared-work ceiling (``--no-ceiling`` skips it): a third, instrumented pass of the ``sync`` env
(with the TL+PF policy where it applies) times the work a native env must repeat exactly because
its rows are the single envs: each episode's reset (the single env's own ``reset``: mission
simulation, ray casting, initial cloud) and the map covariance builds of the correlated likelihood
(``CompiledPredictor.predict_covariance``, called at the same pings with the same footprints). If
``shared`` is that time per transition and ``sync`` the whole, no vector env that keeps the rows
equal to the single envs can exceed ``ceiling = sync / shared`` native/sync (Amdahl's bound with
everything else free). The same timers in the native pass give the native env's own shared time
(its covariance builds are stacked, usually faster); the reported ceiling uses the smaller of the
two shared times (the generous bound), and ``budget_us_for_goal`` is what the rest of a native
row-step may then cost for the goal.

Goals (issue 14): native/sync at E = 64 >= 10x for TerrainLocalization+PF and FilterTuning,
>= 5x for ActiveLocalization; PPO native/dummy >= 3x. Last line: one JSON object (``ratios``
against ``sync`` and ``dummy``, the references named in each key).

    python benchmarks/bench_vector_env.py [--quick] [--num-envs 1,16,64,256] [--seconds 2]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):  # one thread, before numpy loads
    os.environ[_v] = "1"

import argparse  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402
import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

import auvgp_env  # noqa: E402,F401
from auvgp_env.envs.registration import VECTOR_ENTRY_POINTS  # noqa: E402
from auvgp_env.envs.sb3_vec_env import make_sb3_vec_env  # noqa: E402
from auvgp_env.envs.terrain_localization import EstimateToAction  # noqa: E402

TL, FT, AL = ("auvgp_env/TerrainLocalization-v1", "auvgp_env/FilterTuning-v1", "auvgp_env/ActiveLocalization-v1")
CONFIGS = {  # name -> (id, the SVGP-PF acts as the policy)
    "TerrainLocalization+PF": (TL, True),
    "TerrainLocalization": (TL, False),
    "FilterTuning": (FT, False),
    "ActiveLocalization": (AL, False),
}
GOALS_NATIVE_VS_SYNC_E64 = {"TerrainLocalization+PF": 10.0, "FilterTuning": 10.0, "ActiveLocalization": 5.0}
GOAL_PPO_NATIVE_VS_DUMMY = 3.0
KW = {"n_particles": 100, "beams_per_ping": 32, "max_episode_steps": 200}

# Hook: the batched SVGP-PF policy for TerrainLocalizationVectorEnv ("module:Class"; the lead's,
# built on agents.batched_particle_filter). Expected API: ``Class.svgp_pf(venv)`` -> policy with
# ``reset(obs, infos, rows=None)`` (rows (E,) bool: those just reset, infos in vector format with
# "agent_seed") and ``act(obs) -> (E, 3) float32``. Until it imports, TL+PF native is not measured.
NATIVE_TL_PF_POLICY = "auvgp_env.envs.batched_estimate_to_action:BatchedEstimateToAction"


def _load(spec: str) -> Any | None:
    mod, _, attr = spec.partition(":")
    try:
        m = importlib.import_module(mod)
    except ImportError:
        return None
    return getattr(m, attr, None) if attr else m


def _row(obs: Any, k: int) -> Any:
    return {key: v[k] for key, v in obs.items()} if isinstance(obs, dict) else obs[k]


def _rows_info(infos: dict[str, Any], k: int) -> dict[str, Any]:
    return {key: v[k] for key, v in infos.items() if not key.startswith("_") and not isinstance(v, dict)}


class _PerEnvPF:
    """``EstimateToAction.svgp_pf`` for each single env of a Sync/Dummy vector env."""

    def __init__(self, envs: list[Any]) -> None:
        self.pols = [EstimateToAction.svgp_pf(e) for e in envs]

    def reset_row(self, k: int, obs_k: Any, info_k: dict[str, Any]) -> None:
        self.pols[k].reset(obs_k, info_k)

    def act(self, obs: Any, skip: np.ndarray) -> np.ndarray:
        return np.stack([np.zeros(3, np.float32) if skip[k] else self.pols[k].act(_row(obs, k))
                         for k in range(len(self.pols))])


def _timed(step: Callable[[], tuple[int, np.ndarray]], E: int, seconds: float) -> float:
    """Transitions per second of ``step`` (returns (transitions made, (E,) bool rows that ended)),
    timed until every row has ended at least one episode -- so each row's reset is inside the
    window once, whatever E (the rows start together, their resets come as one burst) -- and at
    least ``seconds`` have passed."""
    n = 0
    ended_once = np.zeros(E, bool)
    t0 = time.perf_counter()
    while True:
        m, ended = step()
        n += m
        ended_once |= ended
        dt = time.perf_counter() - t0
        if ended_once.all() and dt >= seconds:
            return n / dt


def gym_vector_sps(venv: Any, pf: str | None, seconds: float) -> float:
    """Steps/s of a Gymnasium NEXT_STEP vector env (native or Sync); ``pf``: "native" / "per_env" / None.
    A row's autoreset step is not a transition and is not counted (its reset time is)."""
    E = venv.num_envs
    obs, infos = venv.reset(seed=0)
    zero = np.zeros(venv.action_space.shape, np.float32)
    st: dict[str, Any] = {"obs": obs, "ended": np.zeros(E, bool)}
    if pf == "per_env":
        pol = _PerEnvPF(list(venv.envs))
        for k in range(E):
            pol.reset_row(k, _row(obs, k), _rows_info(infos, k))
    elif pf == "native":
        pol = _load(NATIVE_TL_PF_POLICY).svgp_pf(venv)  # type: ignore[union-attr]
        pol.reset(obs, infos)

    def step() -> tuple[int, np.ndarray]:
        if pf == "per_env":
            a = pol.act(st["obs"], st["ended"])
        elif pf == "native":
            a = pol.act(st["obs"])
        else:
            a = zero
        obs, r, te, tr, infos = venv.step(a)
        if pf and st["ended"].any():  # these rows were reset by this step (NEXT_STEP)
            if pf == "per_env":
                for k in np.flatnonzero(st["ended"]):
                    pol.reset_row(int(k), _row(obs, int(k)), _rows_info(infos, int(k)))
            else:
                pol.reset(obs, infos, rows=st["ended"])
        m = E - int(st["ended"].sum())
        st["obs"], st["ended"] = obs, te | tr
        return m, st["ended"]

    return _timed(step, E, seconds)


def dummy_sps(d: DummyVecEnv, pf: bool, seconds: float) -> float:
    """Steps/s of SB3's DummyVecEnv (same-step reset)."""
    E = d.num_envs
    d.seed(0)
    st: dict[str, Any] = {"obs": d.reset()}
    zero = np.zeros((E, *d.action_space.shape), np.float32)
    no_skip = np.zeros(E, bool)
    if pf:
        pol = _PerEnvPF([e for e in d.envs])
        for k in range(E):
            pol.reset_row(k, _row(st["obs"], k), d.reset_infos[k])

    def step() -> tuple[int, np.ndarray]:
        obs, r, done, infos = d.step(pol.act(st["obs"], no_skip) if pf else zero)
        if pf:
            for k in np.flatnonzero(done):
                pol.reset_row(int(k), _row(obs, int(k)), d.reset_infos[int(k)])
        st["obs"] = obs
        return E, done

    return _timed(step, E, seconds)


def ppo_sps(vec: Any, n_steps: int, rollouts: int) -> float:
    """PPO training steps/s (collection + one epoch of updates), after one warm-up rollout."""
    E = vec.num_envs
    policy = "MultiInputPolicy" if isinstance(vec.observation_space, gym.spaces.Dict) else "MlpPolicy"
    model = PPO(policy, vec, n_steps=n_steps, batch_size=min(256, n_steps * E), n_epochs=1, seed=0,
                device="cpu", verbose=0)
    model.learn(n_steps * E)
    t0 = time.perf_counter()
    model.learn(n_steps * E * rollouts, reset_num_timesteps=False)
    return n_steps * E * rollouts / (time.perf_counter() - t0)


def peak_mib(build: Callable[[], Any], steps: int = 5) -> float:
    """tracemalloc peak (MiB) of building, resetting and stepping a vector env with zero actions."""
    tracemalloc.start()
    v = build()
    v.reset(seed=0)
    a = np.zeros(v.action_space.shape, np.float32)
    for _ in range(steps):
        v.step(a)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    v.close()
    return peak / 2**20


class _SharedTimer:
    """Wall time (s) inside the shared work: the single env class's ``reset`` and the compiled
    predictor's ``predict_covariance``, top-level calls only (a build inside a reset counts once)."""

    def __init__(self, env_cls: type) -> None:
        from maps.compiled import CompiledPredictor

        self.total = 0.0
        self._depth = 0
        self._patches = [(env_cls, "reset"), (CompiledPredictor, "predict_covariance")]
        self._orig = [getattr(c, n) for c, n in self._patches]

    def _wrap(self, f: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*a: Any, **k: Any) -> Any:
            self._depth += 1
            t = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                self._depth -= 1
                if self._depth == 0:
                    self.total += time.perf_counter() - t
        return timed

    def __enter__(self) -> _SharedTimer:
        for (c, n), f in zip(self._patches, self._orig):
            setattr(c, n, self._wrap(f))
        return self

    def __exit__(self, *exc: Any) -> None:
        for (c, n), f in zip(self._patches, self._orig):
            setattr(c, n, f)


def shared_fraction(make: Callable[[], Any], env_cls: type, pf: str | None, seconds: float) -> tuple[float, float]:
    """``(transitions/s, shared seconds per transition)`` of one instrumented ``gym_vector_sps`` run."""
    venv = make()
    timer = _SharedTimer(env_cls)
    with timer:
        t0 = time.perf_counter()
        sps = gym_vector_sps(venv, pf, seconds)
        wall = time.perf_counter() - t0
    n = sps * wall  # transitions made (gym_vector_sps's window is most of the wall time)
    return sps, timer.total / max(n, 1.0)


def _fmt(x: float | None) -> str:
    return f"{x:10.0f}" if x is not None else f"{'-':>10s}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="smoke run: E = 1, 16, short timings, 20-step episodes")
    ap.add_argument("--num-envs", default="1,16,64,256", help="comma-separated E values")
    ap.add_argument("--seconds", type=float, default=1.0,
                    help="minimum timing per measurement (s); each also covers one full episode of every row")
    ap.add_argument("--episode-steps", type=int, default=200, help="episode length (max_episode_steps)")
    ap.add_argument("--configs", default=",".join(CONFIGS), help="comma-separated configurations")
    ap.add_argument("--no-ppo", action="store_true", help="skip the PPO measurements")
    ap.add_argument("--no-memory", action="store_true", help="skip the tracemalloc pass")
    ap.add_argument("--no-ceiling", action="store_true", help="skip the shared-work ceiling pass")
    args = ap.parse_args()
    torch.set_num_threads(1)
    Es = [1, 16] if args.quick else [int(x) for x in args.num_envs.split(",")]
    seconds = 0.2 if args.quick else args.seconds
    kw = dict(KW, max_episode_steps=20 if args.quick else args.episode_steps)
    n_steps, rollouts = (8, 1) if args.quick else (16, 2)
    native_pf = _load(NATIVE_TL_PF_POLICY) is not None
    res: dict[str, dict[str, dict[str, float | None]]] = {}
    mem: dict[str, dict[str, dict[str, float]]] = {}
    ceiling: dict[str, dict[str, dict[str, float]]] = {}
    notes: list[str] = []
    for name in args.configs.split(","):
        env_id, pf = CONFIGS[name]
        if _load(VECTOR_ENTRY_POINTS[env_id].partition(":")[0]) is None:
            notes.append(f"{name}: skipped, {VECTOR_ENTRY_POINTS[env_id]} does not import yet")
            print(notes[-1])
            continue
        if pf and not native_pf:
            notes.append(f"{name}: native side not measured, {NATIVE_TL_PF_POLICY} does not import yet")
            print(notes[-1])
        res[name], mem[name], ceiling[name] = {}, {}, {}
        make_native = lambda E: gym.make_vec(env_id, num_envs=E, vectorization_mode="vector_entry_point", **kw)  # noqa: E731
        make_sync = lambda E: gym.make_vec(env_id, num_envs=E, vectorization_mode="sync", **kw)  # noqa: E731
        gym_vector_sps(make_native(1), None, 0.0)  # warm up: terrain, map, raster, imports
        print(f"\n{name}: steps/s (one thread)")
        print(f"{'E':>5s} {'native':>10s} {'sync':>10s} {'dummy':>10s} {'ppo_nat':>10s} {'ppo_dum':>10s}"
              f" {'nat/sync':>9s} {'ppo n/d':>8s} {'MiB nat':>8s} {'MiB sync':>8s}")
        for E in Es:
            r: dict[str, float | None] = {}
            r["native"] = gym_vector_sps(make_native(E), "native" if pf else None, seconds) \
                if (native_pf or not pf) else None
            r["sync"] = gym_vector_sps(make_sync(E), "per_env" if pf else None, seconds)
            r["dummy"] = dummy_sps(DummyVecEnv([lambda: gym.make(env_id, **kw) for _ in range(E)]), pf,
                                   seconds)
            if args.no_ppo or pf:  # PPO trains the env itself; the PF-as-policy rows have no PPO figure
                r["ppo_native"] = r["ppo_dummy"] = None
            else:
                r["ppo_native"] = ppo_sps(make_sb3_vec_env(env_id, E, seed=0, **kw), n_steps, rollouts)
                r["ppo_dummy"] = ppo_sps(DummyVecEnv([lambda: gym.make(env_id, **kw) for _ in range(E)]),
                                         n_steps, rollouts)
            res[name][str(E)] = r
            m = {} if args.no_memory else {"native": peak_mib(lambda: make_native(E)), "sync": peak_mib(lambda: make_sync(E))}
            mem[name][str(E)] = m
            if not args.no_ceiling:
                env_cls = type(gym.make(env_id, **kw).unwrapped)
                sps_s, sh_s = shared_fraction(lambda: make_sync(E), env_cls, "per_env" if pf else None, seconds)
                c = {"sync_us_per_step": 1e6 / sps_s, "shared_us_per_step_sync": 1e6 * sh_s,
                     "ceiling_native_vs_sync": round(1.0 / (sps_s * sh_s), 2) if sh_s > 0 else float("inf")}
                if r["native"] is not None:
                    sps_n, sh_n = shared_fraction(lambda: make_native(E), env_cls, "native" if pf else None, seconds)
                    # The native env does the covariance builds stacked (one GEMM), usually faster
                    # than the single envs: the bound takes the smaller of the two shared times.
                    sh = min(sh_n, sh_s)
                    c.update({"native_us_per_step": 1e6 / sps_n, "shared_us_per_step_native": 1e6 * sh_n,
                              "ceiling_native_vs_sync": 1.0 / (sps_s * sh) if sh > 0 else float("inf")})
                    g = GOALS_NATIVE_VS_SYNC_E64.get(name)
                    if g:  # what the rest of the native step may cost for the goal (us per row-step)
                        c["budget_us_for_goal"] = 1e6 / (sps_s * g) - 1e6 * sh
                ceiling[name][str(E)] = {k: round(v, 2) for k, v in c.items()}
                print(f"      shared work {c['shared_us_per_step_sync']:.0f} of {c['sync_us_per_step']:.0f} us per "
                      f"sync step: ceiling native/sync {c['ceiling_native_vs_sync']:.2f}x"
                      + (f"; native {c['native_us_per_step']:.0f} us per step, {c['shared_us_per_step_native']:.0f} "
                         "of them shared" if "native_us_per_step" in c else "")
                      + (f"; the goal leaves {c['budget_us_for_goal']:.0f} us per step for the rest"
                         if "budget_us_for_goal" in c else ""), flush=True)
            ns = r["native"] / r["sync"] if r["native"] and r["sync"] else None
            pd = r["ppo_native"] / r["ppo_dummy"] if r["ppo_native"] and r["ppo_dummy"] else None
            print(f"{E:5d} {_fmt(r['native'])} {_fmt(r['sync'])} {_fmt(r['dummy'])} {_fmt(r['ppo_native'])} "
                  f"{_fmt(r['ppo_dummy'])} {ns if ns is None else round(ns, 2)!s:>9s} "
                  f"{pd if pd is None else round(pd, 2)!s:>8s} {m.get('native', float('nan')):8.1f} "
                  f"{m.get('sync', float('nan')):8.1f}", flush=True)

    def ratio(name: str, E: str, a: str, b: str) -> float | None:
        x, y = res[name][E].get(a), res[name][E].get(b)
        return round(x / y, 3) if x and y else None

    ratios = {n: {E: {"native_vs_sync": ratio(n, E, "native", "sync"), "native_vs_dummy": ratio(n, E, "native", "dummy"),
                      "ppo_native_vs_ppo_dummy": ratio(n, E, "ppo_native", "ppo_dummy")} for E in res[n]} for n in res}
    goals = {}
    for n, g in GOALS_NATIVE_VS_SYNC_E64.items():
        x = ratios.get(n, {}).get("64", {}).get("native_vs_sync")
        goals[f"{n} native_vs_sync at E=64 >= {g}"] = None if x is None else x >= g
    for n in res:
        x = ratios[n].get("64", {}).get("ppo_native_vs_ppo_dummy")
        if x is not None:
            goals[f"{n} ppo_native_vs_ppo_dummy at E=64 >= {GOAL_PPO_NATIVE_VS_DUMMY}"] = x >= GOAL_PPO_NATIVE_VS_DUMMY
    out = {
        "benchmark": "bench_vector_env",
        "particles": KW["n_particles"], "beams": KW["beams_per_ping"], "episode_steps": kw["max_episode_steps"],
        "num_envs": Es, "seconds_per_measurement": seconds, "ppo": {"n_steps": n_steps, "rollouts": rollouts, "n_epochs": 1},
        "steps_per_s": {n: {E: {k: (None if v is None else round(v, 1)) for k, v in d.items()} for E, d in res[n].items()}
                        for n in res},
        "ratios": ratios,
        "goals_met": goals,
        "peak_memory_mib_tracemalloc": {n: {E: {k: round(v, 1) for k, v in d.items()} for E, d in mem[n].items()}
                                        for n in mem},
        "shared_work_ceiling": ceiling,
        "native_tl_pf_policy": NATIVE_TL_PF_POLICY if native_pf else None,
        "notes": notes,
        "machine": platform.processor() or platform.machine(),
        "threads": 1,
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
