"""Hyperparameters of ``auvgp train-agent``: rl-zoo3's YAML layout, read strictly.

The file maps env ids to a block of settings (``hyperparams/ppo.yml``); a block holds
``n_timesteps``, ``policy``, ``normalize`` (true: ``VecNormalize`` of observations and
rewards), ``n_envs``, ``policy_kwargs`` (rl-zoo3's ``"dict(...)"`` string or a mapping) and the
algorithm's constructor arguments (introspected from SB3's ``PPO`` / ``SAC``). Any other key is
a ``ValueError`` that names it and the valid keys — a typo never silently falls back to a
default. ``policy_kwargs`` is parsed without ``eval``: only ``dict(...)``, literals and the
activation functions ``nn.ReLU``, ``nn.Tanh``, ``nn.ELU``, ``nn.LeakyReLU`` are accepted.
"""

from __future__ import annotations

import ast
import inspect
import os
from dataclasses import dataclass, field
from typing import Any

import yaml

from auvgp_env.fileio import read_text

__all__ = ["ALGOS", "Hyperparams", "algo_class", "load_hyperparams", "parse_policy_kwargs", "META_KEYS"]

ALGOS = ("ppo", "sac")
META_KEYS = ("n_timesteps", "policy", "normalize", "n_envs", "policy_kwargs")
# rl-zoo3 keys this runner does not implement: refused by name rather than ignored.
_UNSUPPORTED = ("frame_stack", "env_wrapper", "callback", "vec_env_wrapper", "normalize_kwargs", "n_eval_envs")
_NOT_FROM_YAML = {"self", "policy", "env", "tensorboard_log", "verbose", "seed", "device", "_init_setup_model",
                  "policy_kwargs"}
_ACTIVATIONS = ("ReLU", "Tanh", "ELU", "LeakyReLU")


def algo_class(algo: str) -> Any:
    """The SB3 class of ``algo`` (``"ppo"`` or ``"sac"``)."""
    from stable_baselines3 import PPO, SAC  # heavy (torch); only the commands that train need it

    table = {"ppo": PPO, "sac": SAC}
    if algo not in table:
        raise ValueError(f"unknown algorithm {algo!r}; valid: {', '.join(ALGOS)}")
    return table[algo]


def _algo_keys(algo: str) -> set[str]:
    return set(inspect.signature(algo_class(algo).__init__).parameters) - _NOT_FROM_YAML


def _literal(node: ast.AST) -> Any:
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args:
        return {kw.arg: _literal(kw.value) for kw in node.keywords if kw.arg is not None}
    if isinstance(node, ast.Attribute) and node.attr in _ACTIVATIONS:
        import torch.nn as nn

        return getattr(nn, node.attr)
    if isinstance(node, ast.Dict):
        return {_literal(k): _literal(v) for k, v in zip(node.keys, node.values) if k is not None}
    if isinstance(node, (ast.List, ast.Tuple)):
        items = [_literal(e) for e in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return -_literal(node.operand)
    if isinstance(node, ast.Constant):
        return node.value
    raise ValueError(f"policy_kwargs: {ast.unparse(node)!r} is not allowed; use dict(...), numbers, strings, "
                     f"lists and nn.{'/nn.'.join(_ACTIVATIONS)}")


def parse_policy_kwargs(value: Any) -> dict[str, Any]:
    """rl-zoo3's ``policy_kwargs`` string (``"dict(net_arch=[64, 64])"``) or a mapping, as a dict; no ``eval``."""
    if value is None:
        return {}
    if isinstance(value, dict):
        return dict(value)
    if not isinstance(value, str):
        raise ValueError(f"policy_kwargs must be a string like \"dict(net_arch=[64, 64])\" or a mapping, got {value!r}")
    try:
        tree = ast.parse(value.strip(), mode="eval")
    except SyntaxError as exc:
        raise ValueError(f"policy_kwargs {value!r} is not a Python expression: {exc.msg}") from None
    out = _literal(tree.body)
    if not isinstance(out, dict):
        raise ValueError(f"policy_kwargs {value!r} must be a dict(...)")
    return out


@dataclass(frozen=True)
class Hyperparams:
    """One env's block: the runner's settings and the algorithm's keyword arguments."""

    algo: str
    env_id: str
    n_timesteps: int
    policy: str
    normalize: bool
    n_envs: int
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    algo_kwargs: dict[str, Any] = field(default_factory=dict)
    policy_kwargs_text: str = ""


def load_hyperparams(path: str | os.PathLike[str], env_id: str, algo: str) -> Hyperparams:
    """The block of ``env_id`` in the rl-zoo3 YAML file ``path``; ValueError for unknown keys or ids."""
    algo = algo.lower()
    allowed_algo = _algo_keys(algo)
    data = yaml.safe_load(read_text(path, what="hyperparameter file"))
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of env ids to hyperparameters (rl-zoo3 layout)")
    if env_id not in data:
        raise ValueError(f"{path}: no hyperparameters for {env_id!r}; the file has {', '.join(map(str, data))}")
    block = data[env_id]
    if not isinstance(block, dict):
        raise ValueError(f"{path}: the block of {env_id!r} must be a mapping of settings")
    unsupported = sorted(set(block) & set(_UNSUPPORTED))
    if unsupported:
        raise ValueError(f"{path} [{env_id}]: rl-zoo3 key(s) {unsupported} are not supported by auvgp train-agent")
    unknown = sorted(set(block) - set(META_KEYS) - allowed_algo)
    if unknown:
        raise ValueError(f"{path} [{env_id}]: unknown key(s) {unknown} for {algo}; valid keys: "
                         f"{', '.join(sorted(set(META_KEYS) | allowed_algo))}")
    n_t = block.get("n_timesteps", 10_000)
    n_envs = block.get("n_envs", 1)
    for name, v in (("n_timesteps", n_t), ("n_envs", n_envs)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 1 or v != int(v):
            raise ValueError(f"{path} [{env_id}]: {name} must be a positive integer, got {v!r}")
    normalize = block.get("normalize", False)
    if not isinstance(normalize, bool):
        raise ValueError(f"{path} [{env_id}]: normalize must be true or false (normalize_kwargs are not supported)")
    pk_text = block.get("policy_kwargs")
    return Hyperparams(algo=algo, env_id=env_id, n_timesteps=int(n_t), policy=str(block.get("policy", "MlpPolicy")),
                       normalize=normalize, n_envs=int(n_envs), policy_kwargs=parse_policy_kwargs(pk_text),
                       algo_kwargs={k: v for k, v in block.items() if k not in META_KEYS},
                       policy_kwargs_text="" if pk_text is None else str(pk_text))
