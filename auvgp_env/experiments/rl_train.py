"""``auvgp train-agent``: train an SB3 PPO/SAC policy on the training split, select it on validation.

A run folder (``--out``) holds, each written atomically:

| file | what |
|---|---|
| ``manifest.json`` | algo, env id, env kwargs, map setting, hyperparameters, seed, steps: what ``load_run`` needs to rebuild the policy |
| ``model.zip`` | the final SB3 model (``model.save``; also ``PPO.load``-able by SB3 users) |
| ``best_model.zip`` | the model with the best mean validation return so far (``EvalCallback``) |
| ``vecnormalize.npz`` / ``best_vecnormalize.npz`` | the observation normaliser's statistics when ``normalize: true`` (npz, not SB3's pickle) |
| ``checkpoints/step_<n>.zip`` | every ``--checkpoint-freq`` steps (0: none), at the next rollout start: the model plus the resume state |
| ``learning_curve.csv`` | validation mean/std return per evaluation and every training episode's return (Monitor); env rewards, so metres unless ``reward_scale`` is set |

Training envs: ``n_envs`` rows of the ``train`` split (row ``i`` takes episodes
``seed·10⁵ + i, + n_envs, ...``): the id's native batched vector env when the split has one
seabed (``--maps ui`` / ``di``), else ``SplitEnv``\\ s under ``Monitor`` in a ``DummyVecEnv``
(``--vec-env``, ``auvgp_env.experiments.rl_vector``). Validation:
the first ``--n-eval-episodes`` episodes of ``validation``, the same ones at every evaluation.
``test`` is never read here. Loading (``load_run``) builds a fresh model from the manifest and
loads only the weights (``set_parameters``: ``torch.load(weights_only=True)``), so no pickle is
read; a missing or damaged model file is a one-line error.

Resume (``--resume``, explicit: without it ``--out`` is trained afresh). A checkpoint is one
atomically written SB3 zip that also carries the resume state as extra members SB3 ignores:
JSON (counters, the evaluation callback's call count and best value, the learning curve so far,
the Python / numpy / action-space RNG states) and npz (``VecNormalize`` statistics with counts,
torch's RNG state, SAC's replay buffer, the best model's normaliser), plus the best model's zip.
It is written where a rollout starts (the previous one trained on), so resuming loses no
collected step. ``--resume`` reloads the latest such checkpoint: weights and optimiser states
through ``set_parameters`` (``weights_only=True``), SAC's entropy coefficient, then trains the
remaining steps. The manifest says ``finished``; a finished run is not retrained, and a folder
holding another run (any manifest setting but the YAML's path differs) is a ValueError naming
the setting. Each training row's interrupted episode restarts from its first step, which is the
one thing a resumed run does differently: when every row is at an episode boundary at the
checkpoint, the resumed run trains the same weights and writes the same learning curve as the
uninterrupted one (``tests/test_rl_sweep.py``); otherwise the steps of the interrupted episodes
are played again and the runs differ from there on (same step total and files).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import random
import re
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.logger import Logger

from auvgp_env.experiments.rl_config import ALGOS, Hyperparams, algo_class, load_hyperparams, parse_policy_kwargs
from auvgp_env.experiments.rl_envs import SplitEnv
from auvgp_env.experiments.rl_vector import VEC_ENVS, make_training_vec_env
from auvgp_env.experiments.splits import MAP_SETTINGS, split_episodes
from auvgp_env.fileio import atomic_write, ensure_output_dir, open_npz, read_text, write_bytes, write_text

__all__ = ["train_agent", "train_or_resume", "run_finished", "latest_checkpoint", "load_run", "ModelPolicy",
           "add_cli_arguments", "cli_main"]

MANIFEST = "manifest.json"
_TRAIN_STREAM = 100_000  # episode-index offset per training seed, so seeds see different episodes


def _model_bytes(model: Any) -> bytes:
    buf = io.BytesIO()
    model.save(buf)
    return buf.getvalue()


def _save_model(model: Any, path: Path) -> None:
    write_bytes(path, _model_bytes(model), force=True, what="model file")


def _normalizer_arrays(venv: Any) -> dict[str, np.ndarray]:
    """The observation statistics of a ``VecNormalize`` (a Box's or each key of a Dict's), as acting needs them."""
    rms = venv.obs_rms
    arrays: dict[str, np.ndarray] = {"clip_obs": np.array(venv.clip_obs), "epsilon": np.array(venv.epsilon)}
    items = rms.items() if isinstance(rms, dict) else [("", rms)]
    for k, r in items:
        arrays[f"mean/{k}"] = np.asarray(r.mean)
        arrays[f"var/{k}"] = np.asarray(r.var)
    return arrays


def _write_npz(path: Path, arrays: dict[str, np.ndarray], what: str) -> None:
    def write(f: Any) -> None:
        np.savez(f, **arrays)  # type: ignore[arg-type]  # numpy stubs type **kwds as allow_pickle

    atomic_write(path, write, force=True, what=what)


def _save_normalizer(venv: Any, path: Path) -> None:
    """``_normalizer_arrays`` of ``venv`` as npz (not SB3's pickle)."""
    _write_npz(path, _normalizer_arrays(venv), "normaliser file")


class ModelPolicy:
    """A loaded SB3 model behind the baselines' ``predict``, normalising observations as in training."""

    def __init__(self, model: Any, norm: dict[str, Any] | None, name: str = "model") -> None:
        self.model, self.norm, self.name = model, norm, name

    def _normalize(self, obs: Any) -> Any:
        n = self.norm
        if n is None:
            return obs

        def f(x: Any, k: str) -> Any:
            z = (np.asarray(x, dtype=np.float64) - n["mean"][k]) / np.sqrt(n["var"][k] + n["epsilon"])
            return np.clip(z, -n["clip_obs"], n["clip_obs"]).astype(np.float32)

        return {k: f(v, k) for k, v in obs.items()} if isinstance(obs, dict) else f(obs, "")

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True) -> Any:
        """The model's action for the normalised observation."""
        return self.model.predict(self._normalize(obs), state=state, episode_start=episode_start,
                                  deterministic=deterministic)


