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
import json
import logging
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from linear_operator.utils.errors import NotPSDError
from numpy.typing import ArrayLike, NDArray

from auvgp_env.fileio import add_force_argument, check_output
from auvgp_env.limits import check_count, check_memory, parse_size
from auvgp_env.sim.crs import describe_crs
from maps.calibration import MODEL_ERRORS
from maps.compiled import DEVICE_CHOICES, resolve_device
from maps.inducing import INDUCING_INITS
from maps.points_io import PointSet, load_points
from maps.survey_lines import heldout_pings, holdout_record, point_ping_index
from maps.svgp_map import SVGPMap
from maps.train_data import Minibatches, setup_data
from maps.train_loop import LoopSettings, NumericalBreakdown, full_elbo, run_loop
from maps.train_result import finish_model, map_metadata
from maps.train_setup import build_model, make_optimisers, start_hyperparameters, training_nbytes

__all__ = ["TrainConfig", "train_map", "train_map_from_points", "split_holdout_lines", "add_cli_arguments", "cli_main"]

log = logging.getLogger("maps.train")
# GPyTorch's GaussianLikelihood noise constraint (GreaterThan(1e-4)): the smallest noise a map can hold (m²).
_NOISE_FLOOR_M2 = 1e-4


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
        standardize_targets: train on z-scored depths ``(z − mean) / max(std, 1 m)``, so that
            the optimiser's steps and float32 mean the same on a 10 m and a 1000 m deep survey;
            the map is converted exactly back to metres (``metadata["target_standardization"]``)
            and every ELBO (trace, stopping rule, targets) is reported in metres.
        standardize_inputs: train on (xy − mean)/σ with one σ for both axes, as the paper's code
            (StandardScaler) does, so that lr 0.1 means what it meant there; the returned map is
            converted exactly back to metres.
        seed: seeds the inducing init, the variational init, the minibatches and UI samples.
        dtype: ``"float32"`` or ``"float64"`` for training (inputs are standardised, so float32
            is safe: same ELBO and RMSE at convergence, 1.2-1.9x faster on CPU, see
            docs/maps-training.md); the returned map is always float64.
        float64_fallback: retrain in float64 when float32 breaks down numerically (a Cholesky
            of K_ZZ can fail once inducing points crowd together), recorded in the metadata.
        device: torch device of the model, the data and the minibatches: ``"cpu"``, ``"cuda"``
            (``"cuda:N"``) or ``"auto"`` (CUDA when available, else the CPU); CUDA asked for on
            a machine without it is a ``ValueError`` (``maps.compiled.resolve_device``).
        calibration_holdout: None (default) off; K >= 2 calibrates the map's variance on the
            training data itself: the soundings, in their given (survey) order, are cut into
            ``calibration_chunks`` runs of consecutive soundings, every K-th run is held out, a map
            is trained on the rest, and ``maps.calibration.fit_calibration`` fits the variance
            scale (and model error) to the held-out runs' residuals (``maps.calibrate.calibrate_map``,
            one "line" per run). The returned map is then retrained on all soundings
            (``calibration_retrain``) and carries the calibration in ``metadata["calibration"]``,
            which every predictor applies. Costs one more training run.
        calibration_chunks: number of runs of consecutive soundings for ``calibration_holdout``
            (a held-out run leaves a gap like an unsurveyed stretch of line).
        calibration_model_error: ``fit_calibration``'s model-error choice (``"auto"``, ``"none"``,
            ``"white"``, ``"correlated"``).
        calibration_retrain: True (default) returns the map retrained on all soundings with the
            calibration; False returns the map trained without the held-out runs (half the cost).
        calibration_noise_var_m2: None (default) scores the held-out runs with the map's learned
            noise; a variance (m²), e.g. the echo sounder's specified noise, scores them with it
            instead and becomes the returned map's likelihood noise. A map too coarse for the relief
            learns a noise far above the sensor's (unresolved relief counted as noise) and then
            keeps its *latent* band, the band of the seabed itself, too narrow; with the sensor's
            noise the calibration moves that error into the latent variance
            (``maps.calibrate.calibrate_map``'s ``noise_var_m2``). The learned noise is kept in
            ``metadata["self_calibration"]``.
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
    standardize_targets: bool = True
    seed: int = 0
    dtype: Literal["float64", "float32"] = "float32"
    float64_fallback: bool = True
    device: str = "cpu"
    calibration_holdout: int | None = None
    calibration_chunks: int = 50
    calibration_model_error: Literal["auto", "none", "white", "correlated"] = "auto"
    calibration_retrain: bool = True
    calibration_noise_var_m2: float | None = None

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
            check_count(getattr(self, name), name)  # NaN, strings, 2.5: a ValueError naming the field
        for name in ("lr", "ngd_lr"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not (
                    math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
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
        if self.calibration_holdout is not None:
            check_count(self.calibration_holdout, "calibration_holdout")
            if int(self.calibration_holdout) < 2:
                raise ValueError(f"calibration_holdout must be None (off) or K >= 2, got {self.calibration_holdout}")
        check_count(self.calibration_chunks, "calibration_chunks")
        if int(self.calibration_chunks) < 2:
            raise ValueError(f"calibration_chunks must be >= 2, got {self.calibration_chunks}")
        if self.calibration_noise_var_m2 is not None:
            v = self.calibration_noise_var_m2
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not (
                    math.isfinite(v) and v >= _NOISE_FLOOR_M2):
                raise ValueError(f"calibration_noise_var_m2 must be None or a variance >= {_NOISE_FLOOR_M2} m² "
                                 f"(the likelihood's floor), got {v!r}")
        if self.calibration_model_error not in MODEL_ERRORS:
            raise ValueError(f"calibration_model_error must be one of {MODEL_ERRORS}, got {self.calibration_model_error!r}")


# ---------------------------------------------------------------------------- training
def train_map(
    xy: ArrayLike,
    z: ArrayLike,
    cov_xy: ArrayLike | None = None,
    config: TrainConfig | None = None,
    progress: bool = True,
    callback: Callable[[int, float, float], bool] | None = None,
    max_memory: int | str | None = None,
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

    The memory of a step (S x S matrices, m x S kernels) is estimated after S is reduced to N
    and refused above the limit (``max_memory``, bytes or ``"8G"``; :mod:`auvgp_env.limits`)
    before anything is allocated.

    A float32 run that breaks down numerically anywhere in training (K_ZZ not positive definite:
    ``NotPSDError``, in the loop or the start; a non-finite ELBO; a ``FloatingPointError``) is
    retrained from scratch in float64 when ``config.float64_fallback`` (default), with
    ``metadata["precision_fallback"]`` saying so. This is the one place of that fallback. Without
    it, or in float64, a breakdown in the loop is a ValueError naming positive definiteness or the
    non-finite ELBO; ``NotPSDError`` / ``FloatingPointError`` from elsewhere propagate unchanged.
    """
    cfg = config if config is not None else TrainConfig()
    cfg.validate()
    if cfg.calibration_holdout is not None:
        return _train_self_calibrated(xy, z, cov_xy, cfg, progress, callback, max_memory)
    try:
        return _train_map(xy, z, cov_xy, cfg, progress, callback, max_memory)
    except (NumericalBreakdown, NotPSDError, FloatingPointError) as exc:
        if cfg.dtype != "float32" or not cfg.float64_fallback:
            if isinstance(exc, NumericalBreakdown):
                raise ValueError(str(exc)) from None
            raise
        note = f"float32 training broke down ({type(exc).__name__}: {exc}); retrained in float64"
        log.warning(note)
        smap = _train_map(xy, z, cov_xy, dataclasses.replace(cfg, dtype="float64"), progress, callback, max_memory)
        smap.metadata["precision_fallback"] = note
        smap.metadata["messages"].append(note)
        return smap


def calibration_split(n: int, every: int, chunks: int) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
    """The ``calibration_holdout`` split of ``n`` soundings in input order → ``(held-out mask (n,), run id (n,))``.

    ``chunks`` runs of consecutive soundings (sizes differ by at most one); runs ``K//2, K//2 + K, ...``
    (K = ``every``) are held out, so neither end of the survey is.
    """
    if n < 2 * chunks:
        raise ValueError(f"calibration_holdout needs at least 2 soundings per run: {n} soundings for "
                         f"{chunks} runs (lower calibration_chunks)")
    run = (np.arange(n, dtype=np.int64) * chunks) // n
    held = run % int(every) == int(every) // 2
    return held, run


def _train_self_calibrated(
    xy: ArrayLike,
    z: ArrayLike,
    cov_xy: ArrayLike | None,
    cfg: TrainConfig,
    progress: bool,
    callback: Callable[[int, float, float], bool] | None,
    max_memory: int | str | None,
) -> SVGPMap:
    """``train_map`` with ``calibration_holdout``: train without every K-th run, calibrate on it, retrain on all."""
    from maps.calibrate import calibrate_map, calibrated_copy  # maps.calibrate imports the map classes

    p = np.asarray(xy, dtype=np.float64)
    zz = np.asarray(z, dtype=np.float64).reshape(-1)
    if p.ndim != 2 or p.shape[1] != 2 or zz.shape != (p.shape[0],):
        raise ValueError(f"xy must be (N, 2) and z (N,), got {p.shape} and {zz.shape}")
    cov = None if cov_xy is None else np.asarray(cov_xy, dtype=np.float64)
    held, run = calibration_split(zz.size, int(cfg.calibration_holdout or 0), int(cfg.calibration_chunks))
    plain = dataclasses.replace(cfg, calibration_holdout=None)
    t0 = time.perf_counter()
    sub = train_map(p[~held], zz[~held], None if cov is None else cov[~held], config=plain, progress=progress,
                    callback=callback, max_memory=max_memory)
    cal, report = calibrate_map(sub, p[held], zz[held], run[held], model_error=cfg.calibration_model_error,
                                noise_var_m2=cfg.calibration_noise_var_m2)
    report["source"] = (f"calibration_holdout: every {cfg.calibration_holdout}th of {cfg.calibration_chunks} runs of "
                        f"consecutive training soundings ({int(held.sum())} of {zz.size})")
    report["retrained_on_all"] = bool(cfg.calibration_retrain)
    smap = sub
    if cfg.calibration_retrain:
        smap = train_map(p, zz, cov, config=plain, progress=progress, callback=callback, max_memory=max_memory)
    learned_noise = smap.noise
    if cfg.calibration_noise_var_m2 is not None:
        with torch.no_grad():
            smap.likelihood.noise = float(cfg.calibration_noise_var_m2)
    out = calibrated_copy(smap, cal, report)
    out.metadata["self_calibration"] = {"holdout_every": int(cfg.calibration_holdout or 0),
                                        "chunks": int(cfg.calibration_chunks), "n_heldout": int(held.sum()),
                                        "retrained_on_all": bool(cfg.calibration_retrain),
                                        "learned_noise_var_m2": learned_noise,
                                        "noise_var_m2": smap.noise,
                                        "wall_s": time.perf_counter() - t0}
    log.info("self-calibration: variance_scale %.3g, model_error_var_m2 %.3g", cal.variance_scale,
             cal.model_error_var_m2)
    return out


def _train_map(
    xy: ArrayLike,
    z: ArrayLike,
    cov_xy: ArrayLike | None,
    cfg: TrainConfig,
    progress: bool,
    callback: Callable[[int, float, float], bool] | None,
    max_memory: int | str | None = None,
) -> SVGPMap:
    """One training run in ``cfg.dtype`` (``train_map`` without the float64 fallback)."""
    messages: list[str] = []
    t0 = time.perf_counter()
    td = setup_data(xy, z, cov_xy, mode=cfg.mode, num_inducing=cfg.num_inducing, batch_size=cfg.batch_size,
                    standardize=cfg.standardize_inputs, messages=messages,
                    standardize_targets=cfg.standardize_targets)
    n_hyper = 0 if cfg.hyper_init != "collapsed" else min(td.n, cfg.hyper_init_points or max(2000, 8 * td.num_inducing))
    check_memory(training_nbytes(td.num_inducing, td.batch_size, n_hyper, 4 if cfg.dtype == "float32" else 8),
                 f"training with {td.num_inducing} inducing points and {td.batch_size}-point minibatches "
                 "(--inducing, --batch)", max_memory)
    dtype = torch.float64 if cfg.dtype == "float64" else torch.float32
    device = resolve_device(cfg.device, flag="TrainConfig.device")
    natural = cfg.optimizer == "ngd"
    with torch.random.fork_rng(devices=[]):
        # Global seeding only for GPyTorch's own random variational init; forked so that the
        # caller's torch RNG state is untouched. The order of the draws below is part of the
        # "same seed -> same map" contract: inducing init, hyperparameter start, minibatches.
        torch.manual_seed(cfg.seed)
        rng = np.random.default_rng(cfg.seed)
        model, lik = build_model(td.xs, td.num_inducing, inducing_init=cfg.inducing_init, nu=cfg.nu, ard=cfg.ard,
                                 natural=natural, dtype=dtype, device=device, rng=rng)
        xy_t = torch.as_tensor(td.xs, dtype=dtype, device=device)
        z_t = torch.as_tensor(td.z_train, dtype=dtype, device=device)
        hyper_info = start_hyperparameters(model, lik, xy_t, z_t, method=cfg.hyper_init,
                                           n_points=cfg.hyper_init_points, iters=cfg.hyper_init_iters,
                                           rng=rng, messages=messages)
        batches = Minibatches(td, xy_t, z_t, cfg.seed)
        opt = make_optimisers(model, lik, num_data=td.n, natural=natural, lr=cfg.lr, ngd_lr=cfg.ngd_lr)
        offset = math.log(td.scale_z)  # per-datum log-Jacobian: ELBOs in metres
        settings = LoopSettings(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(LoopSettings)
                                   if f.name != "loss_offset"}, loss_offset=offset)
        loop = run_loop(model, lik, opt, batches, settings, progress=progress, callback=callback, messages=messages)
        wall = time.perf_counter() - t0 - loop.trace.eval_spent
        if loop.best_state is not None:
            model.load_state_dict(loop.best_state[0])
            lik.load_state_dict(loop.best_state[1])
        final_full = full_elbo(model, lik, xy_t, z_t) - offset if cfg.full_elbo_every else None
        model, lik = finish_model(model, lik, td, standardized=cfg.standardize_inputs, natural=natural,
                                  device=device)
        if device.type != "cpu":  # the map (and its file) lives on the CPU whatever trained it
            model, lik = model.cpu(), lik.cpu()
    md = map_metadata(dataclasses.asdict(cfg), td, loop, hyper_info=hyper_info, wall_s=wall,
                      final_full_elbo=final_full, messages=messages)
    return SVGPMap(model, lik, md)


def train_map_from_points(points: PointSet, config: TrainConfig | None = None, progress: bool = True,
                          max_memory: int | str | None = None) -> SVGPMap:
    """:func:`train_map` on a :class:`maps.points_io.PointSet`; its source metadata goes into ``metadata["data_source"]``."""
    if not isinstance(points, PointSet):
        raise ValueError(f"points must be a maps.points_io.PointSet, got {type(points).__name__}")
    smap = train_map(points.xy, points.z, points.cov_xy, config=config, progress=progress, max_memory=max_memory)
    src = {k: v for k, v in points.metadata.items() if _jsonable(v)}
    smap.metadata["data_source"] = src
    return smap


def split_holdout_lines(points: PointSet, every: int) -> tuple[PointSet, NDArray[np.bool_], dict[str, Any]]:
    """Hold out every ``every``-th straight survey line of ``points``' mission (``maps.survey_lines``).

    ``points`` must come from ``maps.points_io.load_points`` of a mission, or of a UI dataset with
    ``mission=``. → ``(training points, held-out mask (N,), metadata["holdout"] record)``.
    """
    ping, mission = point_ping_index(points.metadata, len(points))
    lines, held_ids, held_ping = heldout_pings(mission, every)
    held = held_ping[ping]
    if held.all():
        raise ValueError("every training point lies on a held-out line: use a larger --holdout-lines")
    keep = ~held
    train = PointSet(xy=points.xy[keep], z=points.z[keep],
                     cov_xy=None if points.cov_xy is None else points.cov_xy[keep], metadata=dict(points.metadata))
    mpath = points.metadata["source"] if points.metadata.get("kind") == "mission" else points.metadata["mission"]
    rec = holdout_record(mission, mpath, lines, held_ids, every, int(keep.sum()), int(held.sum()))
    return train, held, rec


def _jsonable(v: Any) -> bool:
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
    parser.add_argument("--out", "-o", required=True,
                        help="output map file (one file, SVGPMap format); its folder must exist")
    add_force_argument(parser)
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
    parser.add_argument("--holdout-lines", type=int, default=None, metavar="K",
                        help="hold out every K-th straight survey line of the training section (K >= 2; needs a "
                        "mission, or a UI dataset with --mission), recorded in the map for `auvgp calibrate-map`")
    parser.add_argument("--calibration-holdout", type=int, default=d.calibration_holdout, metavar="K",
                        help="calibrate the map's variance on its own training data: hold out every K-th of "
                        "--calibration-chunks runs of consecutive soundings, train, fit the calibration on them, "
                        "retrain on all (twice the training time); stored in the map, applied by every predictor")
    parser.add_argument("--calibration-chunks", type=int, default=d.calibration_chunks,
                        help="runs of consecutive soundings for --calibration-holdout")
    parser.add_argument("--calibration-noise-var", type=float, default=None, metavar="M2",
                        help="with --calibration-holdout: the sounding noise variance (m²; e.g. the echo sounder's "
                        "specification) to score the held-out runs with and to store as the map's noise, so that "
                        "unresolved relief goes into the map's variance (default: the learned noise)")
    parser.add_argument("--kind", choices=("auto", "mission", "ui", "points"), default="auto", help="input file kind")
    parser.add_argument("--columns", default=None,
                        help="point clouds: comma-separated column names or 0-based indices for x,y,z[,sxx,sxy,syy]")
    parser.add_argument("--crs", default=None, metavar="CRS",
                        help="point clouds: x/y are projected metres in this CRS (e.g. EPSG:32633; pyproj, the geo "
                        "extra), stored in the map file")
    parser.add_argument("--lonlat", action=argparse.BooleanOptionalAction, default=None,
                        help="point clouds: x/y columns are longitude/latitude (degrees), projected to local metres "
                        "(default: only when the header names lon/lat)")
    parser.add_argument("--depth-positive-down", action=argparse.BooleanOptionalAction, default=None,
                        help="point clouds: z column is a positive-down depth (m), negated to z up "
                        "(default: detected from a depth/bathymetry column name with mostly positive values)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--device", choices=DEVICE_CHOICES, default="cpu",
                        help="where the model, data and minibatches live: cpu (default), cuda, or auto "
                             "(cuda when a GPU is available, else cpu)")
    parser.add_argument("--max-memory", type=parse_size, default=None, metavar="SIZE",
                        help="memory limit such as 8G (default: $AUVGP_MAX_MEMORY or half the RAM)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def cli_main(args: argparse.Namespace) -> int:
    """Run ``auvgp train-map``: load the points, train, write the map, print a summary."""
    if args.threads is not None:
        if args.threads < 1:
            raise ValueError(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(int(args.threads))
    device = str(resolve_device(getattr(args, "device", "cpu")))  # before reading or training: a clear error
    prefer: Literal["mean", "dr"] = "mean" if args.mode == "ui" else "dr"
    d_chunks = TrainConfig().calibration_chunks
    points = load_points(
        args.input, kind=args.kind, prefer=prefer, columns=args.columns, lonlat=args.lonlat,
        crs=getattr(args, "crs", None), z_positive_down=args.depth_positive_down, mission=args.mission,
    )
    inputs = [args.input, args.mission]
    check_output(args.out, inputs=inputs, force=args.force, what="map file")  # before the training, not after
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
        device=device,
        calibration_holdout=getattr(args, "calibration_holdout", None),
        calibration_chunks=getattr(args, "calibration_chunks", d_chunks),
        calibration_noise_var_m2=getattr(args, "calibration_noise_var", None),
    )
    if args.mode == "ui" and points.cov_xy is None:
        print(f"{args.input}: no input covariances: training with deterministic inputs (DI)", file=sys.stderr)
    holdout = None
    if getattr(args, "holdout_lines", None) is not None:
        points, _, holdout = split_holdout_lines(points, args.holdout_lines)
        print(f"held out {len(holdout['line_ids'])} of {holdout['n_lines_training_section']} survey lines "
              f"({holdout['n_heldout_points']} points); training on {holdout['n_train_points']}", file=sys.stderr)
    smap = train_map_from_points(points, cfg, progress=not args.quiet, max_memory=getattr(args, "max_memory", None))
    if holdout is not None:
        smap.metadata["holdout"] = holdout
    smap.save(args.out, force=args.force, inputs=inputs)
    md = smap.metadata
    for msg in md["messages"]:
        print(f"note: {msg}", file=sys.stderr)
    if "z_convention" in points.metadata:  # point clouds: say how the columns were read (lon/lat, depth sign)
        print(f"{args.input}: x/y {'lon/lat projected to local metres' if points.metadata['lonlat'] else 'metres'}; "
              f"{points.metadata['z_convention']}", file=sys.stderr)
    # Which CRS the map frame is in (stored in metadata["data_source"]["projection"]; auvgp predict uses it):
    # a point cloud's, or that of the terrain a mission / UI dataset was simulated over (none: plain metres).
    where = "" if "z_convention" in points.metadata else f" (from the {points.metadata.get('kind', 'input')}'s terrain)"
    print(f"{args.input}: map frame CRS{where}: {describe_crs(points.metadata.get('projection'))}", file=sys.stderr)
    print(
        f"wrote {args.out}: {md['input_mode'].upper()} map, N={md['n_train']} (dropped {md['n_dropped_nonfinite']}), "
        f"S={md['num_inducing']}, {md['steps']} steps ({md['stopped_by']}), ELBO/datum {md['final_elbo']:.4f}, "
        f"{md['wall_s']:.1f} s"
    )
    return 0

