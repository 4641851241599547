"""``CompiledPredictor``: the exact predictive of an SVGP map without autograd (registered as
``"compiled"`` in ``maps.predictor``'s registry).

It implements ``maps.predictor.MapPredictor``: ``predict(xy (..., 2), include_noise=False)
-> (mean, var)`` float64 arrays of shape ``xy.shape[:-1]`` (map frame, m; z up; var in m²).
It reads the map through the structural ``maps.svgp_model.SVGPParameters`` protocol (which
``maps.svgp_map.SVGPMap`` satisfies), so this module does not import ``maps.svgp_map``: that
module imports this one.

``CompiledPredictor`` evaluates exactly the predictive of GPyTorch's whitened
``VariationalStrategy`` in eval mode::

    L  = chol(K_ZZ + j I)              (j = the strategy's jitter_val, 1e-6 in float64; GPyTorch's
                                        psd_safe_cholesky, so extra jitter on failure matches too)
    α  = L⁻ᵀ m                          (m = whitened variational mean)
    M  = L⁻ᵀ (S_q − I) L⁻¹              (S_q = whitened variational covariance)
    mean(x) = c + k(x, Z) α
    var(x)  = σ² + j + k(x, Z) M k(Z, x)     [+ noise]

(GPyTorch adds the same jitter j to the data-data block, hence the ``+ j``.) The caches are
built once in float64; the Matérn kernel rows are computed from exact coordinate differences
(no ‖a‖² + ‖b‖² − 2ab expansion), with no autograd, in chunks of queries to bound memory.

The variance term is evaluated with half the flops of the dense product ``(k M) · k``: the
symmetric indefinite M is factorised once, M = P T Λ Tᵀ Pᵀ (Bunch–Kaufman LDLᵀ, its 2 × 2
pivots rotated to diagonal form), the inducing points are stored in the pivot order P, and per
query ``k Mk = Σ_i λ_i u_i²`` with ``u = k_P T``: a lower-triangular product (n·S² flops instead
of 2·n·S²), done as a staircase of GEMM blocks. A float64 self-check at build time compares
this form with the dense one on probe points and falls back to the dense form if they differ
by more than ``_LDL_CHECK_RTOL`` (``variance_form`` says which is used).

Bad input: queries whose last dimension is not 2, or that are not real numbers, raise
``ValueError``; non-finite query rows give NaN outputs and are counted in ``n_nan``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import gpytorch
import numpy as np
import scipy.linalg
import torch
from linear_operator.utils.cholesky import psd_safe_cholesky
from numpy.typing import ArrayLike, NDArray

from maps.calibration import IDENTITY, MapCalibration
from maps.predictor import QueryCounters, as_queries, register_predictor
from maps.svgp_model import SVGPModel, SVGPParameters

__all__ = ["CompiledPredictor", "resolve_device", "DEVICE_CHOICES"]


# Queries per block in the compiled predictor: a (chunk × S) float64 block is 4 MB at S = 1000.
# Chunks of 128–1024 timed within 2 % of each other single-threaded (bench --chunk-sweep);
# fewer, larger GEMMs help when torch runs several threads.
# Public so that the test suite's portability check can force small blocks (tests/conftest.py).
CPU_CHUNK = 512
# Columns per GEMM of the triangular product: the staircase does S²/2·(1 + b/S) multiply-adds.
_TRI_BLOCK = 128
# Largest relative gap (of the latent variance) allowed between the factorised and the dense
# variance term on the build-time probe set; above it the dense form is used. Measured gaps:
# ~1e-13 on trained maps, 1e-9–4e-8 on maps with near-duplicate inducing points, where the
# dense form itself is equally far from GPyTorch (both are round-off of an M with ‖M‖ ~ 1/j);
# the bound keeps a 100× margin under the 1e-5 agreement requirement.
_LDL_CHECK_RTOL = 1e-7
# The devices the CLIs offer (``--device``): ``auto`` is CUDA when torch sees a GPU, else the CPU.
DEVICE_CHOICES = ("cpu", "cuda", "auto")
# Queries per block on a CUDA device: large blocks keep the GPU busy (on the CPU, 512 is as fast as
# 2048-8192: measured 43k vs 40k and 33k q/s float64 at S = 1000 on 2 threads).
CUDA_CHUNK = 65536


def resolve_device(device: str | torch.device, flag: str = "--device") -> torch.device:
    """The torch device for ``device`` (``"cpu"``, ``"cuda"``, ``"cuda:N"`` or ``"auto"``).

    ``auto`` is ``cuda`` when torch sees a GPU, else ``cpu``. A CUDA device asked for on a
    machine without one (or an unknown name) is one ``ValueError`` naming ``flag`` and the fix.
    """
    name = str(device).strip().lower()
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except (RuntimeError, ValueError):
        raise ValueError(f"{flag} {device!r} is not a device: use one of {', '.join(DEVICE_CHOICES)}") from None
    if dev.type == "cpu":
        return dev
    if dev.type != "cuda":
        raise ValueError(f"{flag} {device!r} is not supported: use one of {', '.join(DEVICE_CHOICES)}")
    if not torch.cuda.is_available():
        why = "this torch build has no CUDA support" if torch.version.cuda is None else "torch finds no CUDA GPU"
        raise ValueError(f"{flag} {device!r}: CUDA is not available on this machine ({why}); "
                         f"use {flag} cpu (or {flag} auto, which falls back to the CPU)")
    if dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ValueError(f"{flag} {device!r}: only {torch.cuda.device_count()} CUDA device(s) here; "
                         f"use {flag} cuda or cuda:0")
    return dev


# A float32 compiled predictor warns when its measured error on the map exceeds these.
FLOAT32_MEAN_WARN_M = 1e-3
FLOAT32_VAR_REL_WARN = 1e-3


def _matern(r: NDArray[Any], nu: float, out: NDArray[Any] | None = None) -> NDArray[Any]:
    """Unit-variance Matérn correlation of scaled distances ``r`` (in place when ``out is r``)."""
    if nu == 0.5:
        return np.exp(np.negative(r, out=out), out=out)
    if nu == 1.5:
        s = math.sqrt(3.0) * r
        return np.multiply(1.0 + s, np.exp(-s), out=out)
    s = math.sqrt(5.0) * r
    return np.multiply(1.0 + s + (s * s) / 3.0, np.exp(-s), out=out)


def _kernel_rows_numpy(qs: NDArray[Any], z0: NDArray[Any], z1: NDArray[Any], nu: float,
                       k: NDArray[Any], w: NDArray[Any]) -> NDArray[Any]:
    """Matérn correlations ρ(q, Z) into ``k`` (n, S) from exact differences; ``w`` is scratch."""
    np.subtract(qs[:, 0:1], z0, out=k)
    np.multiply(k, k, out=k)
    np.subtract(qs[:, 1:2], z1, out=w)
    np.multiply(w, w, out=w)
    k += w
    np.sqrt(k, out=k)
    if nu == 0.5:
        np.negative(k, out=k)
        return np.exp(k, out=k)
    if nu == 1.5:
        k *= math.sqrt(3.0)  # s
        np.negative(k, out=w)
        np.exp(w, out=w)  # e^{-s}
        k += 1.0
        k *= w
        return k
    k *= math.sqrt(5.0)  # s
    np.multiply(k, 1.0 / 3.0, out=w)
    w += 1.0
    w *= k
    w += 1.0  # 1 + s + s²/3
    np.negative(k, out=k)
    np.exp(k, out=k)
    k *= w
    return k


def _kernel_rows_torch(qs: torch.Tensor, z0: torch.Tensor, z1: torch.Tensor, nu: float,
                       k: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Torch twin of ``_kernel_rows_numpy`` (same operations, same order)."""
    torch.sub(qs[:, 0:1], z0, out=k)
    k.square_()
    torch.sub(qs[:, 1:2], z1, out=w)
    k.addcmul_(w, w)
    k.sqrt_()
    if nu == 0.5:
        return k.neg_().exp_()
    if nu == 1.5:
        k.mul_(math.sqrt(3.0))
        torch.neg(k, out=w).exp_()
        return k.add_(1.0).mul_(w)
    k.mul_(math.sqrt(5.0))
    torch.mul(k, 1.0 / 3.0, out=w).add_(1.0).mul_(k).add_(1.0)
    return k.neg_().exp_().mul_(w)


