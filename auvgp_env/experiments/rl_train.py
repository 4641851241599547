"""``auvgp train-agent``: train an SB3 PPO/SAC policy on the training split, select it on validation.

A run folder (``--out``) holds, each written atomically:

| file | what |
|---|---|
| ``manifest.json`` | algo, env id, env kwargs, map setting, hyperparameters, seed, steps: what ``load_run`` needs to rebuild the policy |
| ``model.zip`` | the final SB3 model (``model.save``; also ``PPO.load``-able by SB3 users) |
| ``best_model.zip`` | the model with the best mean validation return so far (``EvalCallback``) |
| ``vecnormalize.npz`` / ``best_vecnormalize.npz`` | the observation normaliser's statistics when ``normalize: true`` (npz, not SB3's pickle) |
| ``checkpoints/step_<n>.zip`` | every ``--checkpoint-freq`` steps (0: none) |
| ``learning_curve.csv`` | validation mean/std return per evaluation and every training episode's return (Monitor); env rewards, so metres unless ``reward_scale`` is set |

Training envs: ``n_envs`` rows of the ``train`` split (row ``i`` takes episodes
``seed·10⁵ + i, + n_envs, ...``): the id's native batched vector env when the split has one
seabed (``--maps ui`` / ``di``), else ``SplitEnv``\\ s under ``Monitor`` in a ``DummyVecEnv``
(``--vec-env``, ``auvgp_env.experiments.rl_vector``). Validation:
the first ``--n-eval-episodes`` episodes of ``validation``, the same ones at every evaluation.
``test`` is never read here. Loading (``load_run``) builds a fresh model from the manifest and
loads only the weights (``set_parameters``: ``torch.load(weights_only=True)``), so no pickle is
read; a missing or damaged model file is a one-line error.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from auvgp_env.experiments.rl_config import ALGOS, Hyperparams, algo_class, load_hyperparams, parse_policy_kwargs
from auvgp_env.experiments.rl_envs import SplitEnv
from auvgp_env.experiments.rl_vector import VEC_ENVS, make_training_vec_env
from auvgp_env.experiments.splits import MAP_SETTINGS, split_episodes
from auvgp_env.fileio import atomic_write, ensure_output_dir, open_npz, read_text, write_text

__all__ = ["train_agent", "load_run", "ModelPolicy", "add_cli_arguments", "cli_main"]

MANIFEST = "manifest.json"
_TRAIN_STREAM = 100_000  # episode-index offset per training seed, so seeds see different episodes


def _save_model(model: Any, path: Path) -> None:
    buf = io.BytesIO()
    model.save(buf)
    atomic_write(path, lambda f: f.write(buf.getvalue()), force=True, what="model file")


def _save_normalizer(venv: Any, path: Path) -> None:
    """The observation statistics of a ``VecNormalize`` (a Box's or each key of a Dict's) as npz."""
    rms = venv.obs_rms
    arrays: dict[str, np.ndarray] = {"clip_obs": np.array(venv.clip_obs), "epsilon": np.array(venv.epsilon)}
    items = rms.items() if isinstance(rms, dict) else [("", rms)]
    for k, r in items:
        arrays[f"mean/{k}"] = np.asarray(r.mean)
        arrays[f"var/{k}"] = np.asarray(r.var)

    def write(f: Any) -> None:
        np.savez(f, **arrays)  # type: ignore[arg-type]  # numpy stubs type **kwds as allow_pickle

    atomic_write(path, write, force=True, what="normaliser file")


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


def train_agent(algo: str, env_id: str, conf: str | os.PathLike[str], out_dir: str | os.PathLike[str], *,
                seed: int = 0, maps: str = "oracle", env_kwargs: dict[str, Any] | None = None,
                n_timesteps: int | None = None, eval_freq: int = 1000, n_eval_episodes: int = 5,
                checkpoint_freq: int = 0, progress_bar: bool = False, vec_env: str = "auto") -> Path:
    """Train ``algo`` on ``env_id``'s training split with the YAML block of ``conf``; returns the run folder.

    ``vec_env``: ``"auto"`` (the native batched env where it applies), ``"native"`` or ``"dummy"``
    (``auvgp_env.experiments.rl_vector``); the manifest records which ran.
    """
    from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

    for name, v, lo in (("n_timesteps", 1 if n_timesteps is None else n_timesteps, 1), ("eval_freq", eval_freq, 1),
                        ("checkpoint_freq", checkpoint_freq, 0)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    hp: Hyperparams = load_hyperparams(conf, env_id, algo)
    steps = int(n_timesteps or hp.n_timesteps)
    if maps not in MAP_SETTINGS:
        raise ValueError(f"unknown map setting {maps!r}; valid: {', '.join(MAP_SETTINGS)}")
    split_episodes("validation", n_eval_episodes, maps)  # validates n_eval_episodes
    out = ensure_output_dir(out_dir)
    kw = dict(env_kwargs or {})
    n = hp.n_envs

    venv: Any
    venv, vec_kind = make_training_vec_env(env_id, maps, kw, n, seed * _TRAIN_STREAM, vec_env)
    eval_env: Any = DummyVecEnv([lambda: Monitor(SplitEnv(env_id, "validation", maps, kw, n_episodes=n_eval_episodes))])
    if vec_kind == "native":  # the training env's wrapper chain (VecMonitor), for SB3's normalisation sync
        with warnings.catch_warnings():  # the inner Monitor stays: the evaluation reads its episodes
            warnings.filterwarnings("ignore", message="The environment is already wrapped with a `Monitor`")
            eval_env = VecMonitor(eval_env)
    if hp.normalize:
        gamma = float(hp.algo_kwargs.get("gamma", 0.99))
        venv = VecNormalize(venv, gamma=gamma)
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False, gamma=gamma)
    manifest = {"algo": hp.algo, "env_id": env_id, "maps": maps, "env_kwargs": kw, "seed": int(seed),
                "n_timesteps": steps, "policy": hp.policy, "normalize": hp.normalize, "n_envs": n, "vec_env": vec_kind,
                "policy_kwargs": hp.policy_kwargs_text, "algo_kwargs": hp.algo_kwargs,
                "n_eval_episodes": int(n_eval_episodes), "conf": os.fspath(conf)}
    write_text(out / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True) + "\n", force=True, what="run manifest")
    model = algo_class(hp.algo)(hp.policy, venv, seed=int(seed), device="cpu", verbose=0,
                                policy_kwargs=hp.policy_kwargs, **hp.algo_kwargs)

    class SaveBest(BaseCallback):
        def _on_step(self) -> bool:
            _save_model(self.model, out / "best_model.zip")
            if hp.normalize:
                _save_normalizer(venv, out / "best_vecnormalize.npz")
            return True

    class SameEpisodesEval(EvalCallback):
        """EvalCallback that scores the same validation episodes at every evaluation."""

        curve: list[tuple[int, list[float]]] = []

        def _on_step(self) -> bool:
            due = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
            if due:
                self.eval_env.env_method("rewind")
            go_on = super()._on_step()
            if due:  # SB3 keeps the returns only with a log_path (a non-atomic npz): take them from Monitor
                rewards = self.eval_env.env_method("get_episode_rewards")[0]
                self.curve.append((self.num_timesteps, list(rewards[-self.n_eval_episodes:])))
            return go_on

    class Checkpoints(BaseCallback):
        def _on_step(self) -> bool:
            if checkpoint_freq > 0 and self.num_timesteps % checkpoint_freq < n:
                (out / "checkpoints").mkdir(exist_ok=True)
                _save_model(self.model, out / "checkpoints" / f"step_{self.num_timesteps}.zip")
            return True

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
    model.learn(steps, callback=[ev, Checkpoints(), episodes], progress_bar=progress_bar)
    _save_model(model, out / "model.zip")
    if hp.normalize:
        _save_normalizer(venv, out / "vecnormalize.npz")
    rows = [{"kind": "validation", "timesteps": int(t), "mean_return": float(np.mean(r)),
             "std_return": float(np.std(r)), "episodes": len(r)}
            for t, r in ev.curve]
    for i in range(n):
        rows += [{"kind": f"train_env{i}", "timesteps": "", "mean_return": r, "std_return": "",
                  "episodes": 1} for r in episodes.returns[i]]
    _curve_writer(out / "learning_curve.csv", rows)
    return out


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


def cli_main(args: argparse.Namespace) -> int:
    """Run ``auvgp train-agent``."""
    out = train_agent(args.algo, args.env, args.conf, args.out, seed=args.seed, maps=args.maps,
                      env_kwargs=args.env_kwargs, n_timesteps=args.n_timesteps, eval_freq=args.eval_freq,
                      n_eval_episodes=args.n_eval_episodes, checkpoint_freq=args.checkpoint_freq,
                      progress_bar=args.progress_bar, vec_env=args.vec_env)
    print(f"wrote {out}")
    return 0
