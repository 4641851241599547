"""Validation of SVGP map parameters, on load (``SVGPMap.load``) and on import (``auvgp import-map``).

A map file can be well-formed and still unusable: a NaN mean, an inf length-scale or inducing
point, a singular variational covariance or an inverted extent used to be accepted and then
gave RMSEs of hundreds of km, a constant raster, or GPyTorch's ``NanError``/``NotPSDError``
deep in a run. These checks turn each into one ``ValueError`` naming the file and the parameter.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gpytorch
import torch

from maps.svgp_model import SVGPModel

__all__ = ["check_extent", "check_finite_tensors", "check_map_parameters"]

_CHOL = "variational_strategy._variational_distribution.chol_variational_covar"


def check_extent(ext: Any) -> list[float]:
    """An ordered, finite, non-degenerate ``[xmin, xmax, ymin, ymax]`` (m), else ValueError.

    An inverted extent made the raster predictor return one value everywhere; a zero-area one
    is a map of no data.
    """
    try:
        vals = [float(v) for v in ext]
    except (TypeError, ValueError):
        vals = []
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"map extent must be 4 finite numbers (xmin, xmax, ymin, ymax) in m, got {ext!r}")
    xmin, xmax, ymin, ymax = vals
    if not (xmin < xmax and ymin < ymax):
        raise ValueError(f"map extent must be ordered with positive area, xmin < xmax and ymin < ymax (m), got "
                         f"{vals}; pass --extent XMIN XMAX YMIN YMAX in that order")
    return vals


def check_finite_tensors(tensors: Mapping[str, torch.Tensor], source: str, what: str) -> None:
    """ValueError naming the first floating tensor of ``tensors`` with a NaN or inf (``what``: "map parameter")."""
    for name, t in tensors.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise ValueError(f"{source}: {what} {name!r} is not finite (NaN or inf); the map is unusable, "
                             "re-train or re-export it")


def check_map_parameters(model: SVGPModel, likelihood: gpytorch.likelihoods.GaussianLikelihood,
                         extent: Any, source: str) -> None:
    """Refuse a map whose parameters cannot give a valid posterior.

    Every learnable tensor finite (mean, lengthscales, outputscale, noise, inducing points,
    variational parameters); positive lengthscales, outputscale and noise; a Cholesky factor of
    the variational covariance with a nonzero diagonal (so ``L L^T`` is positive definite); an
    ordered ``extent``.
    """
    named = dict(model.named_parameters())
    named.update({f"likelihood.{k}": v for k, v in likelihood.named_parameters()})
    named["variational_strategy.inducing_points"] = model.variational_strategy.inducing_points
    check_finite_tensors(named, source, "map parameter")
    derived = {"lengthscale": model.cov.base_kernel.lengthscale, "outputscale": model.cov.outputscale,
               "noise": likelihood.noise}
    for name, t in derived.items():
        v = t.detach().double()
        if not (bool(torch.isfinite(v).all()) and bool((v > 0).all())):
            raise ValueError(f"{source}: map {name} must be finite and > 0, got {v.reshape(-1).tolist()}")
    chol = named.get(_CHOL)
    if chol is not None:
        diag = torch.diagonal(chol.detach().double(), dim1=-2, dim2=-1).abs()
        if not bool((diag > 0).all()):
            k = int(torch.argmin(diag).item())
            raise ValueError(f"{source}: the variational covariance's Cholesky factor has a zero at diagonal entry "
                             f"{k}: not positive definite; re-train or re-export the map")
    check_extent(extent)
