"""Hyperparameter initialisation from the collapsed SGPR bound on a random subset of the data.

The data-scaled start of ``maps.svgp_model.init_hyperparameters`` (the default, close to the paper's
code) leaves the kernel far from where SVGP training ends: on the procedural seabeds the ELBO
optimum lies along a long ridge (Matérn-1/2 lengthscales of kilometres with a large
outputscale, i.e. a nearly Brownian surface), which Adam at lr 0.1 climbs by ~0.4 % of the
lengthscale per step. Both Adam and NGD training are then paced by that drift, not by q(u)
(measured in ``benchmarks/bench_map_train.py``).

``fit_collapsed_hyperparameters`` instead starts from the optimum of Titsias' (2009) collapsed
bound — the ELBO with q(u) at its closed-form optimum — on ``n_points`` random training points
with the inducing locations held at their initial values, by L-BFGS. That bound is GPyTorch's
own SGPR (``gpytorch.kernels.InducingPointKernel`` + ``ExactMarginalLogLikelihood``, whose
added loss is the trace term). It costs O(n·S²) per evaluation, a few tens of evaluations:
3 s at S = 256 on 2 048 points, about two minutes at the paper's S = 1000 on 8 000 points
(one CPU thread; measured in ``benchmarks/bench_map_train.py``). Whether it pays off depends
on the problem: it cut NGD's steps 3× at S = 256, changed nothing at S = 512, and at S = 1000
saved 10 steps but cost more wall time than it saved (docs/maps-training.md).

Inputs are the input *means* (the DI data), also for UI training: it is only a starting point.
"""

from __future__ import annotations

import copy
import math
import time
from typing import Any

import gpytorch
import numpy as np
import torch

from maps.svgp_model import SVGPModel

__all__ = ["fit_collapsed_hyperparameters"]


class _SGPR(gpytorch.models.ExactGP):
    """Exact-GP wrapper whose kernel is the SGPR (Titsias) low-rank kernel over fixed Z."""

    def __init__(self, x: torch.Tensor, y: torch.Tensor, mean: gpytorch.means.Mean, cov: gpytorch.kernels.Kernel,
                 lik: gpytorch.likelihoods.GaussianLikelihood, Z: torch.Tensor) -> None:
        super().__init__(x, y, lik)
        self.mean = mean
        self.cov = gpytorch.kernels.InducingPointKernel(cov, inducing_points=Z, likelihood=lik)
        self.cov.inducing_points.requires_grad_(False)

    def forward(self, x: torch.Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean(x), self.cov(x))


def fit_collapsed_hyperparameters(
    model: SVGPModel,
    likelihood: gpytorch.likelihoods.GaussianLikelihood,
    x: torch.Tensor,
    y: torch.Tensor,
    n_points: int = 2000,
    max_iter: int = 50,
    seed: int | np.random.Generator = 0,
) -> dict[str, Any]:
    """Set ``model``'s mean and kernel and ``likelihood``'s noise to the collapsed-bound optimum.

    Args:
        model: an ``maps.svgp_model.SVGPModel`` (its inducing locations Z are used and not changed;
            its current hyperparameters are the L-BFGS start).
        likelihood: its Gaussian likelihood.
        x: ``(N, 2)`` training inputs in the model's input units (standardised in ``train_map``).
        y: ``(N,)`` depths (m, up).
        n_points: size of the random subset (all N when N is smaller).
        max_iter: L-BFGS iterations (strong-Wolfe line search).
        seed: subset draw (int seed or ``numpy.random.Generator``).

    Returns:
        ``{"method", "n_points", "evaluations", "wall_s", "bound_per_datum", "fallback"}``. The
        fit runs on float64 copies; the result is copied into the model only if the bound and
        every parameter stayed finite, otherwise the start values are kept and ``fallback``
        says why (never an exception from inside GPyTorch).
    """
    t0 = time.perf_counter()
    if int(n_points) < 1 or int(max_iter) < 1:
        raise ValueError(f"n_points and max_iter must be >= 1, got {n_points}, {max_iter}")
    N = int(x.shape[0])
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    n = min(int(n_points), N)
    idx = torch.as_tensor(np.sort(rng.choice(N, n, replace=False)))
    xs = x[idx].detach().to(torch.float64)
    ys = y[idx].detach().to(torch.float64)
    mean = copy.deepcopy(model.mean).double()
    cov = copy.deepcopy(model.cov).double()
    lik = copy.deepcopy(likelihood).double()
    Z = model.variational_strategy.inducing_points.detach().to(torch.float64).clone()
    gp = _SGPR(xs, ys, mean, cov, lik, Z)
    evaluations, bound, fallback = _maximise_bound(gp, lik, xs, ys, int(max_iter))
    if fallback is None:
        with torch.no_grad():
            _copy_into(model.mean, mean)
            _copy_into(model.cov, cov)
            _copy_into(likelihood, lik)
    return {
        "method": "collapsed",
        "n_points": n,
        "max_iter": int(max_iter),
        "evaluations": evaluations,
        "wall_s": time.perf_counter() - t0,
        "bound_per_datum": bound,
        "fallback": fallback,
    }


def _maximise_bound(gp: _SGPR, lik: gpytorch.likelihoods.GaussianLikelihood, xs: torch.Tensor, ys: torch.Tensor,
                    max_iter: int) -> tuple[int, float, str | None]:
    """L-BFGS on the collapsed bound → ``(evaluations, bound per datum, fallback reason or None)``."""
    gp.train()
    lik.train()
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(lik, gp)
    params = [p for p in gp.parameters() if p.requires_grad]
    opt = torch.optim.LBFGS(params, lr=1.0, max_iter=max_iter, line_search_fn="strong_wolfe")
    evaluations = 0

    def closure() -> torch.Tensor:
        nonlocal evaluations
        evaluations += 1
        opt.zero_grad()
        loss = -mll(gp(xs), ys)
        loss.backward()
        return loss

    fallback: str | None = None
    bound = float("nan")
    try:
        # The SGPR kernel is low rank + diagonal: never let GPyTorch switch to CG for it.
        with gpytorch.settings.max_cholesky_size(10**9):
            opt.step(closure)
            with torch.no_grad():
                bound = float(mll(gp(xs), ys))
    except Exception as exc:  # noqa: BLE001 - any numerical failure keeps the start values
        fallback = f"collapsed-bound fit failed ({type(exc).__name__}: {exc}); kept the data-scaled start"
    finite = all(bool(torch.isfinite(p).all()) for p in params) and math.isfinite(bound)
    if fallback is None and not finite:
        fallback = "collapsed-bound fit left non-finite values; kept the data-scaled start"
    return evaluations, bound, fallback


def _copy_into(dst: torch.nn.Module, src: torch.nn.Module) -> None:
    """Copy ``src``'s parameters into ``dst`` (same structure), casting to ``dst``'s dtype."""
    for (name, p), (_, q) in zip(dst.named_parameters(), src.named_parameters()):
        p.copy_(q.to(p.dtype))
