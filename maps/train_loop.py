"""The optimisation loop of SVGP map training (``maps.train``) with its stopping rules.

One step: a minibatch, the negative ``VariationalELBO``, a step of every optimiser. The loop
stops on the exponential-moving-average criterion (``maps.stopping.ExpMAStoppingCriterion``,
BoTorch's definition) or ``max_steps``, on an optional full-data ELBO target, on the caller's
callback, or on Ctrl-C, and keeps the parameters of the step with the best smoothed ELBO. A lost
positive definiteness of K_ZZ or a non-finite ELBO raises ``NumericalBreakdown``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gpytorch
import torch
from linear_operator.utils.errors import NotPSDError
from tqdm.auto import tqdm

from maps.stopping import ExpMAStoppingCriterion
from maps.svgp_model import SVGPModel
from maps.train_data import Minibatches, note
from maps.train_setup import Optimisers

__all__ = ["LoopSettings", "LoopResult", "ElboTrace", "NumericalBreakdown", "run_loop", "full_elbo", "copy_state"]

State = dict[str, torch.Tensor]


class NumericalBreakdown(ValueError):
    """K_ZZ lost positive definiteness or the ELBO became non-finite (message says which)."""


@dataclass(frozen=True)
class LoopSettings:
    """The ``maps.train.TrainConfig`` fields the loop reads (same names and meaning)."""

    max_steps: int
    use_stopping: bool
    stop_n_window: int
    stop_eta: float
    stop_rel_tol: float
    trace_every: int
    full_elbo_every: int
    full_elbo_target: float | None
    ngd_lr: float
    ngd_decay_steps: float | None
    # Added to every loss (negative ELBO per datum) so that the stopping rule, the best step and
    # every reported ELBO are in metres whatever the training units: log(scale_z) for z-scored targets.
    loss_offset: float = 0.0


@dataclass
class ElboTrace:
    """ELBO per datum over training: minibatch ELBO and its moving average every ``trace_every``
    steps, and the full-data ELBO every ``full_elbo_every`` steps; wall times (s) exclude the
    full-ELBO evaluations (their total is ``eval_spent``)."""

    t_loop: float = field(default_factory=time.perf_counter)
    offset: float = 0.0  # subtracted from every full-data ELBO (see LoopSettings.loss_offset)
    eval_spent: float = 0.0
    step: list[int] = field(default_factory=list)
    elbo: list[float] = field(default_factory=list)
    smoothed: list[float] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)
    full_step: list[int] = field(default_factory=list)
    full_elbo: list[float] = field(default_factory=list)
    full_wall_s: list[float] = field(default_factory=list)

    def record(self, at: int, elbo: float, smoothed: float) -> None:
        """Append step ``at`` to the ELBO trace (once, however many reasons ask for it)."""
        if not self.step or self.step[-1] != at:
            self.step.append(at)
            self.elbo.append(elbo)
            self.smoothed.append(smoothed)
            self.wall_s.append(time.perf_counter() - self.t_loop - self.eval_spent)

    def evaluate_full(self, at: int, model: SVGPModel, lik: gpytorch.likelihoods.GaussianLikelihood,
                      x: torch.Tensor, y: torch.Tensor) -> float:
        """Append the full-data ELBO at step ``at``; its evaluation time is kept out of the wall traces."""
        te = time.perf_counter()
        self.full_step.append(at)
        self.full_wall_s.append(te - self.t_loop - self.eval_spent)
        self.full_elbo.append(full_elbo(model, lik, x, y) - self.offset)
        self.eval_spent += time.perf_counter() - te
        return self.full_elbo[-1]

    def as_metadata(self, every: int, full_every: int) -> dict[str, Any]:
        """The ``metadata["elbo_trace"]`` dict."""
        return {"every": int(every), "step": self.step, "elbo": self.elbo, "smoothed": self.smoothed,
                "wall_s": self.wall_s, "full_every": int(full_every), "full_step": self.full_step,
                "full_elbo": self.full_elbo, "full_wall_s": self.full_wall_s}


@dataclass
class LoopResult:
    """How the loop ended: steps run, why it stopped, the best smoothed loss and its step and state."""

    crit: ExpMAStoppingCriterion
    trace: ElboTrace
    step: int = 0
    stopped_by: str = "max_steps"
    last_elbo: float = float("nan")
    best_loss: float = math.inf
    best_step: int = 0
    best_state: tuple[State, State] | None = None


def copy_state(module: torch.nn.Module) -> State:
    """A detached copy of ``module.state_dict()``."""
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def full_elbo(model: SVGPModel, lik: gpytorch.likelihoods.GaussianLikelihood, x: torch.Tensor,
              y: torch.Tensor, chunk: int = 8192) -> float:
    """Exact ELBO per datum over all N training points: (Σ_i E_q[log p(y_i | f_i)] − KL(q(u) ‖ p(u))) / N.

    The same objective that ``VariationalELBO`` estimates on a minibatch (GPyTorch scales the
    minibatch term by N / m); here every point enters once, in chunks, with no autograd. The
    model's train/eval mode is left as it was (train mode: the training-time predictive).
    """
    n = x.shape[0]
    with torch.no_grad():
        ell = torch.zeros((), dtype=torch.float64, device=x.device)
        for s0 in range(0, n, chunk):
            f = model(x[s0 : s0 + chunk])
            ell += lik.expected_log_prob(y[s0 : s0 + chunk], f).sum().double()
        kl = model.variational_strategy.kl_divergence().sum().double()
    return float((ell - kl) / n)


def _smoothed(crit: ExpMAStoppingCriterion) -> float:
    """The criterion's smoothed loss after at least one ``evaluate``."""
    sm = crit.smoothed()
    assert sm is not None  # evaluated at least once
    return float(sm[0])