def _factorise_middle(Ms: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.float64]]:
    """Symmetric indefinite ``Ms = P T diag(λ) Tᵀ Pᵀ`` → ``(perm, T, λ)``.

    Bunch–Kaufman LDLᵀ (``scipy.linalg.ldl``): ``Ms[perm][:, perm] = T₀ D T₀ᵀ`` with T₀ unit
    lower triangular and D block diagonal (1 × 1 and 2 × 2 pivots). Each 2 × 2 block is
    diagonalised by its own rotation, applied to the pair of columns of T₀; T is then lower
    triangular except one entry just above the diagonal in each rotated pair, so column c of
    T has nonzeros only in rows ≥ c − 1.
    """
    lu, d, perm = scipy.linalg.ldl(Ms, lower=True, hermitian=True)
    T = np.ascontiguousarray(lu[perm])
    lam = np.diag(d).copy()
    pairs = np.flatnonzero(np.diag(d, 1) != 0.0)
    if pairs.size:
        blocks = np.stack([d[pairs, pairs], d[pairs, pairs + 1], d[pairs + 1, pairs], d[pairs + 1, pairs + 1]], axis=1)
        w, V = np.linalg.eigh(blocks.reshape(-1, 2, 2))
        a, b = T[:, pairs].copy(), T[:, pairs + 1].copy()
        T[:, pairs] = a * V[:, 0, 0] + b * V[:, 1, 0]
        T[:, pairs + 1] = a * V[:, 0, 1] + b * V[:, 1, 1]
        lam[pairs] = w[:, 0]
        lam[pairs + 1] = w[:, 1]
    return perm.astype(np.intp), T, lam


