"""Multibeam echosounder (MBES): configuration, ping simulation by ray casting, and the measurement model.

Beam ``k`` has across-track angle ``theta_k`` (rad, positive to port) evenly spread over the swath
and unit direction ``[0, sin theta, -cos theta]`` in the sensor frame. The sensor frame is fixed
to the body by ``mount_xyz`` (m) and ``mount_rpy`` (rad). A ping's beam end points are stored in
the sensor frame; :func:`mbes_model` georeferences them into the map frame for any pose.
"""

from __future__ import annotations

import functools
import json
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from tqdm import tqdm

from auvgp_env.limits import check_count
from auvgp_env.sim.geometry import georeference, rotation_matrix
from auvgp_env.sim.terrain import Terrain

__all__ = ["SonarConfig", "Pings", "simulate_pings", "mbes_model"]

# Rays per raycast call: bounds the temporary memory of the ray marcher (~ tens of MB).
RAYS_PER_CHUNK = 1 << 17


def _check_real(name: str, value: Any) -> None:
    """A real number, else a one-line ValueError (a string or complex would fail inside numpy)."""
    if isinstance(value, (bool, str, bytes, complex)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"sonar {name} must be a real number, got {value!r}")


@dataclass(frozen=True)
class SonarConfig:
    """MBES settings (JSON-able through :meth:`to_json`).

    Attributes:
        n_beams: beams per ping.
        swath_deg: full across-track opening angle (deg), in ``(0, 180)``.
        mount_xyz: sensor origin in the body frame (m).
        mount_rpy: sensor orientation relative to the body (rad).
        range_noise_std: std of the Gaussian range noise along each beam (m).
        max_range: longest range that returns (m).
        ping_rate_hz: pings per second; the simulation time step is ``1 / ping_rate_hz``.
    """

    n_beams: int = 256
    swath_deg: float = 120.0
    mount_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    range_noise_std: float = 0.05
    max_range: float = 200.0
    ping_rate_hz: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_beams", check_count(self.n_beams, "sonar n_beams (--beams)"))
        for name in ("swath_deg", "range_noise_std", "max_range", "ping_rate_hz"):
            _check_real(name, getattr(self, name))
        if not (np.isfinite(self.swath_deg) and 0.0 < self.swath_deg < 180.0):
            raise ValueError(f"sonar swath_deg must be in (0, 180) degrees, got {self.swath_deg}")
        for name in ("mount_xyz", "mount_rpy"):
            v = np.asarray(getattr(self, name), dtype=np.float64).reshape(-1)
            if v.size != 3 or not np.all(np.isfinite(v)):
                raise ValueError(f"sonar {name} must be 3 finite numbers, got {getattr(self, name)}")
            object.__setattr__(self, name, tuple(float(a) for a in v))
        if not (np.isfinite(self.range_noise_std) and self.range_noise_std >= 0):
            raise ValueError(f"sonar range_noise_std must be >= 0 (m), got {self.range_noise_std}")
        if not (np.isfinite(self.max_range) and self.max_range > 0):
            raise ValueError(f"sonar max_range must be positive (m), got {self.max_range}")
        if not (np.isfinite(self.ping_rate_hz) and self.ping_rate_hz > 0):
            raise ValueError(f"sonar ping_rate_hz must be positive (Hz), got {self.ping_rate_hz}")
        for name in ("swath_deg", "range_noise_std", "max_range", "ping_rate_hz"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @property
    def ping_period(self) -> float:
        """Time between pings (s)."""
        return 1.0 / self.ping_rate_hz

    def beam_angles(self) -> NDArray[np.float64]:
        """Across-track beam angles ``(B,)`` (rad, positive to port), evenly spaced over the swath."""
        half = np.deg2rad(self.swath_deg) / 2.0
        if self.n_beams == 1:
            return np.zeros(1)
        return np.linspace(-half, half, self.n_beams)

    def beam_directions(self) -> NDArray[np.float64]:
        """Unit beam directions ``(B, 3)`` ``[0, sin theta, -cos theta]`` in the sensor frame."""
        th = self.beam_angles()
        return np.stack([np.zeros_like(th), np.sin(th), -np.cos(th)], axis=-1)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (tuples as lists)."""
        d = asdict(self)
        d["mount_xyz"] = list(self.mount_xyz)
        d["mount_rpy"] = list(self.mount_rpy)
        return d

    def to_json(self) -> str:
        """JSON string of :meth:`to_dict`."""
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SonarConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        known = set(cls.__dataclass_fields__)
        extra = set(d) - known
        if extra:
            raise ValueError(f"unknown SonarConfig fields {sorted(extra)}; known: {sorted(known)}")
        kw = dict(d)
        for name in ("mount_xyz", "mount_rpy"):
            if name in kw:
                kw[name] = tuple(kw[name])
        return cls(**kw)

    @classmethod
    def from_json(cls, s: str) -> SonarConfig:
        """Inverse of :meth:`to_json`."""
        return cls.from_dict(json.loads(s))


@dataclass(frozen=True)
class Pings:
    """Simulated pings: ``beams`` (T, B, 3) end points in the sensor frame (m), ``ranges`` (T, B) (m),
    ``valid`` (T, B) bool. No-return beams are NaN in ``beams`` and ``ranges`` and False in ``valid``."""

    beams: NDArray[np.float64]
    ranges: NDArray[np.float64]
    valid: NDArray[np.bool_]


@functools.lru_cache(maxsize=16)
def _cached_beam_geometry(config: SonarConfig) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    d_sensor = config.beam_directions()
    d_body = d_sensor @ rotation_matrix(*config.mount_rpy).T
    mount = np.asarray(config.mount_xyz, dtype=np.float64)
    for a in (d_sensor, d_body, mount):
        a.setflags(write=False)  # shared between calls: nobody may modify them
    return d_sensor, d_body, mount


def _beam_geometry(config: SonarConfig) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Beam directions in the sensor and body frames ``(B, 3)`` and the mount offset (m), per config.

    Cached per (frozen, hashable) config: an environment step casts one ping, and rebuilding
    these took about 25 µs of a 1.4 ms ActiveLocalization step. A config built with list
    fields is not hashable and is simply recomputed.
    """
    try:
        return _cached_beam_geometry(config)
    except TypeError:
        return _cached_beam_geometry.__wrapped__(config)


def simulate_pings(
    terrain: Terrain,
    poses: ArrayLike,
    config: SonarConfig,
    rng: np.random.Generator,
    progress: bool = False,
) -> Pings:
    """Ray-cast every beam of every ping against ``terrain`` from ground-truth ``poses`` (T, 6) (map frame).

    The true range of each beam is perturbed by iid Gaussian noise of std ``config.range_noise_std``
    (m) along the beam (clipped at 0); a beam returns when its ray hits the seabed within
    ``config.max_range`` and the noisy range stays within it. Pings are cast in chunks of about
    ``2**17`` rays, so memory stays bounded for any mission length.
    """
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 6:
        raise ValueError(f"poses must have shape (T, 6), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError("poses must be finite (no NaN/inf)")
    T, B = P.shape[0], config.n_beams
    d_sensor, d_body, mount = _beam_geometry(config)
    ranges = np.full((T, B), np.nan)
    chunk = max(1, RAYS_PER_CHUNK // B)
    starts = range(0, T, chunk)
    if progress:
        starts = tqdm(starts, desc="sonar", unit="chunk", total=(T + chunk - 1) // chunk)
    for s in starts:  # chunks of pings (bounded memory); each chunk is one batched raycast
        e = min(T, s + chunk)
        R = rotation_matrix(P[s:e, 3], P[s:e, 4], P[s:e, 5])
        origin = P[s:e, :3] + R @ mount
        dirs = np.einsum("tij,bj->tbi", R, d_body)
        o = np.broadcast_to(origin[:, None, :], dirs.shape).reshape(-1, 3)
        _, r = terrain.raycast(o, dirs.reshape(-1, 3), config.max_range)
        ranges[s:e] = r.reshape(e - s, B)
    hit = np.isfinite(ranges)
    # Noise is drawn for every beam (hit or not) so the stream does not depend on the terrain.
    noise = rng.standard_normal((T, B)) * config.range_noise_std
    noisy = np.where(hit, np.maximum(np.where(hit, ranges, 0.0) + noise, 0.0), np.nan)
    valid = hit & (np.where(hit, noisy, np.inf) <= config.max_range)
    noisy = np.where(valid, noisy, np.nan)
    beams = noisy[..., None] * d_sensor[None, :, :]
    return Pings(beams=beams, ranges=noisy, valid=valid)


def mbes_model(poses: ArrayLike, beams_sensor: ArrayLike, config: SonarConfig) -> NDArray[np.float64]:
    """Georeference beam end points ``(..., B, 3)`` (sensor frame) from poses ``(..., 6)`` into the map frame.

    The measurement model ``h(r, e)`` of the paper: ``p_map = R(pose) (R_mount e + mount_xyz) + pose[:3]``,
    with the mounting of ``config``. NaN beams stay NaN.
    """
    return georeference(poses, beams_sensor, config.mount_xyz, config.mount_rpy)