def _step(model: SVGPModel, opt: Optimisers, batches: Minibatches, s: LoopSettings, step: int) -> float:
    """One optimisation step (the ``step + 1``-th) → its loss (negative ELBO per datum)."""
    x, y = batches.next()
    opt.zero_grad()
    try:
        loss = -opt.mll(model(x), y)
    except NotPSDError as exc:
        raise NumericalBreakdown(
            f"K_ZZ lost positive definiteness at step {step + 1} ({exc}); train with dtype='float64' "
            "or fewer inducing points"
        ) from None
    loss.backward()
    if opt.ngd is not None and s.ngd_decay_steps is not None:
        opt.ngd.param_groups[0]["lr"] = s.ngd_lr / (1.0 + (step + 1) / s.ngd_decay_steps)
    opt.step()
    lval = float(loss.detach())
    if not math.isfinite(lval):
        raise NumericalBreakdown(
            f"ELBO became {lval} at step {step + 1}; lower lr, use dtype='float64' or check the data scale"
        )
    return lval


def run_loop(
    model: SVGPModel,
    lik: gpytorch.likelihoods.GaussianLikelihood,
    opt: Optimisers,
    batches: Minibatches,
    s: LoopSettings,
    *,
    progress: bool,
    callback: Callable[[int, float, float], bool] | None,
    messages: list[str],
) -> LoopResult:
    """Train until a stopping rule fires → ``LoopResult`` (the model holds the last step's parameters).

    ``callback(step, elbo, smoothed_elbo)`` after every step; True stops (``"callback"``).
    """
    crit = ExpMAStoppingCriterion(
        maxiter=s.max_steps if s.use_stopping else 2**62, minimize=True,
        n_window=s.stop_n_window, eta=s.stop_eta, rel_tol=s.stop_rel_tol,
    )
    r = LoopResult(crit=crit, trace=ElboTrace(offset=s.loss_offset))
    bar = tqdm(total=s.max_steps, desc="train-map", unit="step", dynamic_ncols=True, leave=True) if progress else None
    try:
        while r.step < s.max_steps:
            lval = _step(model, opt, batches, s, r.step) + s.loss_offset
            r.step += 1
            r.last_elbo = -lval
            stop = crit.evaluate(lval)
            sm = _smoothed(crit)
            if sm < r.best_loss:
                r.best_loss, r.best_step = sm, r.step
                r.best_state = (copy_state(model), copy_state(lik))
            if r.step % s.trace_every == 0 or stop:
                r.trace.record(r.step, -lval, -sm)
                if bar is not None:
                    bar.set_postfix(elbo=f"{-lval:.4f}", smoothed=f"{-sm:.4f}", refresh=False)
            if s.full_elbo_every and (r.step % s.full_elbo_every == 0 or stop):
                value = r.trace.evaluate_full(r.step, model, lik, batches.xy_t, batches.z_t)
                if s.full_elbo_target is not None and value >= s.full_elbo_target:
                    r.stopped_by = "target"
                    r.trace.record(r.step, -lval, -sm)
                    # The returned map is this step's, not the best smoothed one.
                    r.best_state = (copy_state(model), copy_state(lik))
                    r.best_step = r.step
                    if bar is not None:
                        bar.update(1)
                    break
            if bar is not None:
                bar.update(1)
            if stop and s.use_stopping:
                r.stopped_by = "criterion" if crit.stopped_by == "criterion" else "max_steps"
                break
            if callback is not None and callback(r.step, -lval, -sm):
                r.stopped_by = "callback"
                r.trace.record(r.step, -lval, -sm)
                break
    except KeyboardInterrupt:
        r.stopped_by = "interrupted"
        note(f"training interrupted at step {r.step}: keeping the best map so far (step {r.best_step})", messages)
    finally:
        if bar is not None:
            bar.close()
    return r
