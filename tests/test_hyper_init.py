"""Collapsed-bound hyperparameter start: it improves the bound, keeps Z, and fails safely."""

import numpy as np
import pytest
import torch

import maps.hyper_init as hi
from maps.svgp_model import init_hyperparameters, make_model


@pytest.fixture
def problem():
    rng = np.random.default_rng(3)
    x = torch.as_tensor(rng.uniform(-1.5, 1.5, (600, 2)))
    y = torch.as_tensor(-30.0 + 2.0 * np.sin(2.0 * x[:, 0].numpy()) + 0.05 * rng.standard_normal(600))
    model, lik = make_model(x[rng.choice(600, 24, replace=False)].clone(), nu=0.5, dtype=torch.float32)
    init_hyperparameters(model, lik, x.float(), y.float())
    return model, lik, x.float(), y.float()


def _collapsed_bound(model, lik, x, y):
    # Same subset-free quantity the fit maximises, on all points: GPyTorch's SGPR bound.
    import copy

    import gpytorch

    gp = hi._SGPR(x.double(), y.double(), copy.deepcopy(model.mean).double(), copy.deepcopy(model.cov).double(),
                  copy.deepcopy(lik).double(), model.variational_strategy.inducing_points.detach().double().clone())
    gp.train()
    with torch.no_grad(), gpytorch.settings.max_cholesky_size(10**9):
        return float(gpytorch.mlls.ExactMarginalLogLikelihood(gp.likelihood, gp)(gp(x.double()), y.double()))


def test_fit_raises_the_bound_keeps_inducing_points_and_dtype(problem):
    model, lik, x, y = problem
    Z0 = model.variational_strategy.inducing_points.detach().clone()
    before = _collapsed_bound(model, lik, x, y)
    info = hi.fit_collapsed_hyperparameters(model, lik, x, y, n_points=600, max_iter=30, seed=0)
    after = _collapsed_bound(model, lik, x, y)
    assert info["fallback"] is None and info["n_points"] == 600 and np.isfinite(info["bound_per_datum"])
    # The data-scaled start is far from the optimum on this 2 m sine (lengthscale and noise off
    # by large factors): measured -43.2 → +0.87 per datum; a gain of 10 is a safe floor that a
    # fit which did not move (or moved the wrong way) cannot pass.
    assert after > before + 10.0, (before, after)
    # Evaluated on all 600 points, the bound equals the fit's own final value (same subset).
    assert after == pytest.approx(info["bound_per_datum"], abs=1e-6)
    assert torch.equal(model.variational_strategy.inducing_points.detach(), Z0)
    assert model.cov.outputscale.dtype == torch.float32 and lik.noise.dtype == torch.float32


def test_a_failing_fit_keeps_the_start_values_and_says_why(problem, monkeypatch):
    model, lik, x, y = problem
    start = {k: v.clone() for k, v in list(model.named_parameters()) + list(lik.named_parameters())}

    class Boom(torch.optim.LBFGS):
        def step(self, closure):  # noqa: D401 - test double
            raise RuntimeError("simulated Cholesky failure")

    monkeypatch.setattr(hi.torch.optim, "LBFGS", Boom)
    info = hi.fit_collapsed_hyperparameters(model, lik, x, y, n_points=100)
    assert "simulated Cholesky failure" in info["fallback"] and "kept the data-scaled start" in info["fallback"]
    for k, v in list(model.named_parameters()) + list(lik.named_parameters()):
        assert torch.equal(v, start[k]), k
    with pytest.raises(ValueError, match="n_points"):
        hi.fit_collapsed_hyperparameters(model, lik, x, y, n_points=0)
