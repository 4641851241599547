"""Seeded fault injection for missions and single pings: the faults a real survey log has.

API (every rate is a fraction in [0, 1], default 0, so ``FaultConfig()`` injects nothing)::

    cfg = FaultConfig(nan_beam_rate=0.02, outlier_beam_rate=0.05, drop_ping_rate=0.1)
    faulty, counts = inject_faults(mission, cfg, rng)           # Mission -> (Mission, FaultCounts)
    beams, valid, counts = inject_ping_faults(beams, valid, cfg, rng)   # one ping (B, 3), (B,)
    odometry, counts = inject_odometry_faults(odometry, cfg, rng)       # (6,) one step or (T, 6)
    clean, counts = repair_stamps(faulty)    # sort out-of-order pings, drop repeated stamps

``rng`` is a ``numpy.random.Generator`` or an int seed: the same seed gives the same faults.
Nothing is modified in place. Every function is vectorised (one random draw per beam/ping).
``FaultConfig.from_dict`` accepts the same fields as a dict (the envs' ``faults=`` option).

The faults, in the order :func:`inject_faults` applies them, and what each one does to the data:

| field(s) | fault | what changes |
|---|---|---|
| ``map_offset_m``, ``map_rotation_deg`` | the mission belongs to *another area* of the map | ``poses_gt`` and ``poses_dr`` rotated about the start by the angle and shifted by the offset (m); beams (sensor frame) and odometry (body frame) unchanged, so the pings no longer match the map under the poses |
| ``odometry_gap_rate``, ``odometry_gap_length``, ``odometry_gap_fill`` | DVL/IMU dropout | a run of ``odometry_gap_length`` rows starts at each ping with probability ``odometry_gap_rate``; the rows are zero (``"zero"``) or hold the last good row (``"hold"``). ``poses_dr`` is re-integrated from the corrupted odometry, so DR drifts as a real DR would |
| ``odometry_spike_rate``, ``odometry_spike_magnitude`` | odometry spikes | ``odometry_spike_magnitude`` (m/s) added to ``(u, v)`` in a random horizontal direction; DR re-integrated |
| ``drop_ping_rate`` | dropped pings | every beam of the ping is a no-return (NaN, ``valid`` False): a predict-only step downstream; odometry and time stamps stay |
| ``nan_beam_rate``, ``inf_beam_rate`` | corrupt beams *still flagged valid* | the beam end point and range become NaN / +inf while ``valid`` stays True: the hostile case, every consumer must drop non-finite beams itself |
| ``outlier_beam_rate``, ``outlier_magnitude_m`` | gross range outliers | the range of the beam changes by ``±outlier_magnitude_m`` (random sign; ``+`` when ``−`` would leave less than 1 m), the end point moves along the beam; ``valid`` stays True |
| ``out_of_order_rate`` | out-of-order stamps | ping ``k`` swapped (all arrays) with ping ``k + 1`` with this probability per ping |
| ``repeated_stamp_rate`` | repeated stamps | ping ``k`` logged twice (an identical row inserted after it, same stamp) with this probability per ping; the mission grows by one ping each |

The three beam faults are disjoint (one uniform draw per beam): a beam gets at most one, and only
beams that returned (``valid``) are corrupted, so the counts are exactly the corrupted beams.
Ping 0 is never dropped, repeated, moved or given an odometry fault (it anchors DR and the episodes).

Downstream, by design (docs/reliability.md has the tested matrix): the non-finite beams are dropped
(``valid & isfinite``) by the filter, the envs, propagation and training; dropped pings are
predict-only steps; non-increasing stamps are refused by dead reckoning (``integrate_odometry``:
"times must be strictly increasing") and hence by propagation and the replay envs, unless the
mission is first passed through :func:`repair_stamps`, which restores the original order exactly
(stable sort by stamp, first copy of a repeated stamp kept) and counts what it did. The replay
envs' ``faults=`` option applies :func:`inject_faults` then :func:`repair_stamps` to each episode's
mission; ``ActiveLocalization-v0`` applies :func:`inject_ping_faults` to each simulated ping and
:func:`inject_odometry_faults` to each step's odometry (a gap is then a single row).

:func:`FaultCounts.as_dict` gives the counts for ``info`` and diagnostics; counts add with ``+``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from auvgp_env.sim.dead_reckoning import integrate_odometry
from auvgp_env.sim.mission import Mission

__all__ = [
    "FaultConfig",
    "FaultCounts",
    "inject_faults",
    "inject_ping_faults",
    "inject_odometry_faults",
    "repair_stamps",
    "with_faults",
]

_RATES = (
    "drop_ping_rate", "nan_beam_rate", "inf_beam_rate", "outlier_beam_rate", "repeated_stamp_rate",
    "out_of_order_rate", "odometry_gap_rate", "odometry_spike_rate",
)
_GAP_FILLS = ("zero", "hold")
# Every per-ping array of a Mission (all share the leading T axis).
_PER_PING = ("t", "poses_gt", "poses_dr", "odometry", "odometry_true", "depth_attitude", "beams", "ranges",
             "valid", "section")
_MIN_OUTLIER_RANGE_M = 1.0  # a "−" outlier may not bring the beam closer than this (m) to the sensor


@dataclass(frozen=True)
class FaultConfig:
    """What to inject (all rates are probabilities per ping or per beam in [0, 1]; 0 = off).

    Attributes:
        drop_ping_rate: per ping, all beams become no-returns.
        nan_beam_rate, inf_beam_rate: per returned beam, its end point and range become NaN / +inf
            (``valid`` stays True).
        outlier_beam_rate: per returned beam, a gross range error of ``outlier_magnitude_m`` (m).
        outlier_magnitude_m: size of a range outlier (m, > 0).
        repeated_stamp_rate: per ping, the ping is logged twice (same stamp).
        out_of_order_rate: per ping, the ping is swapped with the next one.
        odometry_gap_rate: per ping, an odometry gap of ``odometry_gap_length`` rows starts.
        odometry_gap_length: rows per gap (>= 1).
        odometry_gap_fill: ``"zero"`` (the DVL reports 0) or ``"hold"`` (the last good row is repeated).
        odometry_spike_rate: per ping, ``odometry_spike_magnitude`` (m/s) is added to ``(u, v)``.
        odometry_spike_magnitude: spike size (m/s, >= 0).
        map_offset_m: ``(dx, dy)`` shift (m) of the whole mission in the map frame.
        map_rotation_deg: rotation (deg) of the whole mission about its first pose.
    """

    drop_ping_rate: float = 0.0
    nan_beam_rate: float = 0.0
    inf_beam_rate: float = 0.0
    outlier_beam_rate: float = 0.0
    outlier_magnitude_m: float = 20.0
    repeated_stamp_rate: float = 0.0
    out_of_order_rate: float = 0.0
    odometry_gap_rate: float = 0.0
    odometry_gap_length: int = 5
    odometry_gap_fill: str = "zero"
    odometry_spike_rate: float = 0.0
    odometry_spike_magnitude: float = 1.0
    map_offset_m: tuple[float, float] = (0.0, 0.0)
    map_rotation_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in _RATES:
            v = _number(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"FaultConfig.{name} must be a fraction in [0, 1], got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        beam_sum = self.nan_beam_rate + self.inf_beam_rate + self.outlier_beam_rate
        if beam_sum > 1.0:
            raise ValueError(f"nan_beam_rate + inf_beam_rate + outlier_beam_rate must be <= 1 (one fault per beam), got {beam_sum}")
        if not _number(self, "outlier_magnitude_m") > 0:
            raise ValueError(f"FaultConfig.outlier_magnitude_m must be a finite range error > 0 (m), got {self.outlier_magnitude_m!r}")
        if not _number(self, "odometry_spike_magnitude") >= 0:
            raise ValueError(f"FaultConfig.odometry_spike_magnitude must be a finite speed >= 0 (m/s), got {self.odometry_spike_magnitude!r}")
        gl = self.odometry_gap_length
        if isinstance(gl, bool) or not isinstance(gl, (int, np.integer)) or gl < 1:
            raise ValueError(f"FaultConfig.odometry_gap_length must be an integer >= 1 (rows), got {gl!r}")
        if not isinstance(self.odometry_gap_fill, str) or self.odometry_gap_fill not in _GAP_FILLS:
            raise ValueError(f"FaultConfig.odometry_gap_fill must be one of {_GAP_FILLS}, got {self.odometry_gap_fill!r}")
        off = _real_pair(self.map_offset_m)
        if off is None:
            raise ValueError(f"FaultConfig.map_offset_m must be a finite (dx, dy) pair (m), got {self.map_offset_m!r}")
        object.__setattr__(self, "map_offset_m", off)
        _number(self, "map_rotation_deg")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FaultConfig:
        """A config from a dict of its fields (unknown keys are refused, naming them)."""
        if not isinstance(d, dict):
            raise ValueError(f"faults must be a FaultConfig or a dict of its fields, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown fault fields {unknown}; expected some of {sorted(known)}")
        return cls(**d)

    @property
    def any(self) -> bool:
        """True when some fault is switched on."""
        return self != FaultConfig()

    @property
    def moves_map(self) -> bool:
        """True when the mission is placed in another area of the map."""
        return self.map_offset_m != (0.0, 0.0) or float(self.map_rotation_deg) != 0.0


def _number(cfg: FaultConfig, name: str) -> float:
    """Field ``name`` as a finite float, else a ValueError naming it (bools, strings, None refused)."""
    v = getattr(cfg, name)
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(float(v)):
        raise ValueError(f"FaultConfig.{name} must be a finite real number, got {v!r}")
    object.__setattr__(cfg, name, float(v))
    return float(v)


def _real_pair(x: Any) -> tuple[float, float] | None:
    """``x`` as a finite ``(dx, dy)`` float pair, or None when it is not one."""
    try:
        a = np.asarray(x)
    except (TypeError, ValueError):  # ragged or otherwise not an array
        return None
    if a.dtype.kind not in "iuf" or a.shape != (2,) or not np.all(np.isfinite(a)):
        return None
    return float(a[0]), float(a[1])


@dataclass
class FaultCounts:
    """How many of each fault were injected (or, for :func:`repair_stamps`, repaired)."""

    dropped_pings: int = 0
    nan_beams: int = 0
    inf_beams: int = 0
    outlier_beams: int = 0
    repeated_stamps: int = 0
    out_of_order_stamps: int = 0
    odometry_gap_rows: int = 0
    odometry_spikes: int = 0
    map_moved: int = 0

    @property
    def total(self) -> int:
        """All faults together."""
        return int(sum(asdict(self).values()))

    def as_dict(self) -> dict[str, int]:
        """Plain ints by field name (for ``info`` and JSON)."""
        return {k: int(v) for k, v in asdict(self).items()}

    def __add__(self, other: FaultCounts) -> FaultCounts:
        return FaultCounts(**{k: int(v) + int(getattr(other, k)) for k, v in asdict(self).items()})


def _as_rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


# ------------------------------------------------------------------------------------ beams
def _beam_faults(
    beams: NDArray[np.float64], ranges: NDArray[np.float64], valid: NDArray[np.bool_],
    config: FaultConfig, rng: np.random.Generator,
) -> tuple[NDArray[np.float64], NDArray[np.float64], FaultCounts]:
    """NaN / inf / outlier faults on the returned beams of ``(..., B, 3)`` beams (copies returned)."""
    u = rng.random(valid.shape)  # one draw per beam: the three faults are disjoint
    sign = np.where(rng.random(valid.shape) < 0.5, -1.0, 1.0)
    a, b = config.nan_beam_rate, config.nan_beam_rate + config.inf_beam_rate
    c = b + config.outlier_beam_rate
    nan_m = valid & (u < a)
    inf_m = valid & (u >= a) & (u < b)
    out_m = valid & (u >= b) & (u < c)
    beams, ranges = beams.copy(), ranges.copy()
    if out_m.any():
        r = ranges[out_m]
        d = sign[out_m] * float(config.outlier_magnitude_m)
        d = np.where(r + d < _MIN_OUTLIER_RANGE_M, abs(float(config.outlier_magnitude_m)), d)
        scale = (r + d) / r  # the end point moves along its beam: range r -> r + d
        beams[out_m] *= scale[:, None]
        ranges[out_m] = r + d
    beams[nan_m] = np.nan
    ranges[nan_m] = np.nan
    beams[inf_m] = np.inf
    ranges[inf_m] = np.inf
    counts = FaultCounts(nan_beams=int(nan_m.sum()), inf_beams=int(inf_m.sum()), outlier_beams=int(out_m.sum()))
    return beams, ranges, counts


def inject_ping_faults(
    beams: ArrayLike, valid: ArrayLike, config: FaultConfig, rng: np.random.Generator | int | None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_], FaultCounts]:
    """Faults on one ping (or a stack): beams ``(..., B, 3)`` sensor frame (m), ``valid`` ``(..., B)``.

    A dropped ping (``drop_ping_rate``, per ping) has every beam NaN and invalid; otherwise the
    NaN / inf / outlier beam faults apply to its returned beams (``valid`` stays True for them).
    Returns new ``(beams, valid, counts)``.
    """
    b = np.asarray(beams, dtype=np.float64)
    v = np.asarray(valid, dtype=bool)
    if b.ndim < 2 or b.shape[-1] != 3 or v.shape != b.shape[:-1]:
        raise ValueError(f"beams must be (..., B, 3) and valid (..., B), got {b.shape} and {v.shape}")
    g = _as_rng(rng)
    drop = g.random(v.shape[:-1]) < config.drop_ping_rate
    r = np.linalg.norm(b, axis=-1)
    b, _, counts = _beam_faults(b, r, v, config, g)
    b = np.where(drop[..., None, None], np.nan, b)
    v = v & ~drop[..., None]
    counts.dropped_pings = int(np.count_nonzero(drop))
    return b, v, counts


# ------------------------------------------------------------------------------------ odometry
def inject_odometry_faults(
    odometry: ArrayLike, config: FaultConfig, rng: np.random.Generator | int | None, skip_first: bool = True,
) -> tuple[NDArray[np.float64], FaultCounts]:
    """Gaps and spikes on odometry ``(T, 6)`` or one step ``(6,)`` ``[u, v, w, p, q, r]`` (m/s, rad/s).

    A gap starts at a row with probability ``odometry_gap_rate`` and covers
    ``odometry_gap_length`` rows, filled with zeros or the last row before it (``"hold"``);
    a spike adds ``odometry_spike_magnitude`` m/s to ``(u, v)`` in a random direction. For a
    single step a gap is that row only (``"hold"`` then has no earlier row and gives zeros).
    ``skip_first`` keeps row 0 (the zero row by convention) of a series untouched.
    """
    o = np.asarray(odometry, dtype=np.float64)
    if o.shape[-1:] != (6,) or o.ndim not in (1, 2):
        raise ValueError(f"odometry must be (6,) or (T, 6) [u, v, w, p, q, r], got {o.shape}")
    g = _as_rng(rng)
    rows = o.reshape(-1, 6).copy()
    T = rows.shape[0]
    first = 1 if (skip_first and o.ndim == 2) else 0
    starts = g.random(T) < config.odometry_gap_rate
    spikes = g.random(T) < config.odometry_spike_rate
    ang = g.uniform(0.0, 2.0 * np.pi, T)
    starts[:first] = False
    spikes[:first] = False
    # Row k is in a gap when a gap started within the last gap_length rows (a windowed count).
    L = int(config.odometry_gap_length) if o.ndim == 2 else 1
    c = np.concatenate([[0], np.cumsum(starts)])
    k = np.arange(T)
    in_gap = (c[k + 1] - c[np.maximum(k + 1 - L, 0)]) > 0
    if config.odometry_gap_fill == "hold" and in_gap.any():
        good = np.where(in_gap, -1, k)
        last = np.maximum.accumulate(good)  # index of the last good row at or before k (-1: none)
        held = np.where(last[:, None] >= 0, rows[np.maximum(last, 0)], 0.0)
        rows = np.where(in_gap[:, None], held, rows)
    else:
        rows[in_gap] = 0.0
    spikes &= ~in_gap  # a spike on a dead sensor is not a spike
    m = float(config.odometry_spike_magnitude)
    rows[spikes, 0] += m * np.cos(ang[spikes])
    rows[spikes, 1] += m * np.sin(ang[spikes])
    counts = FaultCounts(odometry_gap_rows=int(in_gap.sum()), odometry_spikes=int(spikes.sum()))
    return rows.reshape(o.shape), counts


# ------------------------------------------------------------------------------------ missions
def _move_to_other_area(mission: Mission, config: FaultConfig) -> dict[str, NDArray[np.float64]]:
    """``poses_gt``/``poses_dr`` rotated about the first GT pose and shifted (the other-area fault)."""
    th = math.radians(float(config.map_rotation_deg))
    c, s = math.cos(th), math.sin(th)
    R = np.array([[c, -s], [s, c]])
    pivot = mission.poses_gt[0, :2]
    out = {}
    for name in ("poses_gt", "poses_dr"):
        p = getattr(mission, name).copy()
        p[:, :2] = (p[:, :2] - pivot) @ R.T + pivot + np.asarray(config.map_offset_m)
        p[:, 5] = (p[:, 5] + th + np.pi) % (2.0 * np.pi) - np.pi
        out[name] = p
    return out


def _stamp_faults(arrays: dict[str, NDArray[Any]], config: FaultConfig, rng: np.random.Generator) -> tuple[dict[str, NDArray[Any]], FaultCounts]:
    """Adjacent swaps, then duplicated rows, applied to every per-ping array alike."""
    T = arrays["t"].shape[0]
    order = np.arange(T)
    swap: NDArray[np.bool_] = np.asarray(rng.random(T) < config.out_of_order_rate)
    swap[0] = False
    swap[T - 1:] = False
    # Non-overlapping adjacent swaps (a swap at k blocks one at k+1), so a swapped pair stays a pair.
    swap[1:] &= ~swap[:-1]
    ks = np.nonzero(swap)[0]
    order[ks], order[ks + 1] = ks + 1, ks
    rep: NDArray[np.bool_] = np.asarray(rng.random(T) < config.repeated_stamp_rate)
    rep[0] = False
    order = np.repeat(order, np.where(rep, 2, 1))
    out = {k: a[order] for k, a in arrays.items()}
    return out, FaultCounts(out_of_order_stamps=int(ks.size), repeated_stamps=int(rep.sum()))


def inject_faults(
    mission: Mission, config: FaultConfig, rng: np.random.Generator | int | None,
) -> tuple[Mission, FaultCounts]:
    """A copy of ``mission`` with the faults of ``config`` injected (see the module docstring), and their counts.

    Same mission, config and seed -> identical result. ``FaultConfig()`` returns an identical copy.
    The metadata records the config and the counts under ``"faults"``.
    """
    if not isinstance(config, FaultConfig):
        raise ValueError(f"config must be a FaultConfig, got {type(config).__name__}")
    g = _as_rng(rng)
    counts = FaultCounts()
    arrays: dict[str, NDArray[Any]] = {k: getattr(mission, k).copy() for k in _PER_PING}
    if config.moves_map:
        arrays.update(_move_to_other_area(mission, config))
        counts.map_moved = 1
    odo, oc = inject_odometry_faults(arrays["odometry"], config, g)
    counts += oc
    if oc.total:
        arrays["odometry"] = odo
        arrays["poses_dr"] = integrate_odometry(arrays["poses_dr"][0], odo, arrays["t"])
    drop = g.random(mission.n_pings) < config.drop_ping_rate
    drop[0] = False
    beams, ranges, bc = _beam_faults(arrays["beams"], arrays["ranges"], arrays["valid"] & ~drop[:, None], config, g)
    beams[drop] = np.nan
    ranges[drop] = np.nan
    arrays["valid"] = arrays["valid"] & ~drop[:, None]
    arrays["beams"], arrays["ranges"] = beams, ranges
    counts += bc
    counts.dropped_pings = int(drop.sum())
    arrays, sc = _stamp_faults(arrays, config, g)
    counts += sc
    md = dict(mission.metadata)
    md["faults"] = {"config": asdict(config), "counts": counts.as_dict()}
    return Mission(**arrays, sonar=mission.sonar, metadata=md), counts


def repair_stamps(mission: Mission) -> tuple[Mission, FaultCounts]:
    """Stable-sort the pings by stamp and drop every repeated stamp (the first copy is kept).

    Undoes :func:`inject_faults`' stamp faults exactly. The counts: ``repeated_stamps`` = rows
    dropped, ``out_of_order_stamps`` = pings (first copies) logged after a later stamp (one per
    swapped pair). A mission with strictly increasing stamps is returned as it is (same object).
    """
    t = mission.t
    if t.size < 2 or np.all(np.diff(t) > 0):
        return mission, FaultCounts()
    _, first = np.unique(t, return_index=True)
    first = np.sort(first)  # first copies, in logged order
    tf = t[first]
    late = int(np.count_nonzero(tf[1:] < np.maximum.accumulate(tf)[:-1]))
    idx = first[np.argsort(tf, kind="stable")]
    counts = FaultCounts(out_of_order_stamps=late, repeated_stamps=int(t.size - idx.size))
    md = dict(mission.metadata)
    md["stamp_repair"] = counts.as_dict()
    kw = {k: getattr(mission, k)[idx] for k in _PER_PING}
    return Mission(**kw, sonar=mission.sonar, metadata=md), counts


def with_faults(config: FaultConfig | dict[str, Any] | None) -> FaultConfig:
    """``config`` as a :class:`FaultConfig` (``None`` -> no faults; a dict -> :meth:`FaultConfig.from_dict`)."""
    if config is None:
        return FaultConfig()
    if isinstance(config, FaultConfig):
        return config
    return FaultConfig.from_dict(config)

