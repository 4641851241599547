"""The figures of ``auvgp evaluate-agents``: learning curves, position error over time, example tracks.

Headless matplotlib (Agg); every file goes through ``maps.figures.save_figure`` (atomic). Returns
are env rewards summed over an episode (m unless ``reward_scale`` was set); errors and tracks are
in the map frame (x east, y north, m). The per-step traces the error and track figures draw are
stored by ``evaluate-agents`` in ``traces.npz`` (:func:`write_traces` / :func:`read_traces`):

| array | shape | what |
|---|---|---|
| ``position_error`` | ``(P, E, T)`` | the env's ``info["position_error"]`` after each step (m), NaN past an episode's end |
| ``gt_xy`` / ``est_xy`` | ``(P, E, T, 2)`` | true and estimated position after each step (m), NaN-padded likewise |

``P`` policies (header ``policies``, in the tables' order), ``E`` test episodes (header
``episode_seeds``), ``T`` the longest episode's steps.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: figures are written to files only
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402
from numpy.typing import ArrayLike, NDArray  # noqa: E402

from auvgp_env.fileio import read_text  # noqa: E402
from auvgp_env.sim.npz_archive import read_archive, write_archive  # noqa: E402
from maps.colormaps import DEPTH_CMAP  # noqa: E402

__all__ = ["RunCurve", "Traces", "Background", "read_learning_curve", "learning_curves_figure",
           "error_over_time_figure", "example_tracks_figure", "map_background", "track_view", "pad_traces",
           "write_traces", "read_traces"]

_TRACES_KEY = "traces_header"
_TRACES_VERSION = 1
_SMOOTH = 10  # training returns: moving average over this many episodes (Monitor's returns are noisy)


@dataclass
class RunCurve:
    """One train-agent run's ``learning_curve.csv``: validation mean return (m) at each evaluation's
    timesteps, and each training env row's episode returns in order (m)."""

    algo: str
    seed: int
    timesteps: NDArray[np.float64]
    val_mean: NDArray[np.float64]
    train_returns: list[NDArray[np.float64]] = field(default_factory=list)


@dataclass
class Traces:
    """Per-step traces of every policy on the same test episodes (module docstring for the arrays)."""

    policies: list[str]
    episode_seeds: list[int]
    position_error: NDArray[np.float64]
    gt_xy: NDArray[np.float64]
    est_xy: NDArray[np.float64]

    def __post_init__(self) -> None:
        p, e = len(self.policies), len(self.episode_seeds)
        err = np.asarray(self.position_error, dtype=np.float64)
        if p == 0 or e == 0 or err.ndim != 3 or err.shape[:2] != (p, e) or err.shape[2] == 0:
            raise ValueError(f"position_error must be (policies={p}, episodes={e}, steps>0) with p, e > 0; "
                             f"got shape {err.shape}")
        for name in ("gt_xy", "est_xy"):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.shape != (*err.shape, 2):
                raise ValueError(f"{name} must have shape {(*err.shape, 2)} (policies, episodes, steps, xy), "
                                 f"got {a.shape}")
            setattr(self, name, a)
        self.position_error = err


@dataclass
class Background:
    """A map's mean depth ``mean`` ``(ny, nx)`` (m) on a grid over ``extent`` ``(xmin, xmax, ymin, ymax)`` (m)."""

    mean: NDArray[np.float64]
    extent: tuple[float, float, float, float]
    label: str = "map mean depth z (m)"


def pad_traces(episodes: Sequence[Sequence[ArrayLike]], width: int = 0) -> NDArray[np.float64]:
    """Stack ragged per-episode traces ``[[step values...], ...]`` of each policy into ``(P, E, T, *width)``, NaN-padded.

    ``episodes[p][e]`` is ``(steps,)`` (``width`` 0) or ``(steps, width)``; every policy must have
    the same number of episodes.
    """
    if not episodes or not episodes[0]:
        raise ValueError("pad_traces needs at least one policy with at least one episode")
    n_ep = len(episodes[0])
    if any(len(eps) != n_ep for eps in episodes):
        raise ValueError(f"every policy needs the same episodes: got {[len(e) for e in episodes]} episodes")
    tail = (width,) if width else ()
    arrs = [[np.asarray(x, dtype=np.float64).reshape(-1, *tail) for x in eps] for eps in episodes]
    t = max(a.shape[0] for eps in arrs for a in eps)
    out = np.full((len(arrs), n_ep, t, *tail), np.nan)
    for i, eps in enumerate(arrs):
        for j, a in enumerate(eps):
            out[i, j, : a.shape[0]] = a
    return out


