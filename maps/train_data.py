"""Training-data set-up for SVGP map training (``maps.train``): validation of the points and
their input covariances, the input scaling, the sizes S and m, and the minibatch stream
(minibatch indices plus, for uncertain inputs, one sample of each input per step).

Units: inputs ``xy`` in the map frame (m), depths ``z`` (m, up), covariances (m²). The training
itself sees standardised inputs (``(xy − μ) / σ``, one σ for both axes) when asked to.
"""

from __future__ import annotations

import hashlib
import logging
import math
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from auvgp_env.limits import real_array

__all__ = ["PreparedData", "TrainingData", "BatchSampler", "Minibatches", "prepare_data", "setup_data",
           "input_scaling", "target_scaling", "fingerprint", "note"]

log = logging.getLogger("maps.train")

# Largest |z| (m) and |x|, |y| (m) accepted: the deepest ocean is 11 km and the Earth's
# circumference 40,000 km. Beyond these the data is not metres (or is garbage), and values such
# as 1e300 overflow the data-scaled hyperparameter start (GPyTorch's Positive() constraint fails).
MAX_ABS_Z_M = 1e6
MAX_ABS_XY_M = 1e8

# Relative size of a negative covariance eigenvalue that is treated as round-off and clamped
# (counted in metadata) rather than rejected.
_COV_REPAIR_RTOL = 1e-6


def note(msg: str, messages: list[str]) -> None:
    """Record a user-facing training message (kept in the map's ``metadata["messages"]``) and log it."""
    messages.append(msg)
    log.warning(msg)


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


def _as_arrays(
    xy: ArrayLike, z: ArrayLike, cov_xy: ArrayLike | None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]:
    """Float64 ``(N, 2)``, ``(N,)`` and ``(N, 2, 2)`` arrays (packed ``(N, 3)`` covariances unpacked)."""
    # Non-finite rows are allowed here (dropped and counted later); complex and non-numeric are not.
    xy_a = real_array(xy, "training inputs xy", finite=False)
    z_a = real_array(z, "training depths z", finite=False)
    if xy_a.ndim != 2 or xy_a.shape[1] != 2:
        raise ValueError(f"xy must have shape (N, 2) (map-frame x, y in m), got {xy_a.shape}")
    n = xy_a.shape[0]
    if z_a.ndim == 2 and z_a.shape[1] == 1:
        z_a = z_a[:, 0]
    if z_a.shape != (n,):
        raise ValueError(f"z must have shape ({n},) to match xy {xy_a.shape}, got {z_a.shape}")
    cov_a = None
    if cov_xy is not None:
        cov_a = real_array(cov_xy, "input covariances cov_xy", finite=False)
        if cov_a.shape == (n, 3):  # packed [sxx, sxy, syy] rows are accepted too
            cov_a = np.stack([cov_a[:, [0, 1]], cov_a[:, [1, 2]]], axis=1)
        if cov_a.shape != (n, 2, 2):
            raise ValueError(f"cov_xy must have shape ({n}, 2, 2) (m²), got {cov_a.shape}")
    return xy_a, z_a, cov_a


def _check_covariances(cov_a: NDArray[np.float64]) -> int:
    """Raise ValueError for asymmetric or clearly indefinite 2×2 rows; → rows with round-off negatives."""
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
    return int((lmin < 0).sum())


def _check_magnitudes(xy: NDArray[np.float64], z: NDArray[np.float64]) -> None:
    """Refuse depths and coordinates too large to be metres (they overflow the training start)."""
    zmax, xymax = float(np.max(np.abs(z))), float(np.max(np.abs(xy)))
    if zmax > MAX_ABS_Z_M:
        i = int(np.argmax(np.abs(z)))
        raise ValueError(f"training depth z = {z[i]:.6g} m at row {i} is beyond +-{MAX_ABS_Z_M:g} m: z must be in "
                         "metres (check the z column, its units, or --depth-positive-down)")
    if xymax > MAX_ABS_XY_M:
        i = int(np.argmax(np.max(np.abs(xy), axis=1)))
        raise ValueError(f"training input xy = {xy[i].tolist()} m at row {i} is beyond +-{MAX_ABS_XY_M:g} m: x, y "
                         "must be metres in a local frame (pass --lonlat for longitude/latitude degrees)")


