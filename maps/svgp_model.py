"""The SVGP model of the paper: GPyTorch ``ApproximateGP`` over xy → z with a scaled Matérn kernel.

Attribute names (``mean``, ``cov``) follow the layout of the paper's public code so that its
checkpoints load with ``load_state_dict`` (see ``maps.svgp_map``). Model, likelihood and the
objective are kept apart as in GPyTorch: this module builds the first two; ``maps.train`` owns
the objective and the loop. ``SVGPParameters`` is what the fast predictors read from a trained
map (``maps.svgp_map.SVGPMap`` has it), stated here, below both, so neither imports the other.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import gpytorch
import numpy as np
import torch
from numpy.typing import NDArray

__all__ = ["SVGPModel", "SVGPParameters", "make_model", "init_hyperparameters"]


class SVGPModel(gpytorch.models.ApproximateGP):
    """Whitened SVGP with learned inducing locations, constant mean and ``ScaleKernel(Matern(nu))``.

    Args:
        inducing_points: ``(S, 2)`` initial inducing locations in the map frame (m).
        nu: Matérn smoothness, one of 0.5, 1.5, 2.5 (paper: 0.5).
        ard: one lengthscale per axis (x, y) instead of a shared one.
        natural: use ``NaturalVariationalDistribution`` (for ``gpytorch.optim.NGD``) instead of
            the Cholesky parameterisation trained by Adam.
        learn_inducing_locations: learn Z jointly with the hyperparameters (paper: yes).
    """

    def __init__(
        self,
        inducing_points: torch.Tensor,
        nu: float = 0.5,
        ard: bool = True,
        natural: bool = False,
        learn_inducing_locations: bool = True,
    ) -> None:
        if nu not in (0.5, 1.5, 2.5):
            raise ValueError(f"Matérn nu must be 0.5, 1.5 or 2.5, got {nu}")
        inducing_points = torch.as_tensor(inducing_points)
        if inducing_points.ndim != 2 or inducing_points.shape[1] != 2:
            raise ValueError(f"inducing_points must have shape (S, 2), got {tuple(inducing_points.shape)}")
        S = inducing_points.shape[0]
        if natural:
            dist = gpytorch.variational.NaturalVariationalDistribution(S)
        else:
            dist = gpytorch.variational.CholeskyVariationalDistribution(S)
        strategy = gpytorch.variational.VariationalStrategy(
            self, inducing_points, dist, learn_inducing_locations=learn_inducing_locations
        )
        super().__init__(strategy)
        self.nu = float(nu)
        self.ard = bool(ard)
        self.natural = bool(natural)
        self.mean = gpytorch.means.ConstantMean()
        self.cov = gpytorch.kernels.ScaleKernel(
            gpytorch.kernels.MaternKernel(nu=nu, ard_num_dims=2 if ard else None)
        )

    @property
    def num_inducing(self) -> int:
        """Number of inducing points S."""
        return int(self.variational_strategy.inducing_points.shape[0])

    def forward(self, x: torch.Tensor) -> gpytorch.distributions.MultivariateNormal:
        """Prior over f at ``x`` ``(n, 2)`` (map frame, m)."""
        return gpytorch.distributions.MultivariateNormal(self.mean(x), self.cov(x))


def make_model(
    inducing_points: torch.Tensor,
    nu: float = 0.5,
    ard: bool = True,
    natural: bool = False,
    dtype: torch.dtype = torch.float64,
) -> tuple[SVGPModel, gpytorch.likelihoods.GaussianLikelihood]:
    """A fresh (model, Gaussian likelihood) pair in ``dtype``."""
    model = SVGPModel(torch.as_tensor(inducing_points, dtype=dtype), nu=nu, ard=ard, natural=natural).to(dtype)
    likelihood = gpytorch.likelihoods.GaussianLikelihood().to(dtype)
    return model, likelihood


def init_hyperparameters(
    model: SVGPModel,
    likelihood: gpytorch.likelihoods.GaussianLikelihood,
    xy: torch.Tensor,
    z: torch.Tensor,
) -> None:
    """Data-scaled starting values, so that training in raw metres starts well conditioned.

    Constant mean = mean depth, outputscale = depth variance, lengthscale = 1/10 of the
    larger side of the extent, noise = 1 % of the depth variance (floored at 1 cm²).
    """
    with torch.no_grad():
        zvar = float(torch.var(z)) if z.numel() > 1 else 1.0
        zvar = max(zvar, 1e-4)
        span = float((xy.max(0).values - xy.min(0).values).max()) if xy.numel() else 1.0
        model.mean.constant.fill_(float(z.mean()) if z.numel() else 0.0)
        model.cov.outputscale = zvar
        model.cov.base_kernel.lengthscale = max(span / 10.0, 1e-3)
        likelihood.noise = max(0.01 * zvar, 1e-4)


@runtime_checkable
class SVGPParameters(Protocol):
    """What the fast predictors read from an SVGP map (``maps.svgp_map.SVGPMap`` has all of it).

    ``extent`` ``(xmin, xmax, ymin, ymax)`` and ``inducing_points`` ``(S, 2)`` in the map frame
    (m); ``constant_mean`` (m), ``outputscale`` and ``noise`` (m²), ``lengthscale`` ``(2,)`` (m).
    """

    model: SVGPModel

    @property
    def extent(self) -> tuple[float, float, float, float]: ...

    @property
    def inducing_points(self) -> NDArray[np.float64]: ...

    @property
    def constant_mean(self) -> float: ...

    @property
    def outputscale(self) -> float: ...

    @property
    def lengthscale(self) -> NDArray[np.float64]: ...

    @property
    def noise(self) -> float: ...
