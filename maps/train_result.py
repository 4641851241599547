"""The result of SVGP map training (``maps.train``): the trained model converted back to metres
and float64, and the map's metadata record (what was trained on, how, and how it ended).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gpytorch
import numpy as np
import torch
from numpy.typing import NDArray

from maps.svgp_model import SVGPModel, make_model
from maps.train_data import TrainingData, fingerprint
from maps.train_loop import LoopResult

__all__ = ["to_metres", "targets_to_metres", "finish_model", "map_metadata"]


def to_metres(
    model: SVGPModel, mu: NDArray[np.float64], sc: float, natural: bool, dtype: torch.dtype, device: torch.device
) -> SVGPModel:
    """The same GP in metres: Z = μ + σ Z', ℓ = σ ℓ'; the whitened q(u), mean and scales are unchanged."""
    state = model.state_dict()
    Zs = model.variational_strategy.inducing_points.detach()
    ls = model.cov.base_kernel.lengthscale.detach()
    Z = torch.as_tensor(mu, dtype=dtype, device=device) + sc * Zs
    out, _ = make_model(Z, nu=model.nu, ard=model.ard, natural=natural, dtype=dtype)
    out = out.to(device)
    state = {k: v for k, v in state.items() if k != "variational_strategy.inducing_points"}
    missing, unexpected = out.load_state_dict(state, strict=False)
    if unexpected or set(missing) - {"variational_strategy.inducing_points"}:
        raise RuntimeError(f"internal: state mismatch converting to metres ({missing}, {unexpected})")
    with torch.no_grad():
        out.variational_strategy.inducing_points.copy_(Z)
        out.cov.base_kernel.lengthscale = sc * ls
    return out


def targets_to_metres(model: SVGPModel, lik: gpytorch.likelihoods.GaussianLikelihood, mu_z: float,
                      sc_z: float) -> None:
    """In place: the GP of z-scored targets as the GP of depths z = μ_z + s_z z' (m).

    Constant mean c = μ_z + s_z c', outputscale σ² = s_z² σ'², noise = s_z² n'. The whitened
    q(u) is unchanged: f − c = k(x, Z) L⁻ᵀ m scales by s_z when K does by s_z² (L by s_z).
    """
    if mu_z == 0.0 and sc_z == 1.0:
        return
    with torch.no_grad():
        model.mean.constant.copy_(mu_z + sc_z * model.mean.constant.detach())
        model.cov.outputscale = (sc_z * sc_z) * model.cov.outputscale.detach()
        lik.noise = (sc_z * sc_z) * lik.noise.detach()


def finish_model(
    model: SVGPModel,
    lik: gpytorch.likelihoods.GaussianLikelihood,
    td: TrainingData,
    *,
    standardized: bool,
    natural: bool,
    device: torch.device,
) -> tuple[SVGPModel, gpytorch.likelihoods.GaussianLikelihood]:
    """The trained model and likelihood in float64, converted to metres, in eval mode."""
    # The map is always float64: float32 is a training-speed choice only, and map-frame
    # coordinates (possibly large, e.g. UTM) need float64 resolution once back in metres.
    model, lik = model.double(), lik.double()
    if standardized:
        model = to_metres(model, td.mu_xy, td.scale_xy, natural, torch.float64, device)
    targets_to_metres(model, lik, td.mu_z, td.scale_z)
    model.eval()
    lik.eval()
    return model, lik


def map_metadata(
    cfg: Mapping[str, Any],
    td: TrainingData,
    loop: LoopResult,
    *,
    hyper_info: dict[str, Any],
    wall_s: float,
    final_full_elbo: float | None,
    messages: list[str],
) -> dict[str, Any]:
    """The map's metadata from the training settings ``cfg`` (``dataclasses.asdict`` of a
    ``maps.train.TrainConfig``), the data and the loop's result. ELBOs are per datum."""
    data = td.data
    natural = cfg["optimizer"] == "ngd"
    smoothed = loop.crit.smoothed()
    final_sm = -float(smoothed[0]) if smoothed is not None else float("nan")
    decay = cfg["ngd_decay_steps"]
    return {
        "kernel": "matern",
        "nu": float(cfg["nu"]),
        "ard": bool(cfg["ard"]),
        "num_inducing": int(td.num_inducing),
        "num_inducing_requested": int(cfg["num_inducing"]),
        "extent": [
            float(data.xy[:, 0].min()),
            float(data.xy[:, 0].max()),
            float(data.xy[:, 1].min()),
            float(data.xy[:, 1].max()),
        ],
        "input_mode": "ui" if td.ui else "di",
        "data_fingerprint": fingerprint(data.xy, data.z, data.cov_xy if td.ui else None),
        "n_train": int(td.n),
        "n_input": int(data.n_input),
        "n_dropped_nonfinite": int(data.n_dropped_nonfinite),
        "n_cov_repaired": int(data.n_cov_repaired),
        "batch_size": int(td.batch_size),
        "lr": float(cfg["lr"]),
        "steps": int(loop.step),
        "final_elbo": float(final_sm),
        "final_minibatch_elbo": float(loop.last_elbo),
        "final_full_elbo": final_full_elbo,
        "best_elbo": float(-loop.best_loss) if math.isfinite(loop.best_loss) else float("nan"),
        "best_step": int(loop.best_step),
        "wall_s": float(wall_s),
        "optimizer": cfg["optimizer"],
        "ngd_lr": float(cfg["ngd_lr"]) if natural else None,
        "ngd_decay_steps": (float(decay) if decay is not None else None) if natural else None,
        "inducing_init": cfg["inducing_init"],
        "hyper_init": hyper_info,
        "seed": int(cfg["seed"]),
        "dtype": cfg["dtype"],
        "precision_fallback": None,
        "input_standardization": (
            {"mean_m": [float(v) for v in td.mu_xy], "scale_m": float(td.scale_xy)}
            if cfg["standardize_inputs"] else None
        ),
        # The optimiser saw (z - mean_m) / scale_m; the stored map is in metres (converted exactly).
        "target_standardization": (
            {"mean_m": float(td.mu_z), "scale_m": float(td.scale_z)} if td.zs is not None else None
        ),
        "stopped_by": loop.stopped_by,
        "stopping": {
            "rule": "botorch.ExpMAStoppingCriterion",
            "on": "negative ELBO per datum",
            "n_window": int(cfg["stop_n_window"]),
            "eta": float(cfg["stop_eta"]),
            "rel_tol": float(cfg["stop_rel_tol"]),
            "max_steps": int(cfg["max_steps"]),
            "enabled": bool(cfg["use_stopping"]),
        },
        "elbo_trace": loop.trace.as_metadata(cfg["trace_every"], cfg["full_elbo_every"]),
        "messages": messages,
    }