def _check_footprint(xy: NDArray[np.float64]) -> None:
    """Refuse data that cannot make a map: fewer than 3 points, or points that span no area."""
    n = xy.shape[0]
    if n < 3:
        raise ValueError(f"need at least 3 training points spanning an area, got {n}; a map needs a survey, not "
                         "single soundings")
    span = np.ptp(xy, axis=0)
    if not (span[0] > 0 and span[1] > 0):
        raise ValueError(f"the {n} training points span no area (x range {span[0]:.3g} m, y range {span[1]:.3g} m: "
                         "all at one xy or on one line); a map needs points spread in both x and y")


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
    xy_a, z_a, cov_a = _as_arrays(xy, z, cov_xy)
    n = xy_a.shape[0]
    ok = np.isfinite(xy_a).all(1) & np.isfinite(z_a)
    if cov_a is not None:
        ok &= np.isfinite(cov_a).all((1, 2))
    n_bad = int(n - ok.sum())
    if n_bad:
        xy_a, z_a = xy_a[ok], z_a[ok]
        cov_a = cov_a[ok] if cov_a is not None else None
    if n == 0:
        raise ValueError("no training points: the input is empty (0 rows); check the file, the --columns "
                         "or, for a mission, that it has a training section")
    if xy_a.shape[0] == 0:
        raise ValueError(f"no finite training points: all {n} rows have NaN/inf in xy, z or cov_xy")
    _check_magnitudes(xy_a, z_a)
    chol = None
    n_rep = 0
    if cov_a is not None:
        n_rep = _check_covariances(cov_a)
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