def write_traces(path: str | Path, tr: Traces) -> Path:
    """Write ``tr`` to ``path`` (one uncompressed npz with a JSON header; atomic, replaces an older file)."""
    header = {"schema_version": _TRACES_VERSION, "policies": list(tr.policies),
              "episode_seeds": [int(s) for s in tr.episode_seeds]}
    return write_archive(path, header, {"position_error": tr.position_error, "gt_xy": tr.gt_xy, "est_xy": tr.est_xy},
                         _TRACES_KEY, what="per-step traces")


def read_traces(path: str | Path) -> Traces:
    """The :class:`Traces` of a ``traces.npz`` written by :func:`write_traces`."""
    header, arrays = read_archive(path, what="per-step traces", header_key=_TRACES_KEY, schema_version=_TRACES_VERSION,
                                  required=lambda h: ["position_error", "gt_xy", "est_xy"],
                                  make_hint="auvgp evaluate-agents writes it", regen_hint="rerun auvgp evaluate-agents")
    return Traces(list(header["policies"]), list(header["episode_seeds"]), arrays["position_error"],
                  arrays["gt_xy"], arrays["est_xy"])


def read_learning_curve(path: str | Path, algo: str, seed: int) -> RunCurve:
    """Parse a train-agent ``learning_curve.csv`` (``kind`` ``validation`` / ``train_env<i>`` rows)."""
    text = read_text(path, what="learning curve")
    rows = list(csv.DictReader(io.StringIO(text)))
    if rows and not {"kind", "timesteps", "mean_return"} <= set(rows[0]):
        raise ValueError(f"{path}: not a train-agent learning_curve.csv (needs kind, timesteps, mean_return columns)")
    val = [(float(r["timesteps"]), float(r["mean_return"])) for r in rows if r["kind"] == "validation"]
    rows_by_env: dict[str, list[float]] = {}
    for r in rows:
        if r["kind"].startswith("train_env"):
            rows_by_env.setdefault(r["kind"], []).append(float(r["mean_return"]))
    v = np.asarray(val, dtype=np.float64).reshape(-1, 2)
    return RunCurve(algo, int(seed), v[:, 0], v[:, 1], [np.asarray(x) for x in rows_by_env.values()])


def _moving_average(x: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """Trailing mean over the last ``min(n, i + 1)`` values at each index ``i`` (same length as ``x``)."""
    c = np.cumsum(np.concatenate([[0.0], x]))
    i = np.arange(1, x.size + 1)
    lo = np.maximum(i - n, 0)
    return (c[i] - c[lo]) / (i - lo)


def learning_curves_figure(curves: Sequence[RunCurve], return_unit: str = "m", smooth: int = _SMOOTH) -> Figure:
    """Validation mean return vs timesteps (left) and smoothed training episode returns (right).

    One colour per algorithm: each seed a thin line, the mean over seeds a thick one (at the
    timesteps every seed evaluated; over the episodes every seed finished, for training).
    Training returns are the rows' episodes interleaved in finishing order per row, row 0 first.
    """
    if not curves:
        raise ValueError("learning_curves_figure needs at least one run")
    fig, (ax_v, ax_t) = plt.subplots(1, 2, figsize=(11.0, 4.0), dpi=80)
    algos = list(dict.fromkeys(c.algo for c in curves))
    colours = plt.get_cmap("tab10")
    any_train = False
    for k, algo in enumerate(algos):
        col = colours(k % 10)
        runs = [c for c in curves if c.algo == algo]
        for c in runs:
            ax_v.plot(c.timesteps, c.val_mean, color=col, lw=0.8, alpha=0.45, marker=".", ms=3)
        common = runs[0].timesteps
        for c in runs[1:]:
            common = np.intersect1d(common, c.timesteps)
        if common.size:
            mean = np.mean([c.val_mean[np.searchsorted(c.timesteps, common)] for c in runs], axis=0)
            ax_v.plot(common, mean, color=col, lw=2.2, label=f"{algo} (mean of {len(runs)} seed(s))")
        smoothed = [_moving_average(np.concatenate(c.train_returns), smooth) for c in runs if c.train_returns]
        smoothed = [s for s in smoothed if s.size]
        for s in smoothed:
            ax_t.plot(np.arange(1, s.size + 1), s, color=col, lw=0.8, alpha=0.45)
        if smoothed:
            any_train = True
            n = min(s.size for s in smoothed)
            ax_t.plot(np.arange(1, n + 1), np.mean([s[:n] for s in smoothed], axis=0), color=col, lw=2.2,
                      label=f"{algo} (mean of {len(smoothed)} seed(s))")
    ax_v.set_xlabel("training timesteps (env steps)")
    ax_v.set_ylabel(f"validation mean return ({return_unit})")
    ax_v.set_title("validation (same episodes at every evaluation)", fontsize=9)
    ax_t.set_xlabel("training episode")
    ax_t.set_ylabel(f"episode return ({return_unit}), moving mean of {smooth}")
    ax_t.set_title("training episodes (Monitor)" if any_train else "training episodes: none recorded", fontsize=9)
    for ax in (ax_v, ax_t):
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="lower right")
    fig.suptitle("learning curves (thin: seeds, thick: mean)", fontsize=10)
    fig.tight_layout()
    return fig


