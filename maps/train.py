"""Training SVGP bathymetric maps with deterministic (DI) or uncertain inputs (UI), as in the paper.

The loop is the paper's (Sec. III-C, IV): Adam (lr 0.1) on the negative ``VariationalELBO`` with
the full dataset size as ``num_data``, minibatches of m = 4000 points, S = 1000 learned inducing
points, and an exponential-moving-average stopping criterion on the ELBO
(:class:`maps.stopping.ExpMAStoppingCriterion`, BoTorch's definition). DI and UI differ in one
line: for UI, each minibatch input is replaced by one sample of its N(p̄_xy, Σ_xy).

Beyond the paper (options, measured in ``benchmarks/bench_map_train.py``): natural-gradient
training of the variational distribution (``optimizer="ngd"``) and k-means / greedy-variance
inducing-point initialisation (``maps.inducing``).

``auvgp train-map`` (``add_cli_arguments`` / ``cli_main``) trains on a mission, a UI dataset or a
point cloud and writes one map file (``maps.svgp_map.SVGPMap.save``).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import logging
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import gpytorch
import numpy as np
import torch
from linear_operator.utils.errors import NotPSDError
from numpy.typing import ArrayLike, NDArray

from maps.hyper_init import fit_collapsed_hyperparameters
from maps.inducing import INDUCING_INITS, init_inducing
from maps.points_io import PointSet, load_points
from maps.stopping import ExpMAStoppingCriterion
from maps.svgp_map import SVGPMap
from maps.svgp_model import init_hyperparameters, make_model

__all__ = ["TrainConfig", "train_map", "train_map_from_points", "prepare_data", "add_cli_arguments", "cli_main"]

log = logging.getLogger("maps.train")

# Relative size of a negative covariance eigenvalue that is treated as round-off and clamped
# (counted in metadata) rather than rejected.
_COV_REPAIR_RTOL = 1e-6


@dataclass
class TrainConfig:
    """All knobs of SVGP map training; defaults are the paper's (Sec. IV-A).

    Attributes:
        mode: ``"ui"`` trains on uncertain inputs when covariances are given (else DI),
            ``"di"`` always on the input means.
        num_inducing: S, inducing points (reduced to N with a message when N < S).
        batch_size: m, minibatch size per step (reduced to N when N < m).
        lr: Adam learning rate (hyperparameters, inducing locations and, for ``"adam"``, the
            variational distribution).
        max_steps: hard limit on optimisation steps.
        nu: Matérn smoothness (0.5, 1.5 or 2.5; paper 0.5).
        ard: one lengthscale per map axis.
        optimizer: ``"adam"`` (paper) or ``"ngd"`` (natural gradients for the variational
            distribution with ``ngd_lr``, Adam for the rest).
        ngd_lr: NGD step size (1.0 is the exact full-batch update for a Gaussian likelihood;
            as a fixed step 0.5 is the fastest measured, 1.0 unstable with m=2000 minibatches,
            0.1 no faster than Adam; 1.0 works with ``ngd_decay_steps``).
        ngd_decay_steps: None keeps ``ngd_lr`` fixed; a number τ decays it as
            ``ngd_lr / (1 + t / τ)`` at step t, so the minibatch noise in q(u) dies out. Measured
            (``bench_map_train``, full-data ELBO): with ``ngd_lr=1, τ=100`` NGD reaches the
            paper-Adam's final ELBO in 0.17× its steps at S = 1000 and, with
            ``hyper_init="collapsed"``, 0.16× at S = 256 (docs/maps-training.md).
        inducing_init: ``"random"`` (paper), ``"kmeans"`` or ``"greedy"``.
        hyper_init: ``"scaled"`` (default; data-scaled start, ``maps.svgp_model.init_hyperparameters``)
            or ``"collapsed"``: start the mean, kernel and noise at the optimum of the collapsed
            SGPR bound on ``hyper_init_points`` random points with Z at its initial value
            (``maps.hyper_init``; L-BFGS, ``hyper_init_iters`` iterations). ``None`` (default)
            takes max(2000, 8 S) points (all N if fewer): with fewer points per inducing point
            the bound fits the subset rather than the survey (measured at S = 1000: 2000 points
            slowed NGD to 260 steps, 8000 points gave 90; docs/maps-training.md). Training then no
            longer spends its first hundreds of steps walking the lengthscale; recorded in
            ``metadata["hyper_init"]`` with its wall time (included in ``wall_s``).
        stop_n_window, stop_eta, stop_rel_tol: the ExpMA criterion on the negative ELBO per
            datum (defaults: the paper code's ``n_window=100``, ``rtol=1e-4``; BoTorch ``eta=1``).
        use_stopping: False runs exactly ``max_steps`` steps.
        trace_every: record the ELBO every this many steps in ``metadata["elbo_trace"]``.
        full_elbo_every: 0 (default) off; k > 0 also evaluates the exact full-data ELBO per datum
            (all N points, no minibatch noise, no moving-average lag; on the input means, i.e.
            the DI objective) every k steps and at the end, in ``metadata["elbo_trace"]``
            (``full_step``, ``full_elbo``, ``full_wall_s``; its evaluation time is excluded from
            ``full_wall_s`` and ``wall_s``) and ``metadata["final_full_elbo"]`` (of the returned
            map). Costs about N / m training steps' worth of forward passes per evaluation.
        full_elbo_target: with ``full_elbo_every``, stop as soon as a monitored full-data ELBO
            per datum reaches this value (``stopped_by="target"``), e.g. another run's final ELBO.
        standardize_inputs: train on (xy − mean)/σ with one σ for both axes, as the paper's code
            (StandardScaler) does, so that lr 0.1 means what it meant there; the returned map is
            converted exactly back to metres.
        seed: seeds the inducing init, the variational init, the minibatches and UI samples.
        dtype: ``"float32"`` or ``"float64"`` for training (inputs are standardised, so float32
            is safe: same ELBO and RMSE at convergence, 1.2-1.9x faster on CPU, see
            docs/maps-training.md); the returned map is always float64.
        float64_fallback: retrain in float64 when float32 breaks down numerically (a Cholesky
            of K_ZZ can fail once inducing points crowd together), recorded in the metadata.
        device: torch device string.
    """

    mode: Literal["di", "ui"] = "ui"
    num_inducing: int = 1000
    batch_size: int = 4000
    lr: float = 0.1
    max_steps: int = 10000
    nu: float = 0.5
    ard: bool = True
    optimizer: Literal["adam", "ngd"] = "adam"
    ngd_lr: float = 0.5
    ngd_decay_steps: float | None = None
    inducing_init: Literal["random", "kmeans", "greedy"] = "random"
    hyper_init: Literal["scaled", "collapsed"] = "scaled"
    hyper_init_points: int | None = None
    hyper_init_iters: int = 50
    stop_n_window: int = 100
    stop_eta: float = 1.0
    stop_rel_tol: float = 1e-4
    use_stopping: bool = True
    trace_every: int = 10
    full_elbo_every: int = 0
    full_elbo_target: float | None = None
    standardize_inputs: bool = True
    seed: int = 0
    dtype: Literal["float64", "float32"] = "float32"
    float64_fallback: bool = True
    device: str = "cpu"

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        if self.mode not in ("di", "ui"):
            raise ValueError(f"mode must be 'di' or 'ui', got {self.mode!r}")
        if self.optimizer not in ("adam", "ngd"):
            raise ValueError(f"optimizer must be 'adam' or 'ngd', got {self.optimizer!r}")
        if self.inducing_init not in INDUCING_INITS:
            raise ValueError(f"inducing_init must be one of {INDUCING_INITS}, got {self.inducing_init!r}")
        if self.hyper_init_points is not None and int(self.hyper_init_points) < 1:
            raise ValueError(f"hyper_init_points must be None (max(2000, 8 S)) or >= 1, got {self.hyper_init_points}")
        if self.hyper_init not in ("scaled", "collapsed"):
            raise ValueError(f"hyper_init must be 'scaled' or 'collapsed', got {self.hyper_init!r}")
        if self.dtype not in ("float64", "float32"):
            raise ValueError(f"dtype must be 'float64' or 'float32', got {self.dtype!r}")
        if self.nu not in (0.5, 1.5, 2.5):
            raise ValueError(f"nu must be 0.5, 1.5 or 2.5, got {self.nu}")
        for name in ("num_inducing", "batch_size", "max_steps", "stop_n_window", "trace_every",
                     "hyper_init_iters"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr", "ngd_lr"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v}")
        if self.ngd_decay_steps is not None:
            v = float(self.ngd_decay_steps)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ngd_decay_steps must be None or a positive number of steps, got {v}")
        if int(self.full_elbo_every) < 0:
            raise ValueError(f"full_elbo_every must be 0 (off) or a positive number of steps, got {self.full_elbo_every}")
        if self.full_elbo_target is not None:
            if not math.isfinite(float(self.full_elbo_target)):
                raise ValueError(f"full_elbo_target must be a finite ELBO per datum or None, got {self.full_elbo_target}")
            if not self.full_elbo_every:
                raise ValueError("full_elbo_target needs full_elbo_every > 0 (the full ELBO is only evaluated then)")


# ---------------------------------------------------------------------------- data checks
@dataclass
class PreparedData:
    """Training data after validation: finite rows only, float64, and the xy Cholesky factors for UI."""

    xy: NDArray[np.float64]
    z: NDArray[np.float64]
    cov_xy: NDArray[np.float64] | None
    chol_xy: NDArray[np.float64] | None
    n_input: int
    n_dropped_nonfinite: int
    n_cov_repaired: int


def _chol2x2(cov: NDArray[np.float64]) -> NDArray[np.float64]:
    """Lower Cholesky factors of ``(N, 2, 2)`` PSD matrices, exact zeros for zero (or singular) rows."""
    a, b, d = cov[:, 0, 0], 0.5 * (cov[:, 0, 1] + cov[:, 1, 0]), cov[:, 1, 1]
    l00 = np.sqrt(np.maximum(a, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        l10 = np.where(l00 > 0, b / np.where(l00 > 0, l00, 1.0), 0.0)
    l11 = np.sqrt(np.maximum(d - l10 * l10, 0.0))
    L = np.zeros_like(cov)
    L[:, 0, 0], L[:, 1, 0], L[:, 1, 1] = l00, l10, l11
    return L


def prepare_data(
    xy: ArrayLike, z: ArrayLike, cov_xy: ArrayLike | None = None
) -> PreparedData:
    """Validate shapes, drop non-finite rows (counted) and check/repair the input covariances.

    Args:
        xy: ``(N, 2)`` inputs (m, map frame).
        z: ``(N,)`` targets (m, up).
        cov_xy: None or ``(N, 2, 2)`` xy covariances (m²). Rows must be symmetric PSD; a
            negative eigenvalue smaller than 1e-6 of the largest is round-off and clamped to 0
            (counted as ``n_cov_repaired``); anything worse raises ValueError.
    """
    try:
        xy_a = np.asarray(xy, dtype=np.float64)
        z_a = np.asarray(z, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"xy and z must be numeric arrays: {exc}") from None
    if xy_a.ndim != 2 or xy_a.shape[1] != 2:
        raise ValueError(f"xy must have shape (N, 2) (map-frame x, y in m), got {xy_a.shape}")
    n = xy_a.shape[0]
    if z_a.ndim == 2 and z_a.shape[1] == 1:
        z_a = z_a[:, 0]
    if z_a.shape != (n,):
        raise ValueError(f"z must have shape ({n},) to match xy {xy_a.shape}, got {z_a.shape}")
    cov_a = None
    if cov_xy is not None:
        try:
            cov_a = np.asarray(cov_xy, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"cov_xy must be a numeric array: {exc}") from None
        if cov_a.shape == (n, 3):  # packed [sxx, sxy, syy] rows are accepted too
            cov_a = np.stack([cov_a[:, [0, 1]], cov_a[:, [1, 2]]], axis=1)
        if cov_a.shape != (n, 2, 2):
            raise ValueError(f"cov_xy must have shape ({n}, 2, 2) (m²), got {cov_a.shape}")
    ok = np.isfinite(xy_a).all(1) & np.isfinite(z_a)
    if cov_a is not None:
        ok &= np.isfinite(cov_a).all((1, 2))
    n_bad = int(n - ok.sum())
    if n_bad:
        xy_a, z_a = xy_a[ok], z_a[ok]
        cov_a = cov_a[ok] if cov_a is not None else None
    if xy_a.shape[0] == 0:
        raise ValueError(f"no finite training points: all {n} rows have NaN/inf in xy, z or cov_xy")
    chol = None
    n_rep = 0
    if cov_a is not None:
        a, b, c, d = cov_a[:, 0, 0], cov_a[:, 0, 1], cov_a[:, 1, 0], cov_a[:, 1, 1]
        scale = np.abs(a) + np.abs(d)
        asym = np.abs(b - c) > 1e-9 * scale + 1e-12
        if asym.any():
            i = int(np.flatnonzero(asym)[0])
            raise ValueError(
                f"cov_xy is not symmetric in {int(asym.sum())} rows (first: row {i}, sxy={b[i]} vs syx={c[i]}); "
                "pass symmetric 2x2 covariances"
            )
        half_tr = 0.5 * (a + d)
        rad = np.sqrt(0.25 * (a - d) ** 2 + b * b)
        lmin, lmax = half_tr - rad, half_tr + rad
        bad = lmin < -_COV_REPAIR_RTOL * np.maximum(lmax, 0.0) - 1e-12
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"cov_xy is not positive semi-definite in {int(bad.sum())} rows (first: row {i}, smallest "
                f"eigenvalue {lmin[i]:.3g} m²); check the covariance columns (sxx, sxy, syy in m²)"
            )
        n_rep = int((lmin < 0).sum())
        chol = _chol2x2(cov_a)
    return PreparedData(
        xy=np.ascontiguousarray(xy_a),
        z=np.ascontiguousarray(z_a),
        cov_xy=None if cov_a is None else np.ascontiguousarray(cov_a),
        chol_xy=chol,
        n_input=n,
        n_dropped_nonfinite=n_bad,
        n_cov_repaired=n_rep,
    )


def _fingerprint(xy: NDArray[np.float64], z: NDArray[np.float64], cov: NDArray[np.float64] | None) -> str:
    """sha256 of the float64 training arrays as used (after dropping non-finite rows)."""
    h = hashlib.sha256()
    for arr in (xy, z) + ((cov,) if cov is not None else ()):
        a = np.ascontiguousarray(arr, dtype=np.float64)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


class _BatchSampler:
    """Minibatch indices without replacement: consecutive slices of seeded random permutations.

    A fresh permutation starts whenever fewer than m indices are left (the remainder is skipped),
    so each step sees m distinct points and every point is seen about once per N/m steps.
    """

    def __init__(self, n: int, m: int, generator: torch.Generator) -> None:
        self.n, self.m, self.gen = n, m, generator
        self.perm = torch.randperm(n, generator=generator)
        self.pos = 0

    def next(self) -> torch.Tensor:
        if self.m >= self.n:
            return self.perm  # full batch: the same set each step (order is irrelevant to the ELBO)
        if self.pos + self.m > self.n:
            self.perm = torch.randperm(self.n, generator=self.gen)
            self.pos = 0
        idx = self.perm[self.pos : self.pos + self.m]
        self.pos += self.m
        return idx


def _say(msg: str, messages: list[str]) -> None:
    messages.append(msg)
    log.warning(msg)


# ---------------------------------------------------------------------------- training
class _NumericalBreakdown(ValueError):
    """K_ZZ lost positive definiteness or the ELBO became non-finite (message says which)."""


def train_map(
    xy: ArrayLike,
    z: ArrayLike,
    cov_xy: ArrayLike | None = None,
    config: TrainConfig | None = None,
    progress: bool = True,
    callback: Callable[[int, float, float], bool] | None = None,
) -> SVGPMap:
    """Train an SVGP map on inputs ``xy`` ``(N, 2)`` (m, map frame) and depths ``z`` ``(N,)`` (m, up).

    With ``cov_xy`` ``(N, 2, 2)`` (m²) and ``config.mode == "ui"`` the inputs are uncertain: each
    step draws one sample of every minibatch input from N(xy_i, cov_i) (the paper's UI SVGP);
    otherwise inputs are deterministic (DI). Non-finite rows are dropped (counted), S and m are
    reduced to N when N is smaller (with a message). Ctrl-C stops training and returns the best
    map so far (``stopped_by="interrupted"``).

    The returned map holds the parameters of the step with the best smoothed ELBO (the criterion's
    moving average), which at convergence is the end of training. Same data, config and seed →
    identical map.

    ``callback(step, elbo, smoothed_elbo)`` (ELBO per datum) is called after every step; returning
    True stops training (``stopped_by="callback"``), e.g. on reaching a target ELBO.

    A float32 run that breaks down numerically (K_ZZ not positive definite, non-finite ELBO) is
    retrained from scratch in float64 when ``config.float64_fallback`` (default), with
    ``metadata["precision_fallback"]`` saying so; otherwise, or in float64, a ValueError.
    """
    cfg = config if config is not None else TrainConfig()
    cfg.validate()
    try:
        return _train_map(xy, z, cov_xy, cfg, progress, callback)
    except _NumericalBreakdown as exc:
        if cfg.dtype != "float32" or not cfg.float64_fallback:
            raise ValueError(str(exc)) from None
        note = f"float32 training broke down ({exc}); retrained in float64"
        log.warning(note)
        smap = _train_map(xy, z, cov_xy, dataclasses.replace(cfg, dtype="float64"), progress, callback)
        smap.metadata["precision_fallback"] = note
        smap.metadata["messages"].append(note)
        return smap


def _train_map(
    xy: ArrayLike,
    z: ArrayLike,
    cov_xy: ArrayLike | None,
    cfg: TrainConfig,
    progress: bool,
    callback: Callable[[int, float, float], bool] | None,
) -> SVGPMap:
    messages: list[str] = []
    t0 = time.perf_counter()
    data = prepare_data(xy, z, cov_xy)
    if data.n_dropped_nonfinite:
        _say(
            f"dropped {data.n_dropped_nonfinite} of {data.n_input} training points with NaN/inf in xy, z or cov_xy",
            messages,
        )
    if data.n_cov_repaired:
        _say(f"clamped round-off negative eigenvalues of {data.n_cov_repaired} input covariances to 0", messages)
    ui = cfg.mode == "ui" and data.cov_xy is not None
    if cfg.mode == "ui" and data.cov_xy is None:
        log.info("no input covariances given: training with deterministic inputs (DI)")
    N = data.xy.shape[0]
    S = int(cfg.num_inducing)
    if N < S:
        _say(f"only {N} training points for {S} inducing points: reducing S to {N}", messages)
        S = N
    m = min(int(cfg.batch_size), N)
    if m < cfg.batch_size:
        log.info("batch size %d > %d points: using full batches", cfg.batch_size, N)
    dtype = torch.float64 if cfg.dtype == "float64" else torch.float32
    device = torch.device(cfg.device)

    with torch.random.fork_rng(devices=[]):
        # Global seeding only for GPyTorch's own random variational init; forked so that the
        # caller's torch RNG state is untouched.
        torch.manual_seed(cfg.seed)
        rng = np.random.default_rng(cfg.seed)
        # The paper's code trains on standardised inputs; Adam's lr 0.1 means 0.1 σ per step for
        # the inducing locations and lengthscales there, but only 0.1 m in raw metres (hundreds of
        # times slower on a km-sized survey). One scale for both axes keeps the map exactly
        # convertible back to metres (Z = μ + σ Z', ℓ = σ ℓ') at the end.
        mu_xy, sc_xy = _input_scaling(data.xy) if cfg.standardize_inputs else (np.zeros(2), 1.0)
        xs = (data.xy - mu_xy) / sc_xy
        Z0 = init_inducing(xs, S, cfg.inducing_init, seed=rng, nu=cfg.nu)
        natural = cfg.optimizer == "ngd"
        model, lik = make_model(torch.as_tensor(Z0), nu=cfg.nu, ard=cfg.ard, natural=natural, dtype=dtype)
        model, lik = model.to(device), lik.to(device)
        xy_t = torch.as_tensor(xs, dtype=dtype, device=device)
        z_t = torch.as_tensor(data.z, dtype=dtype, device=device)
        init_hyperparameters(model, lik, xy_t, z_t)
        hyper_info: dict[str, Any] = {"method": "scaled"}
        if cfg.hyper_init == "collapsed":
            n_hyper = cfg.hyper_init_points if cfg.hyper_init_points is not None else max(2000, 8 * S)
            hyper_info = fit_collapsed_hyperparameters(model, lik, xy_t, z_t, n_points=n_hyper,
                                                       max_iter=cfg.hyper_init_iters, seed=rng)
            if hyper_info["fallback"]:
                _say(hyper_info["fallback"], messages)
        L_t = torch.as_tensor(data.chol_xy / sc_xy, dtype=dtype, device=device) if ui else None

        batch_gen = torch.Generator().manual_seed(cfg.seed)
        # UI samples come from their own stream so the minibatch sequence is the same as in DI.
        sample_gen = torch.Generator().manual_seed(cfg.seed + 0x5EED)
        sampler = _BatchSampler(N, m, batch_gen)

        model.train()
        lik.train()
        mll = gpytorch.mlls.VariationalELBO(lik, model, num_data=N)
        if natural:
            # NGD only on the natural parameters: GPyTorch's variational_parameters() also holds
            # the inducing locations, for which the NGD update (grad × N × lr) is a plain, far too
            # large gradient step; they stay with Adam as in the paper.
            var_params = list(model.variational_strategy._variational_distribution.parameters())
            var_ids = {id(p) for p in var_params}
            rest = [p for p in list(model.parameters()) + list(lik.parameters()) if id(p) not in var_ids]
            ngd = gpytorch.optim.NGD(var_params, num_data=N, lr=cfg.ngd_lr)
            adam = torch.optim.Adam(rest, lr=cfg.lr)
            optims: list[torch.optim.Optimizer] = [ngd, adam]
        else:
            adam = torch.optim.Adam(list(model.parameters()) + list(lik.parameters()), lr=cfg.lr)
            optims = [adam]
        crit = ExpMAStoppingCriterion(
            maxiter=cfg.max_steps if cfg.use_stopping else 2**62,
            minimize=True,
            n_window=cfg.stop_n_window,
            eta=cfg.stop_eta,
            rel_tol=cfg.stop_rel_tol,
        )

        trace_step: list[int] = []
        trace_elbo: list[float] = []
        trace_smooth: list[float] = []
        trace_wall: list[float] = []
        full_step: list[int] = []
        full_elbo: list[float] = []
        full_wall: list[float] = []
        eval_spent = 0.0  # seconds spent on full-ELBO evaluations, kept out of the wall traces

        def record(at: int, elbo: float, smoothed: float) -> None:
            """Append step ``at`` to the ELBO trace (once, however many reasons ask for it)."""
            if not trace_step or trace_step[-1] != at:
                trace_step.append(at)
                trace_elbo.append(elbo)
                trace_smooth.append(smoothed)
                trace_wall.append(time.perf_counter() - t_loop - eval_spent)
        best_loss = math.inf
        best_step = 0
        best_state: tuple[dict, dict] | None = None
        stopped_by = "max_steps"
        step = 0
        last_elbo = float("nan")
        t_loop = time.perf_counter()
        bar = _progress_bar(cfg.max_steps, progress)
        try:
            while step < cfg.max_steps:
                idx = sampler.next()
                x = xy_t[idx]
                if ui:
                    # The one line where UI differs from DI: one sample per input, x ~ N(p̄, Σ).
                    eps = torch.randn(idx.shape[0], 2, 1, generator=sample_gen, dtype=dtype).to(device)
                    x = x + (L_t[idx] @ eps)[..., 0]
                y = z_t[idx]
                for opt in optims:
                    opt.zero_grad(set_to_none=True)
                try:
                    loss = -mll(model(x), y)
                except NotPSDError as exc:
                    raise _NumericalBreakdown(
                        f"K_ZZ lost positive definiteness at step {step + 1} ({exc}); train with dtype='float64' "
                        "or fewer inducing points"
                    ) from None
                loss.backward()
                if natural and cfg.ngd_decay_steps is not None:
                    ngd.param_groups[0]["lr"] = cfg.ngd_lr / (1.0 + (step + 1) / cfg.ngd_decay_steps)
                for opt in optims:
                    opt.step()
                step += 1
                lval = float(loss.detach())
                if not math.isfinite(lval):
                    raise _NumericalBreakdown(
                        f"ELBO became {lval} at step {step}; lower lr, use dtype='float64' or check the data scale"
                    )
                last_elbo = -lval
                stop = crit.evaluate(lval)
                sm = float(crit.smoothed()[0])
                if sm < best_loss:
                    best_loss, best_step = sm, step
                    best_state = (_copy_state(model), _copy_state(lik))
                if step % cfg.trace_every == 0 or stop:
                    record(step, -lval, -sm)
                    if bar is not None:
                        bar.set_postfix(elbo=f"{-lval:.4f}", smoothed=f"{-sm:.4f}", refresh=False)
                if cfg.full_elbo_every and (step % cfg.full_elbo_every == 0 or stop):
                    te = time.perf_counter()
                    full_step.append(step)
                    full_wall.append(te - t_loop - eval_spent)
                    full_elbo.append(_full_elbo(model, lik, xy_t, z_t))
                    eval_spent += time.perf_counter() - te
                    if cfg.full_elbo_target is not None and full_elbo[-1] >= cfg.full_elbo_target:
                        stopped_by = "target"
                        record(step, -lval, -sm)
                        # The returned map is this step's, not the best smoothed one.
                        best_state = (_copy_state(model), _copy_state(lik))
                        best_step = step
                        if bar is not None:
                            bar.update(1)
                        break
                if bar is not None:
                    bar.update(1)
                if stop and cfg.use_stopping:
                    stopped_by = "criterion" if crit.stopped_by == "criterion" else "max_steps"
                    break
                if callback is not None and callback(step, -lval, -sm):
                    stopped_by = "callback"
                    record(step, -lval, -sm)
                    break
        except KeyboardInterrupt:
            stopped_by = "interrupted"
            _say(f"training interrupted at step {step}: keeping the best map so far (step {best_step})", messages)
        finally:
            if bar is not None:
                bar.close()
        wall = time.perf_counter() - t0 - eval_spent
        if best_state is not None:
            model.load_state_dict(best_state[0])
            lik.load_state_dict(best_state[1])
        final_full = _full_elbo(model, lik, xy_t, z_t) if cfg.full_elbo_every else None
        # The map is always float64: float32 is a training-speed choice only, and map-frame
        # coordinates (possibly large, e.g. UTM) need float64 resolution once back in metres.
        model, lik = model.double(), lik.double()
        if cfg.standardize_inputs:
            model = _to_metres(model, mu_xy, sc_xy, natural, torch.float64, device)
        model.eval()
        lik.eval()

    final_sm = -float(crit.smoothed()[0]) if crit.smoothed() is not None else float("nan")
    md: dict[str, Any] = {
        "kernel": "matern",
        "nu": float(cfg.nu),
        "ard": bool(cfg.ard),
        "num_inducing": int(S),
        "num_inducing_requested": int(cfg.num_inducing),
        "extent": [
            float(data.xy[:, 0].min()),
            float(data.xy[:, 0].max()),
            float(data.xy[:, 1].min()),
            float(data.xy[:, 1].max()),
        ],
        "input_mode": "ui" if ui else "di",
        "data_fingerprint": _fingerprint(data.xy, data.z, data.cov_xy if ui else None),
        "n_train": int(N),
        "n_input": int(data.n_input),
        "n_dropped_nonfinite": int(data.n_dropped_nonfinite),
        "n_cov_repaired": int(data.n_cov_repaired),
        "batch_size": int(m),
        "lr": float(cfg.lr),
        "steps": int(step),
        "final_elbo": float(final_sm),
        "final_minibatch_elbo": float(last_elbo),
        "final_full_elbo": final_full,
        "best_elbo": float(-best_loss) if math.isfinite(best_loss) else float("nan"),
        "best_step": int(best_step),
        "wall_s": float(wall),
        "optimizer": cfg.optimizer,
        "ngd_lr": float(cfg.ngd_lr) if natural else None,
        "ngd_decay_steps": (float(cfg.ngd_decay_steps) if cfg.ngd_decay_steps is not None else None) if natural else None,
        "inducing_init": cfg.inducing_init,
        "hyper_init": hyper_info,
        "seed": int(cfg.seed),
        "dtype": cfg.dtype,
        "precision_fallback": None,
        "input_standardization": (
            {"mean_m": [float(v) for v in mu_xy], "scale_m": float(sc_xy)} if cfg.standardize_inputs else None
        ),
        "stopped_by": stopped_by,
        "stopping": {
            "rule": "botorch.ExpMAStoppingCriterion",
            "on": "negative ELBO per datum",
            "n_window": int(cfg.stop_n_window),
            "eta": float(cfg.stop_eta),
            "rel_tol": float(cfg.stop_rel_tol),
            "max_steps": int(cfg.max_steps),
            "enabled": bool(cfg.use_stopping),
        },
        "elbo_trace": {
            "every": int(cfg.trace_every),
            "step": trace_step,
            "elbo": trace_elbo,
            "smoothed": trace_smooth,
            "wall_s": trace_wall,
            "full_every": int(cfg.full_elbo_every),
            "full_step": full_step,
            "full_elbo": full_elbo,
            "full_wall_s": full_wall,
        },
        "messages": messages,
    }
    return SVGPMap(model, lik, md)


def _full_elbo(model: Any, lik: Any, x: torch.Tensor, y: torch.Tensor, chunk: int = 8192) -> float:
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


def _input_scaling(xy: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """Centre (m) and one isotropic scale (m, RMS of the per-axis standard deviations) of the inputs."""
    mu = xy.mean(0)
    sc = float(np.sqrt(np.mean(xy.var(0))))
    return mu, (sc if sc > 0 and math.isfinite(sc) else 1.0)


def _to_metres(
    model: torch.nn.Module, mu: NDArray[np.float64], sc: float, natural: bool, dtype: torch.dtype, device: torch.device
) -> torch.nn.Module:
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


def _copy_state(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def _progress_bar(total: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="train-map", unit="step", dynamic_ncols=True, leave=True)


def train_map_from_points(points: PointSet, config: TrainConfig | None = None, progress: bool = True) -> SVGPMap:
    """:func:`train_map` on a :class:`maps.points_io.PointSet`; its source metadata goes into ``metadata["data_source"]``."""
    if not isinstance(points, PointSet):
        raise ValueError(f"points must be a maps.points_io.PointSet, got {type(points).__name__}")
    smap = train_map(points.xy, points.z, points.cov_xy, config=config, progress=progress)
    src = {k: v for k, v in points.metadata.items() if _jsonable(v)}
    smap.metadata["data_source"] = src
    return smap


def _jsonable(v: Any) -> bool:
    import json

    try:
        json.dumps(v)
        return True
    except (TypeError, ValueError):
        return False


# ---------------------------------------------------------------------------- CLI
def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``auvgp train-map``."""
    d = TrainConfig()
    parser.add_argument(
        "input",
        help="training data: a mission .npz (DR point cloud of the training section), a UI dataset "
        "(auvgp propagate), or a point cloud .xyz/.csv/.txt/.npy/.npz with columns x y z [sxx sxy syy] "
        "(m, m²; lon/lat in degrees with --lonlat)",
    )
    parser.add_argument("--out", "-o", required=True, help="output map file (one file, SVGPMap format)")
    parser.add_argument("--mode", choices=("di", "ui"), default=d.mode,
                        help="ui: sample each input from its covariance every step (needs covariances, else DI); di: input means")
    parser.add_argument("--inducing", type=int, default=d.num_inducing, help="number of inducing points S")
    parser.add_argument("--steps", type=int, default=d.max_steps, help="maximum optimisation steps")
    parser.add_argument("--batch", type=int, default=d.batch_size, help="minibatch size m (points per step)")
    parser.add_argument("--lr", type=float, default=d.lr, help="Adam learning rate")
    parser.add_argument("--nu", type=float, choices=(0.5, 1.5, 2.5), default=d.nu, help="Matérn smoothness ν")
    parser.add_argument("--ard", action=argparse.BooleanOptionalAction, default=d.ard,
                        help="one kernel lengthscale (m) per map axis")
    parser.add_argument("--optimizer", choices=("adam", "ngd"), default=d.optimizer,
                        help="adam (paper) or ngd: natural gradients for the variational distribution, Adam for the rest")
    parser.add_argument("--ngd-lr", type=float, default=d.ngd_lr, help="natural-gradient step size (with --optimizer ngd)")
    parser.add_argument("--ngd-decay-steps", type=float, default=d.ngd_decay_steps,
                        help="decay the NGD step as ngd_lr / (1 + step / N) (steps; default: a fixed step)")
    parser.add_argument("--inducing-init", choices=INDUCING_INITS, default=d.inducing_init,
                        help="inducing-point initialisation: random inputs, k-means centroids or greedy variance")
    parser.add_argument("--hyper-init", choices=("scaled", "collapsed"), default=d.hyper_init,
                        help="hyperparameter start: data-scaled (paper-like) or the collapsed SGPR bound's optimum on a subset")
    parser.add_argument("--hyper-init-points", type=int, default=d.hyper_init_points,
                        help="random points for --hyper-init collapsed (default: max(2000, 8 x inducing points))")
    parser.add_argument("--seed", type=int, default=d.seed, help="random seed (inducing init, minibatches, UI samples)")
    parser.add_argument("--dtype", choices=("float64", "float32"), default=d.dtype, help="floating-point precision of training")
    parser.add_argument("--rel-tol", type=float, default=d.stop_rel_tol,
                        help="ExpMA stopping: relative decrease of the smoothed negative ELBO per step below which training stops")
    parser.add_argument("--window", type=int, default=d.stop_n_window, help="ExpMA stopping: moving-average window (steps)")
    parser.add_argument("--no-stopping", action="store_true", help="run exactly --steps steps")
    parser.add_argument("--mission", default=None,
                        help="with a UI dataset: the mission .npz it was propagated from, to train on its training "
                        "section (outer loops) only, as the paper does; without it every beam is used")
    parser.add_argument("--kind", choices=("auto", "mission", "ui", "points"), default="auto", help="input file kind")
    parser.add_argument("--columns", default=None,
                        help="point clouds: comma-separated column names or 0-based indices for x,y,z[,sxx,sxy,syy]")
    parser.add_argument("--lonlat", action=argparse.BooleanOptionalAction, default=None,
                        help="point clouds: x/y columns are longitude/latitude (degrees), projected to local metres "
                        "(default: only when the header names lon/lat)")
    parser.add_argument("--depth-positive-down", action=argparse.BooleanOptionalAction, default=None,
                        help="point clouds: z column is a positive-down depth (m), negated to z up "
                        "(default: only for a column named depth)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def cli_main(args: argparse.Namespace) -> int:
    """Run ``auvgp train-map``: load the points, train, write the map, print a summary."""
    if args.threads is not None:
        if args.threads < 1:
            raise ValueError(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(int(args.threads))
    prefer = "mean" if args.mode == "ui" else "dr"
    points = load_points(
        args.input, kind=args.kind, prefer=prefer, columns=args.columns, lonlat=args.lonlat,
        z_positive_down=args.depth_positive_down, mission=args.mission,
    )
    if points.metadata.get("kind") == "ui" and args.mission is None:
        print(f"{args.input}: UI dataset used with all its beams (pass --mission to keep the training section only)",
              file=sys.stderr)
    cfg = TrainConfig(
        mode=args.mode,
        num_inducing=args.inducing,
        batch_size=args.batch,
        lr=args.lr,
        max_steps=args.steps,
        nu=args.nu,
        ard=args.ard,
        optimizer=args.optimizer,
        ngd_lr=args.ngd_lr,
        ngd_decay_steps=args.ngd_decay_steps,
        inducing_init=args.inducing_init,
        hyper_init=args.hyper_init,
        hyper_init_points=args.hyper_init_points,
        stop_n_window=args.window,
        stop_rel_tol=args.rel_tol,
        use_stopping=not args.no_stopping,
        seed=args.seed,
        dtype=args.dtype,
    )
    if args.mode == "ui" and points.cov_xy is None:
        print(f"{args.input}: no input covariances: training with deterministic inputs (DI)", file=sys.stderr)
    smap = train_map_from_points(points, cfg, progress=not args.quiet)
    out_dir = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(out_dir):
        raise FileNotFoundError(f"output directory {out_dir!r} does not exist")
    smap.save(args.out)
    md = smap.metadata
    for msg in md["messages"]:
        print(f"note: {msg}", file=sys.stderr)
    print(
        f"wrote {args.out}: {md['input_mode'].upper()} map, N={md['n_train']} (dropped {md['n_dropped_nonfinite']}), "
        f"S={md['num_inducing']}, {md['steps']} steps ({md['stopped_by']}), ELBO/datum {md['final_elbo']:.4f}, "
        f"{md['wall_s']:.1f} s"
    )
    return 0


def _config_fields() -> list[str]:
    return [f.name for f in dataclasses.fields(TrainConfig)]