def fingerprint(xy: NDArray[np.float64], z: NDArray[np.float64], cov: NDArray[np.float64] | None) -> str:
    """sha256 of the float64 training arrays as used (after dropping non-finite rows)."""
    h = hashlib.sha256()
    for arr in (xy, z) + ((cov,) if cov is not None else ()):
        a = np.ascontiguousarray(arr, dtype=np.float64)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def input_scaling(xy: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """Centre (m) and one isotropic scale (m, RMS of the per-axis standard deviations) of the inputs."""
    mu = xy.mean(0)
    sc = float(np.sqrt(np.mean(xy.var(0))))
    return mu, (sc if sc > 0 and math.isfinite(sc) else 1.0)


def target_scaling(z: NDArray[np.float64]) -> tuple[float, float]:
    """Centre (m) and scale (m) of the depths: their mean and ``max(std, 1 m)``.

    The floor keeps small-relief data in metres-sized units: GPyTorch's noise floor (1e-4 in
    training units) must stay below the noise the map can need once converted back (1e-4 scale² m²).
    """
    mu = float(np.mean(z))
    sd = float(np.std(z))
    return mu, (sd if math.isfinite(sd) and sd > 1.0 else 1.0)


@dataclass
class TrainingData:
    """The validated data with the sizes and scaling training uses.

    ``ui``: uncertain inputs are used (mode "ui" and covariances given). ``num_inducing`` S and
    ``batch_size`` m are the requested ones reduced to N where N is smaller. ``xs`` are the
    training inputs ``(xy − mu_xy) / scale_xy`` (``mu_xy`` in m, ``scale_xy`` in m; 0 and 1
    without standardisation); ``zs`` the training targets ``(z − mu_z) / scale_z`` (m; 0 and 1
    without target standardisation).
    """

    data: PreparedData
    ui: bool
    num_inducing: int
    batch_size: int
    mu_xy: NDArray[np.float64]
    scale_xy: float
    xs: NDArray[np.float64]
    mu_z: float = 0.0
    scale_z: float = 1.0
    zs: NDArray[np.float64] | None = None

    @property
    def z_train(self) -> NDArray[np.float64]:
        """The targets the optimiser sees (standardised when asked for)."""
        return self.data.z if self.zs is None else self.zs

    @property
    def n(self) -> int:
        """N, the number of (finite) training points."""
        return int(self.data.xy.shape[0])


def setup_data(
    xy: ArrayLike,
    z: ArrayLike,
    cov_xy: ArrayLike | None,
    *,
    mode: str,
    num_inducing: int,
    batch_size: int,
    standardize: bool,
    messages: list[str],
    standardize_targets: bool = False,
) -> TrainingData:
    """``prepare_data`` plus the DI/UI choice, S and m reduced to N, the input and target scaling.

    Every drop, repair or reduction is reported in ``messages`` (and logged).
    """
    data = prepare_data(xy, z, cov_xy)
    _check_footprint(data.xy)
    if data.n_dropped_nonfinite:
        note(
            f"dropped {data.n_dropped_nonfinite} of {data.n_input} training points with NaN/inf in xy, z or cov_xy",
            messages,
        )
    if data.n_cov_repaired:
        note(f"clamped round-off negative eigenvalues of {data.n_cov_repaired} input covariances to 0", messages)
    ui = mode == "ui" and data.cov_xy is not None
    if mode == "ui" and data.cov_xy is None:
        log.info("no input covariances given: training with deterministic inputs (DI)")
    N = data.xy.shape[0]
    S = int(num_inducing)
    if N < S:
        note(f"only {N} training points for {S} inducing points: reducing S to {N}", messages)
        S = N
    m = min(int(batch_size), N)
    if m < batch_size:
        log.info("batch size %d > %d points: using full batches", batch_size, N)
    # The paper's code trains on standardised inputs; Adam's lr 0.1 means 0.1 σ per step for
    # the inducing locations and lengthscales there, but only 0.1 m in raw metres (hundreds of
    # times slower on a km-sized survey). One scale for both axes keeps the map exactly
    # convertible back to metres (Z = μ + σ Z', ℓ = σ ℓ') at the end.
    mu_xy, sc_xy = input_scaling(data.xy) if standardize else (np.zeros(2), 1.0)
    xs = (data.xy - mu_xy) / sc_xy
    # Depths of hundreds of metres would leave the data-scaled start's softplus parameters (outputscale,
    # noise in m²) at 1e4..1e6, where Adam's lr 0.1 barely moves them and float32 loses the
    # residuals; the optimiser sees z-scores instead and the map is converted back to metres exactly.
    mu_z, sc_z = target_scaling(data.z) if standardize_targets else (0.0, 1.0)
    zs = (data.z - mu_z) / sc_z if standardize_targets else None
    return TrainingData(data=data, ui=ui, num_inducing=S, batch_size=m, mu_xy=mu_xy, scale_xy=sc_xy, xs=xs,
                        mu_z=mu_z, scale_z=sc_z, zs=zs)


class BatchSampler:
    """Minibatch indices without replacement: consecutive slices of seeded random permutations.

    A fresh permutation starts whenever fewer than m indices are left (the remainder is skipped),
    so each step sees m distinct points and every point is seen about once per N/m steps.
    """

    def __init__(self, n: int, m: int, generator: torch.Generator) -> None:
        self.n, self.m, self.gen = n, m, generator
        self.perm = torch.randperm(n, generator=generator)
        self.pos = 0

    def next(self) -> torch.Tensor:
        """The next ``(m,)`` index tensor."""
        if self.m >= self.n:
            return self.perm  # full batch: the same set each step (order is irrelevant to the ELBO)
        if self.pos + self.m > self.n:
            self.perm = torch.randperm(self.n, generator=self.gen)
            self.pos = 0
        idx = self.perm[self.pos : self.pos + self.m]
        self.pos += self.m
        return idx


class Minibatches:
    """The stream of training minibatches ``(x (m, 2), y (m,))`` in training units.

    For uncertain inputs each input is replaced by one sample of N(x̄_i, Σ_i) per step (Σ from
    the Cholesky factors ``chol_xy`` in m, scaled by ``scale_xy``). The minibatch indices and the
    UI samples come from two generators seeded from ``seed``, so the minibatch sequence is the
    same in DI and UI.
    """

    def __init__(self, td: TrainingData, xy_t: torch.Tensor, z_t: torch.Tensor, seed: int) -> None:
        self.xy_t, self.z_t = xy_t, z_t
        dtype, device = xy_t.dtype, xy_t.device
        self.L_t = (
            torch.as_tensor(td.data.chol_xy / td.scale_xy, dtype=dtype, device=device)
            if td.ui and td.data.chol_xy is not None else None
        )
        batch_gen = torch.Generator().manual_seed(seed)
        # UI samples come from their own stream so the minibatch sequence is the same as in DI.
        self.sample_gen = torch.Generator().manual_seed(seed + 0x5EED)
        self.sampler = BatchSampler(td.n, td.batch_size, batch_gen)

    def next(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The next minibatch ``(x, y)``."""
        idx = self.sampler.next()
        x = self.xy_t[idx]
        if self.L_t is not None:
            # The one line where UI differs from DI: one sample per input, x ~ N(p̄, Σ).
            eps = torch.randn(idx.shape[0], 2, 1, generator=self.sample_gen, dtype=self.xy_t.dtype).to(self.xy_t.device)
            x = x + (self.L_t[idx] @ eps)[..., 0]
        return x, self.z_t[idx]
