"""Tests for maps.train_result: the exact conversion of a standardised-input GP back to metres."""

import numpy as np
import pytest
import torch

from maps.svgp_model import make_model
from maps.train_result import to_metres


@pytest.mark.parametrize("ard", [True, False])
def test_standardised_training_converts_exactlyto_metres(ard):
    # A GP on standardised inputs x' = (x - mu)/sc and its converted twin in metres must predict
    # the same at corresponding points (float64: agreement to ~1e-10 relative).
    g = torch.Generator().manual_seed(0)
    Zs = torch.randn(20, 2, generator=g, dtype=torch.float64)
    model, lik = make_model(Zs, nu=1.5, ard=ard, dtype=torch.float64)
    with torch.no_grad():
        model.variational_strategy.variational_params_initialized.fill_(1)  # as after a training step
        vd = model.variational_strategy._variational_distribution
        vd.variational_mean.copy_(torch.randn(20, generator=g, dtype=torch.float64))
        vd.chol_variational_covar.copy_(torch.tril(0.3 * torch.randn(20, 20, generator=g, dtype=torch.float64)) + 0.5 * torch.eye(20))
        model.cov.base_kernel.lengthscale = torch.tensor([[0.7, 0.4]]) if ard else 0.5
        model.mean.constant.fill_(-25.0)
    mu, sc = np.array([1500.0, -300.0]), 250.0
    metres = to_metres(model, mu, sc, False, torch.float64, torch.device("cpu"))
    model.eval(), metres.eval()
    xs = torch.randn(50, 2, generator=g, dtype=torch.float64)
    x = torch.as_tensor(mu) + sc * xs
    with torch.no_grad():
        a, b = model(xs), metres(x)
    np.testing.assert_allclose(b.mean.numpy(), a.mean.numpy(), rtol=1e-10)
    np.testing.assert_allclose(b.variance.numpy(), a.variance.numpy(), rtol=1e-8)
