"""The uncertain-input (UI) dataset: one Gaussian per beam in the map frame, and its ``.ui.npz`` file.

Produced by :func:`auvgp_env.uncertainty.sigma_points.propagate_beams` (and
:func:`auvgp_env.uncertainty.propagate.propagate_mission` for a whole mission); read by the map
trainers through ``maps.points_io``. The file is one uncompressed ``.npz``
(:mod:`auvgp_env.sim.npz_archive`); its schema is in ``docs/uncertainty.md``.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from auvgp_env.limits import real_array
from auvgp_env.sim.npz_archive import jsonable, read_archive, write_archive

__all__ = ["UI_SCHEMA_VERSION", "UncertainInputs", "sigma_xy", "default_ui_path"]

UI_SCHEMA_VERSION = 1

_HEADER_KEY = "ui_json"
_ARRAY_KEYS = ("mean", "cov", "cov_xy", "dr_points", "ping_index", "beam_index")


@dataclass
class UncertainInputs:
    """The uncertain-input (UI) dataset: one Gaussian per beam in the map frame.

    Attributes:
        mean: ``(N, 3)`` sigma-point mean ``p_mean`` of each beam (m, map frame).
        cov: ``(N, 3, 3)`` covariance ``Sigma`` (m^2), symmetric PSD.
        dr_points: ``(N, 3)`` the beam georeferenced with the DR pose, ``T(r_t) e_i`` (m): the
            deterministic-input (DI) dataset on the same beams.
        gt_points: ``(N, 3)`` the beam georeferenced with the ground-truth pose (m), or ``None``.
        ping_index: ``(N,)`` int64 ping of each beam.
        beam_index: ``(N,)`` int64 beam number within its ping.
        stats: counts and summary figures (see :func:`auvgp_env.uncertainty.sigma_points.propagate_beams`).
        metadata: free JSON-able provenance (configuration, mission metadata).
    """

    mean: NDArray[np.float64]
    cov: NDArray[np.float64]
    dr_points: NDArray[np.float64]
    gt_points: NDArray[np.float64] | None
    ping_index: NDArray[np.int64]
    beam_index: NDArray[np.int64]
    stats: dict[str, Any] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # Every array real and finite: a NaN/inf mean or covariance would poison training, and
        # complex input used to be truncated with only a ComplexWarning.
        hint = "regenerate it with `auvgp propagate`"
        self.mean = real_array(self.mean, "UncertainInputs.mean", (None, 3), hint=hint)
        N = self.mean.shape[0]
        want = {"cov": (N, 3, 3), "dr_points": (N, 3), "ping_index": (N,), "beam_index": (N,)}
        if self.gt_points is not None:
            want["gt_points"] = (N, 3)
        for name, shape in want.items():
            a = np.asarray(getattr(self, name))
            if a.shape != shape:
                raise ValueError(f"UncertainInputs.{name} must have shape {shape} (N={N} beams), got {a.shape}")
            dtype = np.int64 if name.endswith("index") else np.float64
            setattr(self, name, real_array(a, f"UncertainInputs.{name}", shape, dtype=dtype, hint=hint))
        for name in ("ping_index", "beam_index"):
            idx = getattr(self, name)
            if idx.size and int(idx.min()) < 0:
                raise ValueError(f"UncertainInputs.{name} must be >= 0, got {int(idx.min())}; {hint}")

    def __len__(self) -> int:
        return int(self.mean.shape[0])

    @property
    def cov_xy(self) -> NDArray[np.float64]:
        """``(N, 2, 2)`` horizontal covariance ``Sigma^xy`` (m^2): the input noise of the UI SVGP."""
        return self.cov[:, :2, :2]

    @property
    def sigma_xy(self) -> NDArray[np.float64]:
        """``(N,)`` horizontal 1-sigma semi-major axis ``sqrt(lambda_max(Sigma^xy))`` (m)."""
        return sigma_xy(self.cov)

    def save(self, path: str | os.PathLike, *, force: bool = True,
             inputs: Iterable[str | os.PathLike | None] = ()) -> None:
        """Write ONE ``.npz`` at ``path`` atomically (schema in ``docs/uncertainty.md``; output rule of ``auvgp_env.fileio``)."""
        header = {
            "schema_version": UI_SCHEMA_VERSION,
            "n_beams": len(self),
            "has_gt_points": self.gt_points is not None,
            "stats": jsonable(self.stats),
            "metadata": jsonable(self.metadata),
        }
        arrays = {
            "mean": self.mean,
            "cov": self.cov,
            "cov_xy": np.ascontiguousarray(self.cov_xy),
            "dr_points": self.dr_points,
            "ping_index": self.ping_index,
            "beam_index": self.beam_index,
        }
        if self.gt_points is not None:
            arrays["gt_points"] = self.gt_points
        write_archive(path, header, arrays, _HEADER_KEY, force=force, inputs=inputs, what="UI dataset")

    @classmethod
    def load(cls, path: str | os.PathLike) -> UncertainInputs:
        """Read a file written by :meth:`save`.

        Raises:
            FileNotFoundError: no such file.
            ValueError: not a UI file, another schema version, truncated/corrupted, or arrays whose
                shapes do not match each other.
        """
        header, arrays = read_archive(
            path, what="UI dataset", header_key=_HEADER_KEY, schema_version=UI_SCHEMA_VERSION,
            required=lambda h: list(_ARRAY_KEYS) + (["gt_points"] if h.get("has_gt_points") else []),
            make_hint="create it with `auvgp propagate` or UncertainInputs.save",
            regen_hint="regenerate it with `auvgp propagate`",
        )
        path = os.fspath(path)
        n = header.get("n_beams")
        if arrays["mean"].shape != (n, 3):
            raise ValueError(f"{path!r}: mean has shape {arrays['mean'].shape}, header says {n} beams")
        if arrays["cov_xy"].shape != (n, 2, 2):
            raise ValueError(f"{path!r}: cov_xy has shape {arrays['cov_xy'].shape}, expected ({n}, 2, 2)")
        cov_xy = arrays.pop("cov_xy")
        out = cls(
            mean=arrays["mean"],
            cov=arrays["cov"],
            dr_points=arrays["dr_points"],
            gt_points=arrays.get("gt_points"),
            ping_index=arrays["ping_index"],
            beam_index=arrays["beam_index"],
            stats=header.get("stats", {}),
            metadata=header.get("metadata", {}),
        )
        if not np.array_equal(cov_xy, out.cov_xy):
            raise ValueError(f"{path!r}: cov_xy disagrees with the xy block of cov; the file is corrupted")
        return out


def sigma_xy(cov: NDArray[np.float64]) -> NDArray[np.float64]:
    """Semi-major axis (m) of the horizontal 1-sigma ellipse of covariances ``(..., 3, 3)`` (m^2), closed form."""
    a, b, c = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    lam = 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b * b)
    return np.sqrt(np.maximum(lam, 0.0))


def default_ui_path(mission_path: str | os.PathLike) -> str:
    """Where the UI dataset of a mission lives by default: beside it, ``<stem>.ui.npz``."""
    root, _ = os.path.splitext(os.fspath(mission_path))
    return root + ".ui.npz"