def _load_normalizer(path: Path) -> dict[str, Any]:
    out: dict[str, Any] = {"mean": {}, "var": {}}
    with open_npz(path, what="normaliser file") as z:
        for name in z.files:
            if name.startswith(("mean/", "var/")):
                kind, key = name.split("/", 1)
                out[kind][key] = np.asarray(z[name], dtype=np.float64)
        out["clip_obs"], out["epsilon"] = float(z["clip_obs"]), float(z["epsilon"])
    return out


def load_run(run_dir: str | os.PathLike[str], which: str = "best") -> ModelPolicy:
    """The policy of a run folder: ``which="best"`` (validation-selected; the final model if none) or ``"final"``."""
    run = Path(run_dir)
    mpath = run / MANIFEST
    if not mpath.is_file():
        raise FileNotFoundError(f"no {MANIFEST} in {run}: pass the --out folder of auvgp train-agent")
    try:
        man = json.loads(read_text(mpath, what="run manifest"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{mpath} is not valid JSON ({exc.msg}); re-run auvgp train-agent") from None
    if which not in ("best", "final"):
        raise ValueError(f"which must be 'best' or 'final', got {which!r}")
    stem = "best_" if which == "best" and (run / "best_model.zip").exists() else ""
    zpath = run / f"{stem}model.zip"
    if not zpath.is_file():
        raise FileNotFoundError(f"model file not found: {zpath} (the run did not finish; re-run auvgp train-agent)")
    env = SplitEnv(man["env_id"], "validation", man["maps"], man["env_kwargs"])
    cls = algo_class(man["algo"])
    with warnings.catch_warnings():
        # The policy is rebuilt on one env to predict, never to train: PPO's check of the mini-batch
        # against the rollout buffer (n_steps x 1 env) does not apply and would warn on every load.
        warnings.filterwarnings("ignore", message="You have specified a mini-batch size", category=UserWarning)
        model = cls(man["policy"], env, policy_kwargs=parse_policy_kwargs(man["policy_kwargs"] or None),
                    device="cpu", seed=man["seed"], **_constructor_only(man))
    try:
        model.set_parameters(str(zpath), exact_match=True, device="cpu")
    except (zipfile.BadZipFile, KeyError, RuntimeError, EOFError, ValueError) as exc:
        raise ValueError(f"model file {zpath} is damaged or not an SB3 {man['algo']} model of this run "
                         f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})") from None
    norm = _load_normalizer(run / f"{stem}vecnormalize.npz") if man["normalize"] else None
    return ModelPolicy(model, norm, name=f"{man['algo']}")


def _constructor_only(man: dict[str, Any]) -> dict[str, Any]:
    """Algorithm kwargs that shape the networks or buffers (not needed to act; kept small for SAC)."""
    kw = dict(man["algo_kwargs"])
    if "buffer_size" in kw:
        kw["buffer_size"] = 1  # a loaded policy only acts: no replay memory
    return kw


def _curve_writer(path: Path, rows: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=["kind", "timesteps", "mean_return", "std_return", "episodes"])
    w.writeheader()
    w.writerows(rows)
    write_text(path, buf.getvalue(), force=True, what="learning curve")


# Members a checkpoint zip carries besides SB3's own (``load_from_zip_file`` reads only ``data`` and
# the ``*.pth`` members, so SB3 ignores these and the zip stays ``PPO.load``-able).
_STATE = "auvgp_resume.json"  # counters, callback state, curve so far, RNG states that fit JSON
_ARRAYS = "auvgp_resume.npz"  # VecNormalize statistics, torch/numpy RNG states, SAC's replay buffer
_BEST = "auvgp_best_model.zip"  # best_model.zip as of the checkpoint
# Manifest keys that record progress, not the run's definition: not compared when resuming.
_PROGRESS = ("finished", "timesteps_done", "resumed_from")
_NOT_COMPARED = (*_PROGRESS, "conf")  # the YAML's content is compared (policy, algo_kwargs, ...), not its path
_REPLAY_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def _rms_arrays(prefix: str, rms: Any) -> dict[str, np.ndarray]:
    """``RunningMeanStd`` statistics (one or a dict of them) under ``prefix/<key>/``, count included."""
    items = rms.items() if isinstance(rms, dict) else [("", rms)]
    out: dict[str, np.ndarray] = {}
    for k, r in items:
        out[f"{prefix}/{k}/mean"], out[f"{prefix}/{k}/var"] = np.asarray(r.mean), np.asarray(r.var)
        out[f"{prefix}/{k}/count"] = np.asarray(r.count, dtype=np.float64)
    return out


def _set_rms(prefix: str, rms: Any, arrays: dict[str, np.ndarray]) -> None:
    items = rms.items() if isinstance(rms, dict) else [("", rms)]
    for k, r in items:
        r.mean = arrays[f"{prefix}/{k}/mean"].copy()
        r.var = arrays[f"{prefix}/{k}/var"].copy()
        r.count = float(arrays[f"{prefix}/{k}/count"])


def _replay_arrays(buf: Any) -> dict[str, np.ndarray]:
    """The filled rows of an SB3 replay buffer (SAC), plus ``pos`` and ``full``."""
    used = buf.buffer_size if buf.full else buf.pos
    out = {"replay/pos": np.asarray(buf.pos), "replay/full": np.asarray(buf.full)}
    for name in _REPLAY_FIELDS:
        v = getattr(buf, name, None)
        if isinstance(v, dict):
            out.update({f"replay/{name}/{k}": np.asarray(a[:used]) for k, a in v.items()})
        elif v is not None:
            out[f"replay/{name}/"] = np.asarray(v[:used])
    return out


def _set_replay(buf: Any, arrays: dict[str, np.ndarray]) -> None:
    for name in _REPLAY_FIELDS:
        v = getattr(buf, name, None)
        if isinstance(v, dict):
            for k, a in v.items():
                src = arrays[f"replay/{name}/{k}"]
                a[:len(src)] = src
        elif v is not None:
            src = arrays[f"replay/{name}/"]
            v[:len(src)] = src
    buf.pos, buf.full = int(arrays["replay/pos"]), bool(arrays["replay/full"])


def _read_manifest(run: Path) -> dict[str, Any]:
    try:
        man = json.loads(read_text(run / MANIFEST, what="run manifest"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{run / MANIFEST} is not valid JSON ({exc.msg}); re-run auvgp train-agent") from None
    if not isinstance(man, dict):
        raise ValueError(f"{run / MANIFEST} is not a run manifest (expected a JSON object)")
    return man


def _finished(man: dict[str, Any], run: Path) -> bool:
    """Whether the run of manifest ``man`` in ``run`` is complete (manifests older than resume: a ``model.zip``)."""
    return bool(man["finished"]) if "finished" in man else (run / "model.zip").is_file()


def run_finished(run_dir: str | os.PathLike[str]) -> bool:
    """Whether ``run_dir`` holds a finished ``train-agent`` run (manifests older than resume: a ``model.zip``)."""
    run = Path(run_dir)
    return (run / MANIFEST).is_file() and _finished(_read_manifest(run), run)


def _check_same_run(old: dict[str, Any], new: dict[str, Any], run: Path) -> None:
    """ValueError naming the first setting where the folder's run and the requested one differ.

    Keys only one side has (a manifest written before the key existed) are not compared.
    """
    for k in sorted((set(old) & set(new)) - set(_NOT_COMPARED)):
        if old[k] != new[k]:
            raise ValueError(f"--out {os.fspath(run)!r} holds a different run: {k} is {old[k]!r} there but "
                             f"{new[k]!r} now; use another --out, or drop --resume to start it over")


def latest_checkpoint(run_dir: str | os.PathLike[str]) -> Path | None:
    """The newest ``checkpoints/step_<n>.zip`` that carries the resume state (None: none).

    Files are written atomically, so a checkpoint is either whole or absent; a zip without the
    resume members (damaged, or from before resume existed) is passed over for an older one.
    """
    found = []
    for p in (Path(run_dir) / "checkpoints").glob("step_*.zip"):
        m = re.fullmatch(r"step_(\d+)\.zip", p.name)
        if m:
            found.append((int(m.group(1)), p))
    for _, p in sorted(found, reverse=True):
        try:
            with zipfile.ZipFile(p) as z:
                if {_STATE, _ARRAYS} <= set(z.namelist()):
                    return p
        except (zipfile.BadZipFile, OSError):
            continue
    return None


def _read_checkpoint(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray], bytes | None]:
    """The resume state, arrays and best-model bytes of a checkpoint zip (JSON and npz: no pickle)."""
    try:
        with zipfile.ZipFile(path) as z:
            state = json.loads(z.read(_STATE).decode("utf-8"))
            with np.load(io.BytesIO(z.read(_ARRAYS)), allow_pickle=False) as npz:
                arrays = {k: np.asarray(npz[k]) for k in npz.files}
            best = z.read(_BEST) if _BEST in z.namelist() else None
    except (zipfile.BadZipFile, KeyError, ValueError, EOFError) as exc:
        raise ValueError(f"checkpoint {path} is damaged ({type(exc).__name__}); delete it to resume from an "
                         "older one") from None
    return state, arrays, best


def _set_episode_counts(venv: Any, counts: list[int]) -> None:
    """Make row ``i`` of the training vec env (before ``VecNormalize``) play its episode ``counts[i]`` next.

    ``SplitEnv`` and ``SplitVectorEnv`` count the episodes they served (``_count``); the resumed run
    sets that count instead of replaying the stream from its first episode.
    """
    from stable_baselines3.common.vec_env import DummyVecEnv

    from auvgp_env.experiments.rl_vector import SplitVectorEnv

    inner = venv
    while not isinstance(inner, (DummyVecEnv, SplitVectorEnv)):
        inner = inner.venv
    if isinstance(inner, DummyVecEnv):
        for e, c in zip(inner.envs, counts):
            e.unwrapped._count = int(c)  # type: ignore[attr-defined]  # SplitEnv under Monitor
    else:
        inner._count[:] = np.asarray(counts, dtype=np.int64)


def train_or_resume(algo: str, env_id: str, conf: str | os.PathLike[str], out_dir: str | os.PathLike[str], *,
                    seed: int = 0, maps: str = "oracle", env_kwargs: dict[str, Any] | None = None,
                    n_timesteps: int | None = None, eval_freq: int = 1000, n_eval_episodes: int = 5,
                    checkpoint_freq: int = 0, progress_bar: bool = False, vec_env: str = "auto",
                    resume: bool = False) -> tuple[Path, str]:
    """:func:`train_agent`, also saying what happened: ``"trained"``, ``"resumed"`` or ``"finished"``
    (``resume=True`` and the folder's run was already complete: nothing is retrained)."""
    from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

    from auvgp_env.experiments.rl_vector import resolve_vec_env

    for name, v, lo in (("n_timesteps", 1 if n_timesteps is None else n_timesteps, 1), ("eval_freq", eval_freq, 1),
                        ("checkpoint_freq", checkpoint_freq, 0)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    hp: Hyperparams = load_hyperparams(conf, env_id, algo)
    steps = int(n_timesteps or hp.n_timesteps)
    if maps not in MAP_SETTINGS:
        raise ValueError(f"unknown map setting {maps!r}; valid: {', '.join(MAP_SETTINGS)}")
    split_episodes("validation", n_eval_episodes, maps)  # validates n_eval_episodes
    kw = dict(env_kwargs or {})
    n = hp.n_envs
    manifest: dict[str, Any] = {
        "algo": hp.algo, "env_id": env_id, "maps": maps, "env_kwargs": kw, "seed": int(seed),
        "n_timesteps": steps, "policy": hp.policy, "normalize": hp.normalize, "n_envs": n,
        "vec_env": resolve_vec_env(vec_env, env_id, maps), "policy_kwargs": hp.policy_kwargs_text,
        "algo_kwargs": hp.algo_kwargs, "n_eval_episodes": int(n_eval_episodes), "conf": os.fspath(conf),
        "eval_freq": int(eval_freq), "checkpoint_freq": int(checkpoint_freq)}
    manifest = json.loads(json.dumps(manifest))  # as it reads back (tuples as lists), for the comparison
    out = ensure_output_dir(out_dir)
    ckpt: Path | None = None
    resumed_from: list[int] = []
    if resume and (out / MANIFEST).is_file():
        old = _read_manifest(out)
        _check_same_run(old, manifest, out)
        if _finished(old, out):
            return out, "finished"
        ckpt = latest_checkpoint(out)
        resumed_from = [int(s) for s in old.get("resumed_from", [])] if ckpt is not None else []
    state: dict[str, Any] = {}
    arrays: dict[str, np.ndarray] = {}
    best: dict[str, Any] = {"model": None, "norm": None}  # best_model.zip's bytes and normaliser, for checkpoints
    if ckpt is not None:
        state, arrays, best["model"] = _read_checkpoint(ckpt)
        best["norm"] = {k[len("best_norm/"):]: v for k, v in arrays.items() if k.startswith("best_norm/")} or None
        resumed_from.append(int(state["num_timesteps"]))

    def write_manifest(**progress: Any) -> None:
        text = json.dumps({**manifest, "finished": False, "resumed_from": resumed_from, **progress},
                          indent=2, sort_keys=True) + "\n"
        write_text(out / MANIFEST, text, force=True, what="run manifest")

    write_manifest()
    venv: Any
    raw_venv, vec_kind = make_training_vec_env(env_id, maps, kw, n, seed * _TRAIN_STREAM, vec_env)
    if state:  # each row's interrupted episode starts over (its steps before the checkpoint were trained on)
        _set_episode_counts(raw_venv, [len(r) for r in state["train_returns"]])
    venv = raw_venv
    eval_env: Any = DummyVecEnv([lambda: Monitor(SplitEnv(env_id, "validation", maps, kw, n_episodes=n_eval_episodes))])
    if vec_kind == "native":  # the training env's wrapper chain (VecMonitor), for SB3's normalisation sync
        with warnings.catch_warnings():  # the inner Monitor stays: the evaluation reads its episodes
            warnings.filterwarnings("ignore", message="The environment is already wrapped with a `Monitor`")
            eval_env = VecMonitor(eval_env)
    if hp.normalize:
        gamma = float(hp.algo_kwargs.get("gamma", 0.99))
        venv = VecNormalize(venv, gamma=gamma)
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False, gamma=gamma)
    model = algo_class(hp.algo)(hp.policy, venv, seed=int(seed), device="cpu", verbose=0,
                                policy_kwargs=hp.policy_kwargs, **hp.algo_kwargs)
    # SB3's default logger makes an empty tempdir/SB3-<time> folder on every learn(), even at verbose 0;
    # the run folder holds everything this runner records, so nothing is written outside it.
    model.set_logger(Logger(folder=None, output_formats=[]))
    if ckpt is not None:
        _restore_model(model, ckpt, state, arrays)

    class SaveBest(BaseCallback):
        def _on_step(self) -> bool:
            best["model"] = _model_bytes(self.model)
            write_bytes(out / "best_model.zip", best["model"], force=True, what="model file")
            if hp.normalize:
                best["norm"] = _normalizer_arrays(venv)
                _write_npz(out / "best_vecnormalize.npz", best["norm"], "normaliser file")
            return True

    class SameEpisodesEval(EvalCallback):
        """EvalCallback that scores the same validation episodes at every evaluation."""

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.curve: list[tuple[int, list[float]]] = []

        def _on_step(self) -> bool:
            due = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
            if due:
                self.eval_env.env_method("rewind")
            go_on = super()._on_step()
            if due:  # SB3 keeps the returns only with a log_path (a non-atomic npz): take them from Monitor
                rewards = self.eval_env.env_method("get_episode_rewards")[0]
                self.curve.append((self.num_timesteps, list(rewards[-self.n_eval_episodes:])))
            return go_on

    class TrainEpisodes(BaseCallback):
        """Every training episode's return per row, from the ``info["episode"]`` that Monitor and
        VecMonitor add when an episode ends (the same for both kinds of vec env)."""

        def __init__(self) -> None:
            super().__init__()
            self.returns: list[list[float]] = [[] for _ in range(n)]

        def _on_step(self) -> bool:
            for i, info in enumerate(self.locals.get("infos", [])):
                ep = info.get("episode")
                if ep is not None:
                    self.returns[i].append(float(ep["r"]))
            return True

    ev = SameEpisodesEval(eval_env, n_eval_episodes=n_eval_episodes, eval_freq=max(eval_freq // n, 1),
                          deterministic=True, callback_on_new_best=SaveBest(), verbose=0)
    episodes = TrainEpisodes()

    def write_curve() -> None:
        rows = [{"kind": "validation", "timesteps": int(t), "mean_return": float(np.mean(r)),
                 "std_return": float(np.std(r)), "episodes": len(r)}
                for t, r in ev.curve]
        for i in range(n):
            rows += [{"kind": f"train_env{i}", "timesteps": "", "mean_return": r, "std_return": "",
                      "episodes": 1} for r in episodes.returns[i]]
        _curve_writer(out / "learning_curve.csv", rows)

    def save_checkpoint() -> None:
        t = int(model.num_timesteps)
        st: dict[str, Any] = {
            "num_timesteps": t, "n_updates": int(model._n_updates), "episode_num": int(model._episode_num),
            "eval_n_calls": int(ev.n_calls), "best_mean_reward": float(ev.best_mean_reward),
            "last_mean_reward": float(ev.last_mean_reward), "curve": ev.curve, "train_returns": episodes.returns,
            "manifest": manifest}
        st_rng, arr = _rng_state(model)
        st.update(st_rng)
        if hp.normalize:
            arr.update(_rms_arrays("obs_rms", venv.obs_rms))
            arr.update(_rms_arrays("ret_rms", venv.ret_rms))
        if best["norm"] is not None:
            arr.update({f"best_norm/{k}": v for k, v in best["norm"].items()})
        if getattr(model, "replay_buffer", None) is not None:
            arr.update(_replay_arrays(model.replay_buffer))
        buf = io.BytesIO(_model_bytes(model))
        with zipfile.ZipFile(buf, "a", compression=zipfile.ZIP_DEFLATED) as z:
            z.writestr(_STATE, json.dumps(st))
            npz = io.BytesIO()
            np.savez(npz, **arr)  # type: ignore[arg-type]  # numpy stubs type **kwds as allow_pickle
            z.writestr(_ARRAYS, npz.getvalue())
            if best["model"] is not None:
                z.writestr(_BEST, best["model"])
        (out / "checkpoints").mkdir(exist_ok=True)
        write_bytes(out / "checkpoints" / f"step_{t}.zip", buf.getvalue(), force=True, what="checkpoint")
        write_curve()

    class Checkpoints(BaseCallback):
        """A checkpoint at the first rollout start at or after each multiple of ``checkpoint_freq``: there
        the last rollout has been trained on, so no collected step is lost by resuming from it."""

        def __init__(self, last: int) -> None:
            super().__init__()
            self.last = last

        def due(self) -> bool:
            t = int(self.model.num_timesteps)
            return checkpoint_freq > 0 and t // checkpoint_freq > self.last // checkpoint_freq

        def _on_rollout_start(self) -> None:
            if self.due():
                save_checkpoint()
                self.last = int(self.model.num_timesteps)

        def _on_step(self) -> bool:
            return True

    class Restore(BaseCallback):
        """After ``learn`` has reset the env: the checkpoint's normaliser statistics (that reset updated
        them once more) and RNG states, so the resumed run draws what the interrupted one would have."""

        def _on_training_start(self) -> None:
            if hp.normalize:
                _set_rms("obs_rms", venv.obs_rms, arrays)
                _set_rms("ret_rms", venv.ret_rms, arrays)
                self.model._last_obs = venv.normalize_obs(venv.get_original_obs())
            _set_rng_state(self.model, state, arrays)

        def _on_step(self) -> bool:
            return True

    callbacks: list[Any] = [ev, episodes]
    done = 0
    if state:
        done = int(state["num_timesteps"])
        ev.n_calls, ev.curve = int(state["eval_n_calls"]), [(int(t), list(r)) for t, r in state["curve"]]
        ev.best_mean_reward, ev.last_mean_reward = float(state["best_mean_reward"]), float(state["last_mean_reward"])
        episodes.returns = [list(map(float, r)) for r in state["train_returns"]]
        _restore_best_files(out, best, hp.normalize)
        callbacks.insert(0, Restore())
    ck = Checkpoints(done)
    callbacks.append(ck)
    if steps > done:
        model.learn(steps - done, callback=callbacks, progress_bar=progress_bar, reset_num_timesteps=not state)
        if ck.due():
            save_checkpoint()
    _save_model(model, out / "model.zip")
    if hp.normalize:
        _save_normalizer(venv, out / "vecnormalize.npz")
    write_curve()
    write_manifest(finished=True, timesteps_done=int(model.num_timesteps))
    return out, "resumed" if state else "trained"


def _restore_best_files(out: Path, best: dict[str, Any], normalize: bool) -> None:
    """best_model.zip / best_vecnormalize.npz as they were at the checkpoint (a later best is discarded)."""
    for name in ("best_model.zip", "best_vecnormalize.npz"):
        (out / name).unlink(missing_ok=True)
    if best["model"] is not None:
        write_bytes(out / "best_model.zip", best["model"], force=True, what="model file")
        if normalize and best["norm"] is not None:
            _write_npz(out / "best_vecnormalize.npz", best["norm"], "normaliser file")


def _restore_model(model: Any, ckpt: Path, state: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    """Weights and optimiser states (``set_parameters``: ``torch.load(weights_only=True)``), SAC's
    entropy coefficient and replay buffer, and SB3's counters, from a checkpoint."""
    from stable_baselines3.common.save_util import load_from_zip_file

    try:
        model.set_parameters(str(ckpt), exact_match=True, device="cpu")  # policy and optimizer state dicts
        _, _, variables = load_from_zip_file(str(ckpt), device="cpu", load_data=False)  # .pth members only
    except (zipfile.BadZipFile, KeyError, RuntimeError, EOFError, ValueError) as exc:
        raise ValueError(f"checkpoint {ckpt} is damaged or not of this run ({type(exc).__name__}); delete it "
                         "to resume from an older one") from None
    for name, value in (variables or {}).items():  # e.g. SAC's log_ent_coef, in place: its optimiser holds it
        if value is not None:
            getattr(model, name).data.copy_(value.data)
    if getattr(model, "replay_buffer", None) is not None:
        _set_replay(model.replay_buffer, arrays)
    model.num_timesteps = int(state["num_timesteps"])
    model._n_updates, model._episode_num = int(state["n_updates"]), int(state["episode_num"])


def _rng_state(model: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Python's, numpy's global, torch's and the action space's RNG states (JSON part, array part)."""
    import torch

    name, keys, pos, has_gauss, cached = np.random.get_state()  # the legacy tuple
    py = random.getstate()
    st = {"numpy_rng": [str(name), int(pos), int(has_gauss), float(cached)],
          "python_rng": [py[0], list(py[1]), py[2]],
          "action_space_rng": model.action_space.np_random.bit_generator.state}
    return st, {"torch_rng": torch.get_rng_state().numpy(), "numpy_rng_keys": np.asarray(keys)}


def _set_rng_state(model: Any, state: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    import torch

    name, pos, has_gauss, cached = state["numpy_rng"]
    np.random.set_state((name, arrays["numpy_rng_keys"], pos, has_gauss, cached))
    v, internal, gauss = state["python_rng"]
    random.setstate((v, tuple(internal), gauss))
    torch.set_rng_state(torch.from_numpy(arrays["torch_rng"].copy()))
    model.action_space.np_random.bit_generator.state = state["action_space_rng"]


def train_agent(algo: str, env_id: str, conf: str | os.PathLike[str], out_dir: str | os.PathLike[str], *,
                seed: int = 0, maps: str = "oracle", env_kwargs: dict[str, Any] | None = None,
                n_timesteps: int | None = None, eval_freq: int = 1000, n_eval_episodes: int = 5,
                checkpoint_freq: int = 0, progress_bar: bool = False, vec_env: str = "auto",
                resume: bool = False) -> Path:
    """Train ``algo`` on ``env_id``'s training split with the YAML block of ``conf``; returns the run folder.

    ``vec_env``: ``"auto"`` (the native batched env where it applies), ``"native"`` or ``"dummy"``
    (``auvgp_env.experiments.rl_vector``); the manifest records which ran. ``resume``: continue the
    run in ``out_dir`` from its latest checkpoint (module docstring, "Resume"); a finished run is
    left as it is, a different one (another algo, env, seed, YAML block, ...) is a ValueError naming
    the setting. Without ``resume`` the folder's files are replaced by a fresh run.
    """
    return train_or_resume(algo, env_id, conf, out_dir, seed=seed, maps=maps, env_kwargs=env_kwargs,
                           n_timesteps=n_timesteps, eval_freq=eval_freq, n_eval_episodes=n_eval_episodes,
                           checkpoint_freq=checkpoint_freq, progress_bar=progress_bar, vec_env=vec_env,
                           resume=resume)[0]

def _json_kwargs(text: str) -> dict[str, Any]:
    try:
        v = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"--env-kwargs must be a JSON object, e.g. '{{\"n_particles\": 30}}' ({exc.msg})") from None
    if not isinstance(v, dict):
        raise ValueError("--env-kwargs must be a JSON object, e.g. '{\"n_particles\": 30}'")
    return v


def add_cli_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``auvgp train-agent``."""
    p.add_argument("--algo", choices=ALGOS, default="ppo")
    p.add_argument("--env", required=True, help="env id, e.g. auvgp_env/FilterTuning-v1")
    p.add_argument("--conf", default="hyperparams/ppo.yml", help="hyperparameters in rl-zoo3's YAML layout")
    p.add_argument("--out", required=True, help="run folder (created; its files are replaced)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--maps", choices=MAP_SETTINGS, default="oracle",
                   help="split setting: 'oracle' (several terrains, true seabed as map) or the bundled 'ui'/'di' map")
    p.add_argument("--env-kwargs", type=_json_kwargs, default={}, help="other gym.make arguments as JSON")
    p.add_argument("--n-timesteps", type=int, default=None, help="override the YAML's n_timesteps")
    p.add_argument("--eval-freq", type=int, default=1000, help="validation every this many steps")
    p.add_argument("--n-eval-episodes", type=int, default=5)
    p.add_argument("--checkpoint-freq", type=int, default=0, help="checkpoint every this many steps (0: none)")
    p.add_argument("--progress-bar", action="store_true", help="tqdm/rich progress bar (needs rich)")
    p.add_argument("--vec-env", choices=VEC_ENVS, default="auto",
                   help="training vector env: the native batched one where it applies (auto), native, or dummy")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its latest checkpoint (a finished run is left as it is); "
                        "without it --out is trained afresh")


def cli_main(args: argparse.Namespace) -> int:
    """Run ``auvgp train-agent``."""
    out, what = train_or_resume(args.algo, args.env, args.conf, args.out, seed=args.seed, maps=args.maps,
                                env_kwargs=args.env_kwargs, n_timesteps=args.n_timesteps, eval_freq=args.eval_freq,
                                n_eval_episodes=args.n_eval_episodes, checkpoint_freq=args.checkpoint_freq,
                                progress_bar=args.progress_bar, vec_env=args.vec_env, resume=args.resume)
    if what == "finished":
        print(f"{out} holds a finished run of these settings; nothing to do (drop --resume to train it afresh)")
    else:
        man = _read_manifest(out)
        how = f" (resumed from step {man['resumed_from'][-1]})" if what == "resumed" else ""
        print(f"wrote {out}: {man['timesteps_done']} steps{how}")
    return 0