def error_over_time_figure(tr: Traces) -> Figure:
    """Position error (m) vs step: the median over test episodes and the 25–75 % band, one line per policy.

    Steps past an episode's end are NaN and left out; a step is drawn where at least one episode reached it.
    """
    err = tr.position_error
    steps = np.arange(1, err.shape[2] + 1)
    fig, ax = plt.subplots(figsize=(7.5, 4.2), dpi=80)
    for i, name in enumerate(tr.policies):
        e = err[i]
        ok = np.isfinite(e).any(axis=0)
        if not ok.any():
            continue
        q25, q50, q75 = np.nanpercentile(e[:, ok], [25, 50, 75], axis=0)
        col, ls = _style(i, name)
        ax.plot(steps[ok], q50, color=col, ls=ls, lw=1.6, label=name)
        ax.fill_between(steps[ok], q25, q75, color=col, alpha=0.2, lw=0)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("step (ping)")
    ax.set_ylabel("position error (m)")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(f"position error over {err.shape[1]} test episodes: median, band 25–75 %", fontsize=9)
    fig.tight_layout()
    return fig


def _style(i: int, name: str, dr_policy: str | None = "dr") -> tuple[Any, str]:
    """``(colour, linestyle)`` of policy ``i``: DR red dashed in every figure, the others tab10 without red."""
    if name == dr_policy:
        return "tab:red", "--"
    tab10 = plt.get_cmap("tab10")
    palette = [tab10(k) for k in range(10) if k != 3]  # 3 is tab:red, kept for DR
    return palette[i % len(palette)], "-"


def _finite_xy(a: NDArray[np.float64]) -> NDArray[np.float64]:
    return a[np.isfinite(a).all(axis=-1)]


