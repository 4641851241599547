"""Model and optimiser set-up for SVGP map training (``maps.train``): the inducing-point start,
the GPyTorch model on the training device, the hyperparameter start (data-scaled or the
collapsed-bound fit) and the optimisers (Adam, or NGD for q(u) with Adam for the rest).

All of it works in training units (standardised inputs when ``maps.train`` asks for them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gpytorch
import numpy as np
import torch
from numpy.typing import NDArray

from maps.hyper_init import fit_collapsed_hyperparameters
from maps.inducing import init_inducing
from maps.svgp_model import SVGPModel, init_hyperparameters, make_model
from maps.train_data import note

__all__ = ["Optimisers", "build_model", "start_hyperparameters", "make_optimisers", "training_nbytes"]

# Float copies per S x S matrix in one training step (K_ZZ, its Cholesky factor, the variational
# Cholesky factor with its gradient and two Adam moments, autograd's saved tensors) and per
# (minibatch point, inducing point) (K_xZ, the whitened solve, their gradients). Sized from peak
# RSS growth: S=2000, m=4000 float64 1.38 GB (estimate 1.54 GB); S=3000 float32 1.16 GB (1.44 GB).
_SS_COPIES = 24
_MS_COPIES = 12


def training_nbytes(num_inducing: int, batch_size: int, n_hyper: int = 0, itemsize: int = 8) -> float:
    """Estimated peak memory (bytes) of one SVGP training step with S inducing points, m-point minibatches.

    ``n_hyper`` > 0 adds the collapsed-bound start (an ``n_hyper x S`` kernel and its solves).
    A float, so ``--inducing 1e7`` is estimated, not overflowed.
    """
    S, m = float(num_inducing), float(batch_size)
    return itemsize * (_SS_COPIES * S * S + _MS_COPIES * m * S + 4.0 * float(n_hyper) * S)


def build_model(
    xs: NDArray[np.float64],
    num_inducing: int,
    *,
    inducing_init: str,
    nu: float,
    ard: bool,
    natural: bool,
    dtype: torch.dtype,
    device: torch.device,
    rng: np.random.Generator,
) -> tuple[SVGPModel, gpytorch.likelihoods.GaussianLikelihood]:
    """The SVGP model and likelihood with S inducing points started by ``inducing_init`` on ``xs``."""
    Z0 = init_inducing(xs, num_inducing, inducing_init, seed=rng, nu=nu)
    model, lik = make_model(torch.as_tensor(Z0), nu=nu, ard=ard, natural=natural, dtype=dtype)
    return model.to(device), lik.to(device)


def start_hyperparameters(
    model: SVGPModel,
    lik: gpytorch.likelihoods.GaussianLikelihood,
    xy_t: torch.Tensor,
    z_t: torch.Tensor,
    *,
    method: str,
    n_points: int | None,
    iters: int,
    rng: np.random.Generator,
    messages: list[str],
) -> dict[str, Any]:
    """Start mean, kernel and noise: data-scaled, then for ``"collapsed"`` the collapsed-bound fit.

    ``n_points`` None takes max(2000, 8 S). → the ``metadata["hyper_init"]`` record.
    """
    init_hyperparameters(model, lik, xy_t, z_t)
    if method != "collapsed":
        return {"method": "scaled"}
    n_hyper = n_points if n_points is not None else max(2000, 8 * model.num_inducing)
    info = fit_collapsed_hyperparameters(model, lik, xy_t, z_t, n_points=n_hyper, max_iter=iters, seed=rng)
    if info["fallback"]:
        note(info["fallback"], messages)
    return info


@dataclass
class Optimisers:
    """The training objective and its optimisers; ``ngd`` is the natural-gradient one (or None)."""

    mll: gpytorch.mlls.VariationalELBO
    optims: list[torch.optim.Optimizer]
    ngd: gpytorch.optim.NGD | None

    def zero_grad(self) -> None:
        """Clear every optimiser's gradients."""
        for opt in self.optims:
            opt.zero_grad(set_to_none=True)

    def step(self) -> None:
        """One step of every optimiser."""
        for opt in self.optims:
            opt.step()


def make_optimisers(
    model: SVGPModel,
    lik: gpytorch.likelihoods.GaussianLikelihood,
    *,
    num_data: int,
    natural: bool,
    lr: float,
    ngd_lr: float,
) -> Optimisers:
    """Puts model and likelihood in train mode → the ``VariationalELBO`` on N points and its optimisers.

    Adam (``lr``) on everything, or with ``natural`` NGD (``ngd_lr``) on q(u) and Adam on the rest.
    """
    model.train()
    lik.train()
    mll = gpytorch.mlls.VariationalELBO(lik, model, num_data=num_data)
    if not natural:
        adam = torch.optim.Adam(list(model.parameters()) + list(lik.parameters()), lr=lr)
        return Optimisers(mll, [adam], None)
    # NGD only on the natural parameters: GPyTorch's variational_parameters() also holds the
    # inducing locations, for which the NGD update (grad × N × lr) is a plain, far too large
    # gradient step; they stay with Adam as in the paper.
    var_params = list(model.variational_strategy._variational_distribution.parameters())
    var_ids = {id(p) for p in var_params}
    rest = [p for p in list(model.parameters()) + list(lik.parameters()) if id(p) not in var_ids]
    ngd = gpytorch.optim.NGD(var_params, num_data=num_data, lr=ngd_lr)
    adam = torch.optim.Adam(rest, lr=lr)
    return Optimisers(mll, [ngd, adam], ngd)
