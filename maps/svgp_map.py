"""``SVGPMap``: a trained SVGP bathymetric map, its one-file format and checkpoint import.

A map is the GPyTorch model + Gaussian likelihood of ``maps.svgp_model`` plus a JSON-able metadata
dict (kernel, ν, ARD, S, extent, DI/UI input mode, training-data fingerprint, steps, final
ELBO, ...). ``SVGPMap.predict`` is the slow, exact *reference* path through GPyTorch's own
predictive; ``SVGPMap.compiled()`` and ``SVGPMap.raster()`` build the fast predictors of
``maps.compiled`` and ``maps.raster`` from it (those modules read the map through a structural
protocol and never import this one, so the imports run one way: svgp_map -> raster -> compiled).

File format (schema ``MAP_SCHEMA_VERSION``): one ``torch.save`` file holding only tensors,
strings and ints (so it is read back with ``torch.load(weights_only=True)``, which never
unpickles arbitrary objects)::

    {"format": "auvgp-svgp-map", "schema_version": 1, "metadata_json": "<JSON>",
     "model_state": {name: tensor}, "likelihood_state": {name: tensor}}

Checkpoints of the paper's public code (a plain GPyTorch state dict of a whitened
``VariationalStrategy`` SVGP with attributes ``mean`` / ``cov``, Matérn ν = 2.5) are imported
with ``SVGPMap.from_checkpoint``.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle  # only for its exception type: torch.load(weights_only=True) raises it
import platform
import warnings
import zipfile
from collections.abc import Iterable, Mapping
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import gpytorch
import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from auvgp_env.fileio import atomic_write
from maps.calibration import MapCalibration
from maps.compiled import CompiledPredictor
from maps.map_checks import check_extent, check_finite_tensors, check_map_parameters
from maps.predictor import as_queries
from maps.raster import RasterPredictor
from maps.svgp_model import SVGPModel, make_model

__all__ = ["MAP_SCHEMA_VERSION", "MAP_FORMAT", "SVGPMap", "CHECKPOINT_KEYS", "data_fingerprint"]

MAP_SCHEMA_VERSION = 1
MAP_FORMAT = "auvgp-svgp-map"

# Keys of the paper code's checkpoints (model part prefixed as in ``SVGPModel``). ``mean.constant``
# is the pre-1.9 GPyTorch name of ``mean.raw_constant``; both are accepted.
CHECKPOINT_KEYS: tuple[str, ...] = (
    "variational_strategy.inducing_points",
    "variational_strategy._variational_distribution.variational_mean",
    "variational_strategy._variational_distribution.chol_variational_covar",
    "mean.constant",
    "cov.raw_outputscale",
    "cov.base_kernel.raw_lengthscale",
    "likelihood.noise_covar.raw_noise",
)

# Queries per GPyTorch call in the reference path: bounds the (chunk × S) kernel blocks.
REFERENCE_CHUNK = 4096


def data_fingerprint(*arrays: ArrayLike) -> str:
    """``"sha256:<hex>"`` of the training arrays (dtype, shape and bytes, in order), for metadata.

    Two maps trained on the same data carry the same fingerprint; any change in a value,
    shape or dtype changes it.
    """
    h = hashlib.sha256()
    for a in arrays:
        arr = np.ascontiguousarray(np.asarray(a))
        h.update(f"{arr.dtype.str}{arr.shape}".encode())
        h.update(arr.tobytes())
    return "sha256:" + h.hexdigest()


def _package_versions() -> dict[str, str]:
    versions = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "gpytorch": gpytorch.__version__,
    }
    try:
        versions["auvgp-env"] = version("auvgp-env")
    except PackageNotFoundError:  # not installed as a distribution (e.g. run from a checkout)
        versions["auvgp-env"] = "unknown"
    return versions


def _check_json(metadata: Mapping[str, Any]) -> dict[str, Any]:
    md = dict(metadata)
    try:
        json.dumps(md, allow_nan=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"map metadata must be JSON-serialisable (plain dict/list/str/number): {exc}") from None
    return md


class SVGPMap:
    """A trained SVGP bathymetric map (map frame, metres; z up, depths negative).

    Args:
        model: the ``maps.svgp_model.SVGPModel`` (whitened ``VariationalStrategy``).
        likelihood: its ``gpytorch.likelihoods.GaussianLikelihood`` (noise variance in m²).
        metadata: JSON-able dict describing the map. Keys used here: ``extent``
            ``(xmin, xmax, ymin, ymax)`` (m, map frame) and ``input_mode`` (``"di"``/``"ui"``);
            ``kernel``, ``nu``, ``ard``, ``natural`` and ``num_inducing`` are filled in from the
            model. Training code adds ``data_fingerprint``, ``steps``, ``final_elbo``, ...
    """

    def __init__(
        self,
        model: SVGPModel,
        likelihood: gpytorch.likelihoods.GaussianLikelihood,
        metadata: Mapping[str, Any] | None = None,
    ) -> None:
        if not isinstance(model, SVGPModel):
            raise ValueError(f"model must be a maps.svgp_model.SVGPModel, got {type(model).__name__}")
        if not isinstance(likelihood, gpytorch.likelihoods.GaussianLikelihood):
            raise ValueError(
                f"likelihood must be a gpytorch GaussianLikelihood, got {type(likelihood).__name__}"
            )
        md = _check_json(metadata or {})
        md.setdefault("kernel", "matern")
        md["nu"] = float(model.nu)
        md["ard"] = bool(model.ard)
        md["natural"] = bool(model.natural)
        md["num_inducing"] = int(model.num_inducing)
        # Kept so that load rebuilds the same dtype (GPyTorch's jitter depends on it).
        md["model_dtype"] = str(model.variational_strategy.inducing_points.dtype).replace("torch.", "")
        if "extent" in md and md["extent"] is not None:
            md["extent"] = check_extent(md["extent"])
        mode = md.get("input_mode")
        if mode is not None and mode not in ("di", "ui"):
            raise ValueError(f"metadata input_mode must be 'di' or 'ui', got {mode!r}")
        MapCalibration.from_metadata(md)  # a bad metadata["calibration"] is refused here, not at predict time
        self.model = model
        self.likelihood = likelihood
        self.metadata = md

    # ------------------------------------------------------------------ properties
    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` (m, map frame): from metadata, else the inducing points' box."""
        ext = self.metadata.get("extent")
        if ext is not None:
            return (float(ext[0]), float(ext[1]), float(ext[2]), float(ext[3]))
        z = self.inducing_points
        return (float(z[:, 0].min()), float(z[:, 0].max()), float(z[:, 1].min()), float(z[:, 1].max()))

    @property
    def inducing_points(self) -> NDArray[np.float64]:
        """``(S, 2)`` inducing locations Z (m, map frame)."""
        return self.model.variational_strategy.inducing_points.detach().cpu().double().numpy().copy()

    @property
    def nu(self) -> float:
        """Matérn smoothness ν."""
        return float(self.model.nu)

    @property
    def num_inducing(self) -> int:
        """Number of inducing points S."""
        return int(self.model.num_inducing)

    @property
    def constant_mean(self) -> float:
        """Prior (constant) mean depth (m)."""
        return float(self.model.mean.constant.detach().reshape(-1)[0])

    @property
    def outputscale(self) -> float:
        """Kernel output scale σ² (m²): the prior variance of the latent depth."""
        return float(self.model.cov.outputscale.detach().reshape(-1)[0])

    @property
    def lengthscale(self) -> NDArray[np.float64]:
        """``(2,)`` Matérn lengthscales along x and y (m); equal when not ARD."""
        ls = self.model.cov.base_kernel.lengthscale.detach().double().reshape(-1).cpu().numpy()
        return np.broadcast_to(ls, (2,)).copy()

    @property
    def noise(self) -> float:
        """Likelihood (measurement) noise variance (m²)."""
        return float(self.likelihood.noise.detach().reshape(-1)[0])

    @property
    def calibration(self) -> MapCalibration:
        """The variance calibration of ``metadata["calibration"]`` (``maps.calibration``; identity when absent).

        Every predictor built from this map applies it to the latent variance it returns.
        """
        return MapCalibration.from_metadata(self.metadata)

    def __repr__(self) -> str:
        return (
            f"SVGPMap(S={self.num_inducing}, nu={self.nu}, ard={self.model.ard}, "
            f"input_mode={self.metadata.get('input_mode')!r}, extent={self.extent})"
        )

    # ------------------------------------------------------------------ prediction
    def predict(self, xy: ArrayLike, include_noise: bool = False,
                calibrated: bool = True) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Posterior mean z (m) and variance (m²) at ``xy`` ``(..., 2)`` (map frame, m).

        The exact reference path: GPyTorch's own predictive in eval mode, ``no_grad``, with
        ``fast_pred_var`` off, in chunks of queries. Non-finite query rows give NaN outputs.
        The model's train/eval mode is restored afterwards. The latent variance goes through
        :attr:`calibration` (``calibrated=False``: the raw latent variance, for fitting one), then
        ``include_noise`` adds the likelihood noise.
        """
        q, shape, ok = as_queries(xy)
        mean = np.full(q.shape[0], np.nan)
        var = np.full(q.shape[0], np.nan)
        idx = np.flatnonzero(ok)
        if idx.size:
            dtype = self.model.variational_strategy.inducing_points.dtype
            was_training = (self.model.training, self.likelihood.training)
            self.model.eval()
            self.likelihood.eval()
            try:
                with torch.no_grad(), gpytorch.settings.fast_pred_var(False):
                    for s in range(0, idx.size, REFERENCE_CHUNK):
                        sel = idx[s : s + REFERENCE_CHUNK]
                        x = torch.as_tensor(q[sel], dtype=dtype)
                        f = self.model(x)
                        mean[sel] = f.mean.double().cpu().numpy()
                        var[sel] = f.variance.double().cpu().numpy()
            finally:
                self.model.train(was_training[0])
                self.likelihood.train(was_training[1])
        if calibrated:
            var = self.calibration.variance(var)
        if include_noise:
            var = var + self.noise  # GPyTorch's likelihood(f) adds exactly this (a homoscedastic noise)
        return mean.reshape(shape), var.reshape(shape)

    def compiled(self, dtype: type | np.dtype = np.float64, **kwargs: Any) -> CompiledPredictor:
        """The fast exact predictor (``maps.compiled.CompiledPredictor``); ``dtype`` of the query maths."""
        return CompiledPredictor(self, dtype=dtype, **kwargs)

    def raster(self, resolution_m: float = 1.0, margin_m: float = 0.0, **kwargs: Any) -> RasterPredictor:
        """A precomputed grid predictor (``maps.raster.RasterPredictor``) over extent + margin (m)."""
        return RasterPredictor(self, resolution_m=resolution_m, margin_m=margin_m, **kwargs)

    # ------------------------------------------------------------------ file format
    def to_payload(self) -> dict[str, Any]:
        """The dict written by ``save`` (tensors, strings and ints only)."""
        md = dict(self.metadata)
        md["schema_version"] = MAP_SCHEMA_VERSION
        md["package_versions"] = _package_versions()
        md.setdefault("extent", list(self.extent))
        return {
            "format": MAP_FORMAT,
            "schema_version": MAP_SCHEMA_VERSION,
            "metadata_json": json.dumps(md, allow_nan=True),
            "model_state": {k: v.detach().cpu().clone() for k, v in self.model.state_dict().items()},
            "likelihood_state": {k: v.detach().cpu().clone() for k, v in self.likelihood.state_dict().items()},
        }

    def save(self, path: str | os.PathLike[str], *, force: bool = True,
             inputs: Iterable[str | os.PathLike[str] | None] = ()) -> None:
        """Write the map to ONE file (model + likelihood state and metadata), atomically.

        The output rule of ``auvgp_env.fileio.atomic_write``: never one of ``inputs``, never a
        special file, an existing file only with ``force`` (the CLI passes ``--force``), and
        the folder must exist; a failed or interrupted save leaves no temporary file.
        """
        payload = self.to_payload()
        atomic_write(path, lambda f: torch.save(payload, f), force=force, inputs=inputs, what="map file")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SVGPMap:
        """Read a map written by ``save``; a clear ``ValueError`` for any bad file."""
        path = os.fspath(path)
        if not os.path.exists(path):
            raise FileNotFoundError(f"map file not found: {path}")
        with open(path, "rb") as fh:
            raw = fh.read()
        return cls.from_payload(_load_map_payload(raw, path), source=path)

    @classmethod
    def from_payload(cls, payload: Any, source: str = "<payload>") -> SVGPMap:
        """Validate a payload dict (as written by ``save``) and rebuild the map."""
        if not isinstance(payload, Mapping):
            raise ValueError(f"{source}: not an auvgp map file (top level is {type(payload).__name__}, not a dict)")
        for key in ("format", "schema_version", "metadata_json", "model_state", "likelihood_state"):
            if key not in payload:
                raise ValueError(f"{source}: map file is missing the key {key!r}")
        if payload["format"] != MAP_FORMAT:
            raise ValueError(f"{source}: format is {payload['format']!r}, expected {MAP_FORMAT!r}")
        if payload["schema_version"] != MAP_SCHEMA_VERSION:
            raise ValueError(
                f"{source}: map schema version {payload['schema_version']!r} is not supported by this "
                f"version of auvgp-env (expects {MAP_SCHEMA_VERSION}); re-create or re-export the map"
            )
        try:
            md = json.loads(payload["metadata_json"])
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: metadata is not valid JSON: {exc}") from None
        if not isinstance(md, dict):
            raise ValueError(f"{source}: metadata must be a JSON object")
        for key in ("nu", "ard", "num_inducing"):
            if key not in md:
                raise ValueError(f"{source}: map metadata is missing the key {key!r}")
        mstate, lstate = payload["model_state"], payload["likelihood_state"]
        if not isinstance(mstate, Mapping) or not isinstance(lstate, Mapping):
            raise ValueError(f"{source}: model_state and likelihood_state must be dicts of tensors")
        S = int(md["num_inducing"])
        nu = float(md["nu"])
        if nu not in (0.5, 1.5, 2.5):
            raise ValueError(f"{source}: metadata nu={nu} is not a supported Matérn smoothness (0.5, 1.5, 2.5)")
        dtypes = {"float64": torch.float64, "float32": torch.float32}
        dtype = dtypes.get(str(md.get("model_dtype", "float64")))
        if dtype is None:
            raise ValueError(f"{source}: metadata model_dtype must be float64 or float32, got {md.get('model_dtype')!r}")
        model, likelihood = make_model(
            torch.zeros(S, 2, dtype=dtype),
            nu=nu,
            ard=bool(md["ard"]),
            natural=bool(md.get("natural", False)),
            dtype=dtype,
        )
        _load_checked(model, mstate, source, "model_state")
        _load_checked(likelihood, lstate, source, "likelihood_state")
        try:
            out = cls(model, likelihood, md)
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None
        check_map_parameters(out.model, out.likelihood, out.extent, source)
        return out

    # ------------------------------------------------------------------ checkpoint import
    @classmethod
    def from_checkpoint(
        cls,
        checkpoint: str | os.PathLike[str] | Mapping[str, torch.Tensor],
        nu: float = 2.5,
        metadata: Mapping[str, Any] | None = None,
    ) -> SVGPMap:
        """Import a GPyTorch SVGP state dict in the layout of the paper's public code.

        Expected keys: ``variational_strategy.inducing_points`` ``(S, 2)``,
        ``variational_strategy._variational_distribution.variational_mean`` ``(S,)``,
        ``...chol_variational_covar`` ``(S, S)``, ``mean.constant`` (or ``mean.raw_constant``),
        ``cov.raw_outputscale``, ``cov.base_kernel.raw_lengthscale`` ``(1, 2)`` (ARD; ``(1, 1)``
        = isotropic), ``likelihood.noise_covar.raw_noise`` (or a separate likelihood state under
        ``noise_covar.raw_noise``). The variational parameters are taken as *whitened* (the
        paper code's ``VariationalStrategy``); a checkpoint that carries
        ``variational_strategy.updated_strategy = False`` is converted by GPyTorch's own hook.
        Constraint buffers absent from old checkpoints get GPyTorch's defaults.
        """
        state, source = _read_checkpoint(checkpoint)
        model_in, lik_in = _split_checkpoint(state, source)
        # Non-finite learned values fail deep inside GPyTorch (NanError, NotPSDError); name them here.
        # Constraint buffers are not checked: their bounds may legitimately be inf.
        learned = {k: model_in[k] for k in ("variational_strategy.inducing_points", "mean.raw_constant",
                                            *CHECKPOINT_KEYS[1:3], *CHECKPOINT_KEYS[4:6])}
        learned["likelihood.noise_covar.raw_noise"] = lik_in["noise_covar.raw_noise"]
        check_finite_tensors(learned, source, "checkpoint entry")
        Z = model_in["variational_strategy.inducing_points"]
        if Z.ndim != 2 or Z.shape[1] != 2:
            raise ValueError(
                f"{source}: 'variational_strategy.inducing_points' must have shape (S, 2), got {tuple(Z.shape)}"
            )
        ls = model_in["cov.base_kernel.raw_lengthscale"]
        ard = ls.numel() == 2
        if ls.numel() not in (1, 2):
            raise ValueError(
                f"{source}: 'cov.base_kernel.raw_lengthscale' must have 1 (isotropic) or 2 (ARD) entries, "
                f"got shape {tuple(ls.shape)}"
            )
        natural = "variational_strategy._variational_distribution.natural_vec" in model_in
        model, likelihood = make_model(Z.detach().double().clone(), nu=nu, ard=ard, natural=natural)
        mstate = _fill_state(model.state_dict(), model_in, source, "")
        # The paper's checkpoints come from trained (hence initialised) models; without this flag
        # GPyTorch would silently re-initialise q(u) to the prior on the first call.
        if "variational_strategy.variational_params_initialized" not in model_in:
            mstate["variational_strategy.variational_params_initialized"] = torch.tensor(1)
        if "variational_strategy.updated_strategy" not in model_in:
            mstate["variational_strategy.updated_strategy"] = torch.tensor(True)
        lstate = _fill_state(likelihood.state_dict(), lik_in, source, "likelihood.")
        model.load_state_dict(mstate, strict=True)
        likelihood.load_state_dict(lstate, strict=True)
        if not bool(model.variational_strategy.updated_strategy.item()):
            # Let GPyTorch whiten old un-whitened parameters once, now, so every predictor
            # built from this map (including the compiled one) sees whitened values.
            model.eval()
            with torch.no_grad():
                model(Z[:1].double())
        model.eval()
        likelihood.eval()
        md = {"source": "checkpoint", "checkpoint": source if source != "<state dict>" else None}
        md.update(dict(metadata or {}))
        out = cls(model, likelihood, md)
        # Checked before anyone can save it: import-map used to write maps localize then refused.
        check_map_parameters(out.model, out.likelihood, out.extent, source)
        return out


def _load_map_payload(raw: bytes, path: str) -> Any:
    """``torch.load(weights_only=True)`` of a map file's bytes; one clear ``ValueError`` for a bad file.

    torch's own messages are not passed on: for a text file they advise ``weights_only=False``,
    which would run code from the file.
    """
    fix = "make a map with `auvgp train-map` or `auvgp import-map`"
    if not zipfile.is_zipfile(io.BytesIO(raw)):
        raise ValueError(f"{path} is not a readable auvgp map file (corrupted, truncated, a text file or another "
                         f"format: not a PyTorch zip archive); {fix}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch warns about pickle protocols of foreign files
            return torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise ValueError(f"{path} is not a readable auvgp map file: it holds Python objects other than tensors, "
                         f"which are never unpickled; {fix}") from None
    except Exception as exc:  # torch raises many types for truncated/corrupt archives
        raise ValueError(f"{path} is not a readable auvgp map file (corrupted, truncated archive: "
                         f"{type(exc).__name__}); {fix}") from None


def _read_checkpoint(
    checkpoint: str | os.PathLike[str] | Mapping[str, torch.Tensor],
) -> tuple[dict[str, torch.Tensor], str]:
    """The checkpoint's state dict (unwrapped, string keys, tensors only) and its name for messages."""
    source = "<state dict>"
    if isinstance(checkpoint, (str, os.PathLike)):
        source = os.fspath(checkpoint)
        if not os.path.exists(source):
            raise FileNotFoundError(f"checkpoint not found: {source}")
        try:
            state = torch.load(source, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises many types for truncated/corrupt/non-torch files
            raise ValueError(
                f"{source} is not a readable PyTorch checkpoint (corrupted, truncated, or holds "
                f"non-tensor objects): {type(exc).__name__}"
            ) from None
    else:
        state = checkpoint
    if not isinstance(state, Mapping):
        raise ValueError(f"{source}: checkpoint must be a state dict (dict of tensors), got {type(state).__name__}")
    # Some training scripts wrap the state dict; accept the common wrappers.
    for wrapper in ("state_dict", "model_state_dict", "model"):
        if wrapper in state and isinstance(state[wrapper], Mapping) and "variational_strategy.inducing_points" not in state:
            state = state[wrapper]
    out = {str(k): v for k, v in state.items()}
    for k, v in out.items():
        if not isinstance(v, torch.Tensor):
            raise ValueError(f"{source}: checkpoint entry {k!r} is a {type(v).__name__}, not a tensor")
    return out, source


def _split_checkpoint(
    state: Mapping[str, torch.Tensor], source: str
) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """Model and likelihood entries under this package's key names; missing required keys raise."""
    model_in: dict[str, torch.Tensor] = {}
    lik_in: dict[str, torch.Tensor] = {}
    for k, v in state.items():
        if k.startswith("likelihood."):
            lik_in[k[len("likelihood.") :]] = v
        elif k == "mean.constant":
            model_in["mean.raw_constant"] = v
        else:
            model_in[k] = v
    if "noise_covar.raw_noise" in model_in:  # likelihood stored unprefixed in the same dict
        lik_in.setdefault("noise_covar.raw_noise", model_in.pop("noise_covar.raw_noise"))
    required_model = [k if k != "mean.constant" else "mean.raw_constant" for k in CHECKPOINT_KEYS[:-1]]
    for k in required_model:
        if k not in model_in:
            shown = "mean.constant (or mean.raw_constant)" if k == "mean.raw_constant" else k
            raise ValueError(f"{source}: checkpoint is missing the key {shown!r}")
    if "noise_covar.raw_noise" not in lik_in:
        raise ValueError(f"{source}: checkpoint is missing the key 'likelihood.noise_covar.raw_noise'")
    return model_in, lik_in


def _fill_state(
    target_state: Mapping[str, torch.Tensor], incoming: Mapping[str, torch.Tensor], source: str, prefix: str
) -> dict[str, torch.Tensor]:
    """``target_state`` with the ``incoming`` entries reshaped and cast into it; unknown keys and
    wrong sizes raise (named with ``prefix``). The model part (empty prefix) also rejects a
    same-rank shape mismatch; the likelihood part only a size mismatch."""
    out = {k: v.clone() for k, v in target_state.items()}
    for k, v in incoming.items():
        if k not in out:
            if prefix:
                raise ValueError(f"{source}: unexpected checkpoint key '{prefix}{k}'")
            raise ValueError(f"{source}: unexpected checkpoint key {k!r} (not part of an SVGP map model)")
        target = out[k]
        bad_shape = not prefix and v.ndim == target.ndim and tuple(v.shape) != tuple(target.shape)
        if v.numel() != target.numel() or bad_shape:
            shown = f"'{prefix}{k}'" if prefix else repr(k)
            raise ValueError(
                f"{source}: checkpoint key {shown} has shape {tuple(v.shape)}, expected {tuple(target.shape)}"
            )
        out[k] = v.detach().reshape(target.shape).to(target.dtype)
    return out


def _load_checked(module: torch.nn.Module, state: Mapping[str, Any], source: str, part: str) -> None:
    """``load_state_dict`` with key/shape checks that name the offending key."""
    expected = module.state_dict()
    for k in expected:
        if k not in state:
            raise ValueError(f"{source}: {part} is missing the key {k!r}")
    for k, v in state.items():
        if k not in expected:
            raise ValueError(f"{source}: {part} has an unexpected key {k!r}")
        if not isinstance(v, torch.Tensor):
            raise ValueError(f"{source}: {part}[{k!r}] is a {type(v).__name__}, not a tensor")
        if tuple(v.shape) != tuple(expected[k].shape):
            raise ValueError(
                f"{source}: {part}[{k!r}] has shape {tuple(v.shape)}, expected {tuple(expected[k].shape)} "
                "(metadata num_inducing/ard do not match the stored tensors)"
            )
        # Constraint bounds may legitimately be inf; no stored value may be NaN.
        if v.is_floating_point() and bool(torch.any(torch.isnan(v))):
            raise ValueError(f"{source}: {part}[{k!r}] contains NaN")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        module.load_state_dict({k: state[k].to(expected[k].dtype) for k in expected}, strict=True)