def example_tracks_figure(tr: Traces, episodes: Sequence[int] = (0,), backgrounds: Sequence[Background | None] = (),
                          dr_policy: str | None = "dr", margin_m: float = 40.0) -> Figure:
    """One panel per episode index in ``episodes``: the true track, DR and every policy's estimate.

    The DR track is the estimate of the policy named ``dr_policy`` (the zero action of
    TerrainLocalization, i.e. dead reckoning) when there is one. When the policies' true tracks
    differ (ActiveLocalization: the policy steers), each policy's own true track is drawn thin and
    dotted in its colour. ``backgrounds[k]`` (the episode's map mean) is drawn under panel ``k``
    with a depth colourbar; None or missing: the tracks alone, and the panel title says so.
    """
    if not episodes:
        raise ValueError("example_tracks_figure needs at least one episode index")
    n_ep = tr.position_error.shape[1]
    bad = [e for e in episodes if not 0 <= e < n_ep]
    if bad:
        raise ValueError(f"episode indices {bad} out of range: the traces hold {n_ep} episodes")
    ncol = 2 * len(episodes)
    rows = -(-(2 * len(tr.policies) + 1) // ncol)  # rows of the shared legend below the panels
    # constrained layout keeps room for the legend outside the panels
    fig, axes = plt.subplots(1, len(episodes), figsize=(6.0 * len(episodes), 5.4 + 0.2 * rows), dpi=80,
                             squeeze=False, layout="constrained")
    for k, (ax, e) in enumerate(zip(axes[0], episodes)):
        gts = [_finite_xy(tr.gt_xy[i, e]) for i in range(len(tr.policies))]
        same_truth = all(g.shape == gts[0].shape and np.allclose(g, gts[0], atol=1e-6) for g in gts)
        pts = [g for g in gts] + [_finite_xy(tr.est_xy[i, e]) for i in range(len(tr.policies))]
        allxy = np.concatenate([p for p in pts if p.size] or [np.zeros((1, 2))])
        lo, hi = allxy.min(axis=0) - margin_m, allxy.max(axis=0) + margin_m
        bg = backgrounds[k] if k < len(backgrounds) else None
        if bg is not None:
            v = bg.mean[np.isfinite(bg.mean)]
            vmin, vmax = (float(v.min()), float(v.max())) if v.size else (0.0, 1.0)
            im = ax.imshow(bg.mean, origin="lower", extent=bg.extent, cmap=DEPTH_CMAP, vmin=vmin,
                           vmax=vmax if vmax > vmin else vmin + 1.0, interpolation="bilinear")
            cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
            cb.set_label(bg.label, fontsize=8)
            cb.ax.tick_params(labelsize=7)
        if same_truth:
            ax.plot(gts[0][:, 0], gts[0][:, 1], color="k", lw=1.8, label="ground truth")
            if gts[0].size:
                ax.plot(*gts[0][0], "ko", ms=4)
        for i, name in enumerate(tr.policies):
            est = _finite_xy(tr.est_xy[i, e])
            col, ls = _style(i, name, dr_policy)
            ax.plot(est[:, 0], est[:, 1], color=col, ls=ls, lw=1.3,
                    label="dead reckoning (dr)" if name == dr_policy else f"{name} estimate")
            if est.size:
                ax.plot(*est[0], "o", color=col, ms=3)
            if not same_truth:
                ax.plot(gts[i][:, 0], gts[i][:, 1], color=col, lw=0.9, ls=":", label=f"{name} true track")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x east (m)", fontsize=8)
        ax.set_ylabel("y north (m)", fontsize=8)
        ax.tick_params(labelsize=7)
        note = [] if bg is not None else ["no map background available"]
        if dr_policy not in tr.policies:
            note.append("no DR track (no dr baseline)")
        if not same_truth:
            note.append("true tracks differ per policy (dotted)")
        title = f"test episode {e} (seed {tr.episode_seeds[e]})" + ("\n" + "; ".join(note) if note else "")
        ax.set_title(title, fontsize=9)
    # one legend below the panels (same styles in each): inside a panel it would hide the tracks
    handles: dict[str, Any] = {}
    for ax in axes[0]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles), loc="outside lower center", ncol=ncol, fontsize=7)
    fig.suptitle("example tracks in the map frame", fontsize=10)
    return fig


def map_background(predictor: Any, map_extent: Sequence[float], view: Sequence[float], grid: int = 120,
                   label: str = "map mean depth z (m)") -> Background | None:
    """The mean of ``predictor`` (``predict(xy) -> (mean, var)``, m) on ``grid × grid`` nodes over
    ``view ∩ map_extent`` (``(xmin, xmax, ymin, ymax)``, m); None when they do not overlap."""
    x0, x1 = max(view[0], map_extent[0]), min(view[1], map_extent[1])
    y0, y1 = max(view[2], map_extent[2]), min(view[3], map_extent[3])
    if not (x1 > x0 and y1 > y0):
        return None
    gx, gy = np.meshgrid(np.linspace(x0, x1, grid), np.linspace(y0, y1, grid))
    mean, _ = predictor.predict(np.stack([gx, gy], axis=-1))
    return Background(np.asarray(mean, dtype=np.float64), (float(x0), float(x1), float(y0), float(y1)), label)


def track_view(tr: Traces, episode: int, margin_m: float = 40.0) -> tuple[float, float, float, float]:
    """``(xmin, xmax, ymin, ymax)`` (m) around every true and estimated position of ``episode`` plus ``margin_m``."""
    xy = np.concatenate([tr.gt_xy[:, episode].reshape(-1, 2), tr.est_xy[:, episode].reshape(-1, 2)])
    xy = _finite_xy(xy)
    if xy.size == 0:
        raise ValueError(f"episode {episode} has no finite positions")
    lo, hi = xy.min(axis=0) - margin_m, xy.max(axis=0) + margin_m
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])
