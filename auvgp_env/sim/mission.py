"""``Mission``: the record of a simulated survey or transect, with point clouds, the train/validation split
and a one-file save/load (``.npz``; schema in ``docs/data-formats.md``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.limits import FLOAT64_BYTES, real_array
from auvgp_env.sim.crs import EQUIRECT, LOCAL_TM, PROJECTED
from auvgp_env.sim.dead_reckoning import DRNoise
from auvgp_env.sim.npz_archive import jsonable, read_archive, write_archive
from auvgp_env.sim.sonar import SonarConfig, mbes_model

__all__ = ["MISSION_SCHEMA_VERSION", "Mission", "SECTION_OUTER", "SECTION_CENTRE", "SECTIONS", "mission_nbytes",
           "terrain_crs", "metadata_crs"]

MISSION_SCHEMA_VERSION = 1
SECTION_OUTER = 0  # training section (outer loops)
SECTION_CENTRE = 1  # validation section (unseen centre)
SECTIONS = (SECTION_OUTER, SECTION_CENTRE)

# Arrays that must be finite: a NaN/inf pose or odometry row poisons every later DR pose, point
# cloud and score. Beams and ranges may be NaN (no return) or inf (injected faults): they are
# masked by ``valid`` and checked where they are used.
_FINITE = ("t", "poses_gt", "poses_dr", "odometry", "odometry_true", "depth_attitude")

# Key of the JSON header inside the npz; its presence marks a mission file.
_HEADER_KEY = "mission_json"

# name -> (trailing shape given T and B, dtype) of every array field.
_ARRAYS: dict[str, tuple[str, Any]] = {
    "t": ("T", np.float64),
    "poses_gt": ("T6", np.float64),
    "poses_dr": ("T6", np.float64),
    "odometry": ("T6", np.float64),
    "odometry_true": ("T6", np.float64),
    "depth_attitude": ("T3", np.float64),
    "beams": ("TB3", np.float64),
    "ranges": ("TB", np.float64),
    "valid": ("TB", np.bool_),
    "section": ("T", np.int8),
}


def _shape(code: str, T: int, B: int) -> tuple[int, ...]:
    return {"T": (T,), "T6": (T, 6), "T3": (T, 3), "TB3": (T, B, 3), "TB": (T, B)}[code]


def mission_nbytes(n_pings: float, n_beams: float) -> float:
    """Estimated peak memory (bytes) of simulating and holding a mission of ``n_pings`` x ``n_beams``.

    Per beam: ``beams`` (3 float64), ``ranges``, ``valid`` plus the ray-casting and noise
    temporaries of the same size (x 2); per ping: seven ``(T, <=6)`` float64 arrays, doubled for
    the trajectory sampling temporaries. A float, so absurd requests do not overflow.
    """
    per_beam = 2 * (4 * FLOAT64_BYTES + 1)
    per_ping = 2 * 7 * 6 * FLOAT64_BYTES
    return float(n_pings) * (float(n_beams) * per_beam + per_ping)


# Keys a terrain's ``metadata["projection"]`` adds to the CRS dict (``terrain_io._projection_md``).
_TERRAIN_ONLY_KEYS = ("method", "lon0", "lat0")


def terrain_crs(terrain_metadata: Any) -> dict[str, Any] | None:
    """The CRS dict (:mod:`auvgp_env.sim.crs`) of the frame a terrain's grid is in, or None (plain metres).

    Read from ``terrain_metadata["projection"]``: a lon/lat grid projected by ``terrain_io`` (local
    transverse Mercator, or the equirectangular fallback) or a projected GeoTIFF/NetCDF kept in its
    CRS's metres. Procedural terrains have none, nor do real grids rescaled with ``metres_per_cell``
    (an AUV-scale seabed made from a coarse grid is not where the file's CRS says). Terrains from before the CRS support
    (``{"method": "local_equirectangular_wgs84", "lon0", "lat0"}``) give the fallback's dict.
    """
    proj = terrain_metadata.get("projection") if isinstance(terrain_metadata, dict) else None
    if not isinstance(proj, dict):
        return None
    if "original_cell_m" in terrain_metadata:  # metres_per_cell rescaled the grid: its metres are no CRS's any more
        return None
    if proj.get("type") in (LOCAL_TM, PROJECTED, EQUIRECT) and "origin_lon_deg" in proj:
        return {k: v for k, v in proj.items() if k not in _TERRAIN_ONLY_KEYS}
    if proj.get("method") == EQUIRECT and "lon0" in proj and "lat0" in proj:
        return {"type": EQUIRECT, "wkt": None, "proj": None, "origin": [0.0, 0.0],
                "origin_lon_deg": float(proj["lon0"]), "origin_lat_deg": float(proj["lat0"])}
    return None


def metadata_crs(metadata: Any) -> dict[str, Any] | None:
    """The CRS dict of a mission's metadata (``metadata["projection"]``, written by ``simulate``), or None.

    Missions simulated before it was written carry only their terrain's metadata
    (``metadata["terrain"]["params"]``): the CRS is read from there (:func:`terrain_crs`).
    """
    if not isinstance(metadata, dict):
        return None
    own = metadata.get("projection")
    if isinstance(own, dict):
        return terrain_crs({"projection": own})
    terrain = metadata.get("terrain")
    return terrain_crs(terrain.get("params")) if isinstance(terrain, dict) else None


def _checked_array(name: str, value: Any, want: tuple[int, ...], dtype: Any) -> NDArray[Any]:
    """One mission field as ``dtype`` with shape ``want``: real, finite where required, sections known."""
    if dtype is np.bool_:
        a = np.asarray(value)
        if np.iscomplexobj(a) or a.dtype.kind not in "biu" or a.shape != want:
            raise ValueError(f"mission field {name!r} must be a bool array of shape {want}, got {a.dtype} {a.shape}")
        return a.astype(np.bool_, copy=False)
    a = real_array(value, f"mission field {name!r}", want, finite=name in _FINITE,
                   hint="re-simulate the mission with `auvgp simulate`")
    if name == "section":
        bad = ~np.isin(a, SECTIONS)
        if bad.any():
            k = int(np.argmax(bad))
            raise ValueError(f"mission field 'section' must be {SECTION_OUTER} (outer/training) or {SECTION_CENTRE} "
                             f"(centre/validation), but ping {k} has {a[k]:g}")
    return a.astype(dtype, copy=False)


@dataclass
class Mission:
    """A simulated mission (all arrays indexed by ping ``k`` = time step).

    Attributes:
        t: ``(T,)`` ping times (s), from 0.
        poses_gt: ``(T, 6)`` ground-truth poses (map frame).
        poses_dr: ``(T, 6)`` dead-reckoned poses: ``integrate_odometry(poses_dr[0], odometry, t)``.
        odometry: ``(T, 6)`` measured (noisy) odometry ``[u, v, w, p, q, r]`` (m/s, rad/s, body frame).
        odometry_true: ``(T, 6)`` noise-free odometry (integrates to ``poses_gt``).
        depth_attitude: ``(T, 3)`` measured ``[z, roll, pitch]`` (m, rad) from pressure sensor and IMU.
        beams: ``(T, B, 3)`` beam end points in the sensor frame (m), NaN where no return.
        ranges: ``(T, B)`` measured ranges (m), NaN where no return.
        valid: ``(T, B)`` bool, True where the beam returned.
        section: ``(T,)`` int8, 0 = outer loops (training), 1 = centre (validation).
        sonar: the :class:`SonarConfig` that produced the pings.
        metadata: JSON-able dict (kind, terrain, seeds, noise levels, schema_version, created_by, and
            ``projection``: the CRS dict of the terrain's frame when it has one, :attr:`crs`).
    """

    t: NDArray[np.float64]
    poses_gt: NDArray[np.float64]
    poses_dr: NDArray[np.float64]
    odometry: NDArray[np.float64]
    odometry_true: NDArray[np.float64]
    depth_attitude: NDArray[np.float64]
    beams: NDArray[np.float64]
    ranges: NDArray[np.float64]
    valid: NDArray[np.bool_]
    section: NDArray[np.int8]
    sonar: SonarConfig = field(default_factory=SonarConfig)
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        T = int(np.asarray(self.t).shape[0]) if np.ndim(self.t) == 1 else -1
        if T < 1:
            raise ValueError(f"mission t must be a non-empty (T,) array of times (s), got shape {np.shape(self.t)}")
        B = self.sonar.n_beams
        for name, (code, dtype) in _ARRAYS.items():
            a = np.asarray(getattr(self, name))
            want = _shape(code, T, B)
            if a.shape != want:
                raise ValueError(f"mission field {name!r} must have shape {want} (T={T}, B={B}), got {a.shape}")
            setattr(self, name, _checked_array(name, a, want, dtype))
        try:
            self.metadata = jsonable(dict(self.metadata))
            json.dumps(self.metadata)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"mission metadata must be JSON-serialisable: {exc}") from None

    # ------------------------------------------------------------------ sizes
    @property
    def n_pings(self) -> int:
        """Number of pings ``T``."""
        return int(self.t.shape[0])

    @property
    def n_beams(self) -> int:
        """Beams per ping ``B``."""
        return int(self.beams.shape[1])

    @property
    def n_valid(self) -> int:
        """Number of returned beams."""
        return int(np.count_nonzero(self.valid))

    @property
    def duration(self) -> float:
        """Mission duration (s)."""
        return float(self.t[-1] - self.t[0])

    @property
    def dr_noise(self) -> DRNoise | None:
        """The DR noise levels recorded in the metadata, if any."""
        d = self.metadata.get("dr_noise")
        return DRNoise.from_dict(d) if d is not None else None

    @property
    def crs(self) -> dict[str, Any] | None:
        """The CRS dict (:mod:`auvgp_env.sim.crs`) of the map frame the mission was flown in, or None.

        That of the terrain it was simulated over (``metadata["projection"]``); None for a
        procedural terrain (plain metres). Maps trained on the mission inherit it.
        """
        return metadata_crs(self.metadata)

    def dr_drift(self) -> NDArray[np.float64]:
        """Horizontal distance (m) between DR and ground-truth position at every ping ``(T,)``."""
        return np.linalg.norm(self.poses_dr[:, :2] - self.poses_gt[:, :2], axis=1)

    # ------------------------------------------------------------------ point clouds
    def _poses(self, source: str) -> NDArray[np.float64]:
        if source == "gt":
            return self.poses_gt
        if source == "dr":
            return self.poses_dr
        raise ValueError(f"source must be 'gt' (ground truth) or 'dr' (dead reckoning), got {source!r}")

    def beams_map(self, source: Literal["gt", "dr"] = "gt") -> NDArray[np.float64]:
        """All beam end points ``(T, B, 3)`` in the map frame (m) from the ``source`` poses; NaN where invalid."""
        return mbes_model(self._poses(source), self.beams, self.sonar)

    def split(self) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Per-ping masks ``(train, validation)``, each ``(T,)``: outer loops and centre section."""
        return self.section == SECTION_OUTER, self.section == SECTION_CENTRE

    def point_cloud(
        self,
        source: Literal["gt", "dr"] = "gt",
        subset: Literal["train", "validation"] | None = None,
        return_index: bool = False,
    ):
        """Valid beam end points ``(N, 3)`` in the map frame (m).

        Args:
            source: ``"gt"`` georeferences with the ground truth, ``"dr"`` with dead reckoning.
            subset: ``None`` (all pings), ``"train"`` (outer loops) or ``"validation"`` (centre).
            return_index: also return the ping index ``(N,)`` and beam index ``(N,)`` (int64) of each point.
        """
        poses = self._poses(source)
        train, val = self.split()
        if subset is None:
            pings = np.ones(self.n_pings, dtype=bool)
        elif subset == "train":
            pings = train
        elif subset == "validation":
            pings = val
        else:
            raise ValueError(f"subset must be None, 'train' or 'validation', got {subset!r}")
        mask = self.valid & pings[:, None]
        ping_idx, beam_idx = np.nonzero(mask)
        # Georeference per ping (one rotation per pose), then pick the valid beams: far less memory
        # than one rotation matrix per beam.
        sel = np.nonzero(pings)[0]
        pts = mbes_model(poses[sel], self.beams[sel], self.sonar)[self.valid[sel]]
        if return_index:
            return pts, ping_idx.astype(np.int64), beam_idx.astype(np.int64)
        return pts

    def coverage_area(self, cell: float = 2.0, source: Literal["gt", "dr"] = "gt") -> float:
        """Seabed area (m²) hit by at least one valid beam, counted on a ``cell`` (m) grid."""
        if not cell > 0:
            raise ValueError(f"cell must be positive (m), got {cell}")
        pts = self.point_cloud(source)
        if pts.shape[0] == 0:
            return 0.0
        ij = np.floor((pts[:, :2] - pts[:, :2].min(axis=0)) / cell).astype(np.int64)
        key = ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1]
        return float(np.unique(key).size * cell * cell)

    def subset(self, mask: ArrayLike) -> Mission:
        """A new mission with the pings where ``mask`` (T,) bool is True (or the given ping indices).

        Every array is sliced as it is: poses are not re-integrated and odometry rows keep their
        meaning (motion from the previous *original* ping), so a subset with gaps is meant for point
        clouds and evaluation, not for dead reckoning.
        """
        m = np.asarray(mask)
        if m.dtype == bool:
            if m.shape != (self.n_pings,):
                raise ValueError(f"subset mask must have shape ({self.n_pings},), got {m.shape}")
            idx = np.nonzero(m)[0]
        else:
            idx = m.astype(np.int64).reshape(-1)
            if idx.size and (idx.min() < -self.n_pings or idx.max() >= self.n_pings):
                raise ValueError(f"subset indices out of range for {self.n_pings} pings")
        if idx.size == 0:
            raise ValueError("subset selects no pings")
        kw = {name: getattr(self, name)[idx].copy() for name in _ARRAYS}
        md = dict(self.metadata)
        md["subset_of_n_pings"] = self.n_pings
        return Mission(**kw, sonar=self.sonar, metadata=md)

    # ------------------------------------------------------------------ file
    def save(self, path: str | os.PathLike, *, force: bool = True,
             inputs: Iterable[str | os.PathLike | None] = ()) -> None:
        """Write the mission to ONE ``.npz`` file at exactly ``path`` (uncompressed; see docs/data-formats.md), atomically.

        The output rule of ``auvgp_env.fileio``: never one of ``inputs``; an existing file only with ``force``.
        """
        header = {
            "schema_version": MISSION_SCHEMA_VERSION,
            "sonar": self.sonar.to_dict(),
            "metadata": self.metadata,
            "n_pings": self.n_pings,
            "n_beams": self.n_beams,
        }
        write_archive(path, header, {name: getattr(self, name) for name in _ARRAYS}, _HEADER_KEY,
                      force=force, inputs=inputs, what="mission")

    @classmethod
    def load(cls, path: str | os.PathLike) -> Mission:
        """Read a mission written by :meth:`save`.

        Raises:
            FileNotFoundError: no such file.
            ValueError: not a mission file, another schema version, or a truncated/corrupted file.
        """
        header, arrays = read_archive(
            path, what="mission", header_key=_HEADER_KEY, schema_version=MISSION_SCHEMA_VERSION,
            required=lambda _h: list(_ARRAYS),
            make_hint="write missions with Mission.save or `auvgp simulate`",
            regen_hint="re-simulate it with this version (`auvgp simulate`)",
        )
        path = os.fspath(path)
        try:
            sonar = SonarConfig.from_dict(header["sonar"])
            return cls(**arrays, sonar=sonar, metadata=header.get("metadata", {}))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"mission file {path!r} has inconsistent contents: {exc}") from None

    def __repr__(self) -> str:
        return (
            f"Mission(kind={self.metadata.get('kind', '?')!r}, pings={self.n_pings}, beams={self.n_beams}, "
            f"valid={self.n_valid}, duration={self.duration:.0f} s)"
        )

    def equals(self, other: Mission) -> bool:
        """True when every array is bitwise identical (NaN == NaN) and the configs and metadata match."""
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray):
                if a.dtype != b.dtype or a.shape != b.shape or a.tobytes() != b.tobytes():
                    return False
            elif a != b:
                return False
        return True