def _initialise_variational(model: SVGPModel) -> None:
    """Make GPyTorch initialise q(u) to the prior (or whiten old parameters) now, if it has not.

    GPyTorch does it on the first call; doing that call here means the caches hold what GPyTorch
    itself would predict with. The model's train/eval mode is restored.
    """
    strategy = model.variational_strategy
    if bool(strategy.variational_params_initialized.item()) and bool(strategy.updated_strategy.item()):
        return
    was_training = model.training
    model.eval()
    with torch.no_grad():
        model(strategy.inducing_points[:1].detach())
    model.train(was_training)


class CompiledPredictor(QueryCounters):
    """Exact fast predictive of an ``SVGPMap`` (no autograd, float64 caches).

    Args:
        svgp_map: the map to compile (read once; later changes to its model are not seen).
        dtype: dtype of the per-query maths: ``np.float64`` (exact) or ``np.float32`` (about
            2× faster; see docs/maps-prediction.md for its measured error). Caches stay float64.
        chunk_size: queries per block (memory ≈ chunk_size × (2 S + 129) × 8 bytes in float64).
        backend: ``"numpy"`` or ``"torch"`` (torch tensors, no autograd) for the kernel rows and
            the products; both give the same numbers to round-off. ``"auto"``: torch (the
            faster of the two on the benchmark CPU, single-threaded, in both dtypes).
        device: where the torch backend's caches and per-query blocks live (``"cpu"``,
            ``"cuda"``, ``"auto"``: :func:`resolve_device`); results come back as numpy arrays.
            The CPU path is the same code as without a device (same numbers, bit for bit); on a
            GPU pass a large ``chunk_size`` (``CUDA_CHUNK``).

    ``n_outside`` counts finite queries outside the map extent (answered anyway: the GP reverts
    to its prior there).

    Attributes beyond the caches: ``variance_form`` (``"ldl"``: factorised middle term, n·S²
    flops; ``"dense"``: fallback, 2·n·S²), ``ldl_check_rel`` (measured relative gap between the
    two forms on the probe set, float64), ``perm`` (pivot order of the inducing points),
    ``float32_error`` (float32 only: measured max errors, see ``_measure_float32_error``).
    """

    def __init__(
        self,
        svgp_map: SVGPParameters,
        dtype: type | np.dtype = np.float64,
        chunk_size: int | None = None,
        backend: str = "auto",
        device: str | torch.device = "cpu",
    ) -> None:
        dt = np.dtype(dtype)
        self.device = resolve_device(device, flag="device")
        if self.device.type != "cpu" and backend == "numpy":
            raise ValueError(f"backend 'numpy' runs on the CPU only, got device {str(device)!r}: use backend 'torch'")
        if dt not in (np.dtype(np.float64), np.dtype(np.float32)):
            raise ValueError(f"CompiledPredictor dtype must be float64 or float32, got {dt}")
        if backend == "auto":
            # Measured single-threaded on the benchmark CPU (benchmarks/bench_map_predict.py,
            # S = 1000): torch (MKL) beats numpy (OpenBLAS) on the staircase GEMMs in both
            # dtypes (float64 23.0k vs 17.4k q/s, float32 45.7k vs 42.1k).
            backend = "torch"
        if backend not in ("numpy", "torch"):
            raise ValueError(f"backend must be 'numpy', 'torch' or 'auto', got {backend!r}")
        if chunk_size is None:
            chunk_size = CPU_CHUNK  # read at call time, not at import
        if int(chunk_size) < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        self.dtype = dt
        self.backend = backend
        self.chunk_size = int(chunk_size)
        self.extent = svgp_map.extent
        model = svgp_map.model
        strategy = model.variational_strategy
        _initialise_variational(model)
        self.nu = float(model.nu)
        self.jitter = float(strategy.jitter_val)
        self.constant_mean = svgp_map.constant_mean
        self.outputscale = svgp_map.outputscale
        self.noise = svgp_map.noise
        self.lengthscale = svgp_map.lengthscale
        # The map's variance calibration (maps.calibration), applied by predict (not predict_latent).
        self.calibration: MapCalibration = getattr(svgp_map, "calibration", IDENTITY)
        Z = svgp_map.inducing_points
        # Coordinates are shifted to the extent centre so that float32 queries keep cm precision.
        x0, x1, y0, y1 = self.extent
        self.origin = np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0])
        self.Zs = (Z - self.origin) / self.lengthscale  # (S, 2) scaled, centred
        self._whitened_caches(strategy)
        self._select_variance_form(dt)
        self.reset_counters()

    def _whitened_caches(self, strategy: gpytorch.variational.VariationalStrategy) -> None:
        """``L``, ``alpha`` and the middle term ``M`` (float64) of the whitened predictive."""
        with torch.no_grad():
            Kzz = self.outputscale * _matern(self._scaled_dist(self.Zs, self.Zs), self.nu)
            Kzz_t = torch.from_numpy(Kzz) + self.jitter * torch.eye(Kzz.shape[0], dtype=torch.float64)
            L = psd_safe_cholesky(Kzz_t)
            q = strategy._variational_distribution()
            m = q.mean.detach().double().reshape(-1, 1)
            Sq = q.covariance_matrix.detach().double()
            eye = torch.eye(Sq.shape[0], dtype=torch.float64)
            alpha = torch.linalg.solve_triangular(L.mT, m, upper=True).reshape(-1)
            C = torch.linalg.solve_triangular(L.mT, Sq - eye, upper=True)  # L⁻ᵀ(S_q − I)
            M = torch.linalg.solve_triangular(L.mT, C.mT, upper=True)  # L⁻ᵀ(S_q − I)L⁻¹
            M = 0.5 * (M + M.mT)
        self.L = L.numpy()
        self.alpha = alpha.numpy()
        self.M = M.numpy()

    def _select_variance_form(self, dt: np.dtype) -> None:
        """Factorise σ⁴M, check the factorised variance form against the dense one (float64,
        probe set), keep the form that passes, build the query-dtype caches and, in float32,
        measure (and warn about) the error on this map."""
        # k(x, Z) = σ² ρ(x, Z): σ² is folded into α and the middle term, so the rows are ρ.
        s2 = self.outputscale
        self.perm, T, lam = _factorise_middle((s2 * s2) * self.M)
        self.Zp = np.ascontiguousarray(self.Zs[self.perm])  # inducing points in pivot order
        self._parts64 = self._make_parts(T, lam, np.dtype(np.float64))
        self._dense64 = self._make_dense(np.dtype(np.float64))
        # Self-check of the factorised form against the dense one (float64, probe set).
        probe = self._probe_points()
        v_ldl = self._mean_var_numpy(probe, self._parts64)[1]
        v_dense = self._mean_var_numpy(probe, self._dense64)[1]
        base = s2 + self.jitter
        self.ldl_check_rel = float(np.max(np.abs(v_ldl - v_dense) / np.maximum(np.abs(base + v_dense), self.jitter)))
        self.variance_form = "ldl" if self.ldl_check_rel <= _LDL_CHECK_RTOL else "dense"
        parts64 = self._parts64 if self.variance_form == "ldl" else self._dense64
        if dt == np.float64:
            self._parts = parts64
        elif self.variance_form == "ldl":
            self._parts = self._make_parts(T, lam, dt)
        else:
            self._parts = self._make_dense(dt)
        if self.backend == "torch":
            self._parts_t = self._torch_parts(self._parts, self.device)
        self.float32_error: dict[str, float] | None = None
        if dt == np.float32:
            self.float32_error = self._measure_float32_error(probe, v_dense)
            if self.float32_error["var_rel"] > FLOAT32_VAR_REL_WARN or self.float32_error["mean_abs_m"] > FLOAT32_MEAN_WARN_M:
                warnings.warn(
                    f"float32 compiled predictor measured errors {self.float32_error} on this map "
                    f"(above {FLOAT32_MEAN_WARN_M} m / {FLOAT32_VAR_REL_WARN} relative); use dtype=np.float64",
                    RuntimeWarning,
                    stacklevel=3,
                )

    def _make_parts(self, T: NDArray[np.float64], lam: NDArray[np.float64], dt: np.dtype) -> dict[str, Any]:
        """Staircase of GEMM blocks of the triangular product, in the query dtype.

        Block [j, j + b) of u = k_P T needs rows ≥ j − 1 of T (rotated 2 × 2 pivots reach one
        row above the diagonal). The first block carries σ²α as an extra column, so the
        mean comes out of the same pass over the kernel rows.
        """
        S = T.shape[0]
        a = self.outputscale * self.alpha[self.perm]
        blocks = []
        for j in range(0, S, _TRI_BLOCK):
            j1 = min(j + _TRI_BLOCK, S)
            j0 = max(j - 1, 0)
            tb = T[j0:, j:j1]
            if j == 0:
                tb = np.concatenate([tb, a[:, None]], axis=1)
            blocks.append((j0, np.ascontiguousarray(tb, dtype=dt), np.ascontiguousarray(lam[j:j1], dtype=dt)))
        return {"form": "ldl", "z0": self.Zp[None, :, 0].astype(dt), "z1": self.Zp[None, :, 1].astype(dt),
                "alpha": a.astype(dt), "blocks": blocks, "width": min(_TRI_BLOCK, S) + 1}

    @staticmethod
    def _torch_parts(parts: dict[str, Any], device: torch.device | None = None) -> dict[str, Any]:
        """The same caches as torch tensors (sharing memory with the numpy arrays; copies on a GPU)."""
        def conv(v: Any) -> Any:
            if isinstance(v, np.ndarray):
                return torch.from_numpy(v)
            if isinstance(v, list):
                return [tuple(conv(a) for a in blk) for blk in v]
            return v

        out = {k: conv(v) for k, v in parts.items()}
        if device is None or device.type == "cpu":
            return out
        return {k: ([tuple(t.to(device) for t in blk) for blk in v] if isinstance(v, list)
                    else v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in out.items()}

    def _use_dense_form(self) -> None:
        """Switch to the dense variance form (2·S² flops per query; for benchmarks and tests)."""
        self.variance_form = "dense"
        self._parts = self._make_dense(self.dtype)
        if self.backend == "torch":
            self._parts_t = self._torch_parts(self._parts, self.device)

    def _make_dense(self, dt: np.dtype) -> dict[str, Any]:
        """Dense middle term ``σ⁴ M`` in pivot order (fallback form: 2·S² flops per query)."""
        s2 = self.outputscale
        Mp = (s2 * s2) * self.M[np.ix_(self.perm, self.perm)]
        return {"form": "dense", "z0": self.Zp[None, :, 0].astype(dt), "z1": self.Zp[None, :, 1].astype(dt),
                "alpha": (s2 * self.alpha[self.perm]).astype(dt), "M": np.ascontiguousarray(Mp, dtype=dt)}

    def _probe_points(self) -> NDArray[np.float64]:
        """Scaled probe queries: the inducing points (smallest variance, worst cancellation)
        plus a 16 × 16 grid over the extent."""
        x0, x1, y0, y1 = self.extent
        gx, gy = np.meshgrid(np.linspace(x0, x1, 16), np.linspace(y0, y1, 16))
        zs = (np.stack([gx.ravel(), gy.ravel()], axis=1) - self.origin) / self.lengthscale
        return np.concatenate([self.Zs, zs], axis=0)

    def _measure_float32_error(self, probe: NDArray[np.float64], v64: NDArray[np.float64]) -> dict[str, float]:
        """Max |Δmean| (m) and max relative |Δvar| of float32 vs float64 (dense) on the probe set."""
        m64 = self._eval_numpy(probe, self._dense64, False)[0]
        mu, v = self._mean_var_numpy(probe.astype(np.float32), self._parts)
        base = self.outputscale + self.jitter
        return {
            "mean_abs_m": float(np.max(np.abs(mu.astype(np.float64) - m64))),
            "var_rel": float(np.max(np.abs((base + v.astype(np.float64)) / (base + v64) - 1.0))),
        }

    @staticmethod
    def _scaled_dist(a: NDArray[Any], b: NDArray[Any]) -> NDArray[Any]:
        d = a[:, None, 0] - b[None, :, 0]
        d *= d
        e = a[:, None, 1] - b[None, :, 1]
        e *= e
        d += e
        return np.sqrt(d, out=d)

    @property
    def num_inducing(self) -> int:
        """Number of inducing points S."""
        return int(self.Zs.shape[0])

    def _eval_numpy(self, qs: NDArray[Any], parts: dict[str, Any], want_var: bool,
                    bufs: tuple[NDArray[Any], ...] | None = None) -> tuple[NDArray[Any], NDArray[Any] | None]:
        """σ²ρα and σ⁴ρMρᵀ for scaled queries ``qs`` (n, 2) (one chunk), numpy/BLAS."""
        n, S, dt = qs.shape[0], self.num_inducing, parts["alpha"].dtype
        if bufs is None:
            bufs = self._buffers_numpy(n, dt, parts)
        k = bufs[0][: n * S].reshape(n, S)
        w = bufs[1][: n * S].reshape(n, S)
        _kernel_rows_numpy(qs, parts["z0"], parts["z1"], self.nu, k, w)
        if not want_var:
            return k @ parts["alpha"], None
        if parts["form"] == "dense":
            np.matmul(k, parts["M"], out=w)
            return k @ parts["alpha"], np.einsum("ij,ij->i", w, k)
        var = np.zeros(n, dtype=dt)
        mean = None
        for j0, tb, lb in parts["blocks"]:
            u = bufs[2][: n * tb.shape[1]].reshape(n, tb.shape[1])
            np.matmul(k[:, j0:], tb, out=u)
            if mean is None:
                mean = u[:, -1].copy()
                u = u[:, :-1]
            u *= u
            var += u @ lb
        assert mean is not None  # the first block always carries the mean column
        return mean, var

    def _mean_var_numpy(self, qs: NDArray[Any], parts: dict[str, Any]) -> tuple[NDArray[Any], NDArray[Any]]:
        """``_eval_numpy`` with the variance term (always returned)."""
        mean, var = self._eval_numpy(qs, parts, True)
        assert var is not None  # want_var=True
        return mean, var

    def _eval_torch(self, qs: NDArray[Any], parts: dict[str, Any], want_var: bool,
                    bufs: tuple[torch.Tensor, ...]) -> tuple[NDArray[Any], NDArray[Any] | None]:
        """Torch twin of ``_eval_numpy`` (same operations on torch tensors, no autograd)."""
        n, S = qs.shape[0], self.num_inducing
        k = bufs[0][: n * S].view(n, S)
        w = bufs[1][: n * S].view(n, S)
        _kernel_rows_torch(torch.from_numpy(qs).to(k.device), parts["z0"], parts["z1"], self.nu, k, w)
        if not want_var:
            return (k @ parts["alpha"]).cpu().numpy(), None
        if parts["form"] == "dense":
            torch.mm(k, parts["M"], out=w)
            return (k @ parts["alpha"]).cpu().numpy(), w.mul_(k).sum(dim=1).cpu().numpy()
        var = torch.zeros(n, dtype=k.dtype, device=k.device)
        mean = None
        for j0, tb, lb in parts["blocks"]:
            u = bufs[2][: n * tb.shape[1]].view(n, tb.shape[1])
            torch.mm(k[:, j0:], tb, out=u)
            if mean is None:
                mean = u[:, -1].clone()
                u = u[:, :-1]
            var.addmv_(u.square_(), lb)
        assert mean is not None  # the first block always carries the mean column
        return mean.cpu().numpy(), var.cpu().numpy()

    @staticmethod
    def _buffers_numpy(n: int, dt: np.dtype, parts: dict[str, Any]) -> tuple[NDArray[Any], ...]:
        S = parts["z0"].shape[1]
        width = parts.get("width", 0)
        return np.empty(n * S, dt), np.empty(n * S, dt), np.empty(n * width, dt)

    def predict_latent(self, xy: ArrayLike, want_var: bool = True) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Latent posterior mean (m) and variance (m²); ``want_var=False`` skips the O(S²) term (var NaN)."""
        q, shape, ok = as_queries(xy)
        n = q.shape[0]
        self.n_queries += n
        self.n_nan += int(n - np.count_nonzero(ok))
        x0, x1, y0, y1 = self.extent
        inside = (q[:, 0] >= x0) & (q[:, 0] <= x1) & (q[:, 1] >= y0) & (q[:, 1] <= y1)
        self.n_outside += int(np.count_nonzero(ok & ~inside))
        mean = np.full(n, np.nan)
        var = np.full(n, np.nan)
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return mean.reshape(shape), var.reshape(shape)
        qs_all = ((q[idx] - self.origin) / self.lengthscale).astype(self.dtype)
        nb = min(self.chunk_size, idx.size)
        block: Callable[..., tuple[NDArray[Any], NDArray[Any] | None]]
        bufs: Any  # numpy or torch buffers, whichever the chosen block works on
        if self.backend == "torch":
            parts = self._parts_t
            tdt = torch.float64 if self.dtype == np.float64 else torch.float32
            S = self.num_inducing
            dev = self.device
            bufs = (torch.empty(nb * S, dtype=tdt, device=dev), torch.empty(nb * S, dtype=tdt, device=dev),
                    torch.empty(nb * self._parts.get("width", 0), dtype=tdt, device=dev))
            block = self._eval_torch
        else:
            parts = self._parts
            bufs = self._buffers_numpy(nb, self.dtype, parts)
            block = self._eval_numpy
        with torch.no_grad():
            for s in range(0, idx.size, self.chunk_size):
                sel = idx[s : s + self.chunk_size]
                mu, v = block(qs_all[s : s + self.chunk_size], parts, want_var, bufs)
                mean[sel] = self.constant_mean + mu.astype(np.float64)
                if v is not None:
                    var[sel] = (self.outputscale + self.jitter) + v.astype(np.float64)
        return mean.reshape(shape), var.reshape(shape)

    def predict(self, xy: ArrayLike, include_noise: bool = False) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Posterior mean z (m) and variance (m²) at ``xy`` ``(..., 2)`` (map frame, m).

        The latent variance goes through ``self.calibration`` (``predict_latent`` is the raw one).
        """
        mean, var = self.predict_latent(xy)
        var = self.calibration.variance(var)
        if include_noise:
            var = var + self.noise
        return mean, var

    def predict_covariance(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Latent posterior covariance (m²) between the points of ``xy`` ``(..., n, 2)`` (map frame, m).

        Returns ``(..., n, n)``: ``σ²ρ(X, X) + σ⁴ ρ(X, Z) M ρ(Z, X)`` (whitened SVGP predictive,
        float64, dense middle term; ``jitter`` on the diagonal), so its diagonal is
        :meth:`predict_latent`'s variance. The map's calibration (``self.calibration``, if any)
        is applied as for the variances. Cost ``n·S² + n²·S`` per set; a non-finite point gives
        NaN in its row and column. This is what the correlated particle-filter likelihood uses.
        """
        a = np.asarray(xy, dtype=np.float64)
        if a.ndim < 2 or a.shape[-1] != 2:
            raise ValueError(f"predict_covariance needs points of shape (..., n, 2) = (x, y) in metres, got {a.shape}")
        lead, n = a.shape[:-2], a.shape[-2]
        q = a.reshape(-1, n, 2)
        qs = (q - self.origin) / self.lengthscale  # (m, n, 2) scaled, centred
        d = self._dense64
        zp = np.stack([d["z0"][0], d["z1"][0]], axis=-1)  # (S, 2) pivot order, as d["M"]
        # Squared distances per axis (no (m, n, S, 2) temporary: this runs once per ping in the filter).
        k = np.square(qs[:, :, None, 0] - zp[None, None, :, 0])
        k += np.square(qs[:, :, None, 1] - zp[None, None, :, 1])
        k = _matern(np.sqrt(k, out=k), self.nu, out=k)  # (m, n, S)
        kxx = np.square(qs[:, :, None, 0] - qs[:, None, :, 0])
        kxx += np.square(qs[:, :, None, 1] - qs[:, None, :, 1])
        kxx = _matern(np.sqrt(kxx, out=kxx), self.nu, out=kxx)  # (m, n, n)
        S = k.shape[-1]
        # One (m·n, S) @ (S, S) product rather than m small ones: the filters of a vector env build
        # tens of sets at once, and one large GEMM blocks better (the same products per row).
        kM = (k.reshape(-1, S) @ d["M"]).reshape(k.shape)
        cov = self.outputscale * kxx + np.matmul(kM, k.transpose(0, 2, 1))
        cov = 0.5 * (cov + cov.transpose(0, 2, 1))  # exact symmetry for the Cholesky downstream
        cov += self.jitter * np.eye(n)
        cal = getattr(self, "calibration", None)
        if cal is not None and not cal.is_identity:
            cov = cal.covariance(cov, q)
        self.n_queries += q.shape[0] * n
        return cov.reshape(*lead, n, n)

    def predict_mean(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Posterior mean only (m): O(S) per query instead of O(S²)."""
        return self.predict_latent(xy, want_var=False)[0]


def _make_compiled(svgp_map: SVGPParameters, *, resolution_m: float = 1.0, **options: Any) -> CompiledPredictor:
    """Registry factory ``"compiled"``: float64 ``CompiledPredictor`` (no grid: ``resolution_m`` unused)."""
    return CompiledPredictor(svgp_map, **options)


register_predictor("compiled", _make_compiled)
