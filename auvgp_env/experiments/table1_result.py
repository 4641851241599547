"""Table I's columns and its result: per-run rows, the aggregate over seeds and the table files.

The main columns (``TABLE1_COLUMNS``, the paper's layout) use the matched consistency error
(posterior mean sampled at the GT soundings); ``EXTRA_COLUMNS`` are the supplementary ones
(paper-literal grid sampling, the true seabed as the map, the simulation-only errors against
the true seabed). See ``auvgp_env.experiments.table1`` for the protocol, docs/results.md for
the definitions.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from auvgp_env.experiments.report import format_mean_ci
from auvgp_env.fileio import ensure_output_dir, write_text
from maps.metrics import mean_ci95

__all__ = ["TABLE1_COLUMNS", "EXTRA_COLUMNS", "NEEDS_REEVAL", "Table1Result"]

# (csv key, markdown header group, markdown sub-header). The main columns use the matched
# consistency error (posterior sampled at the GT soundings); see the module docstring.
TABLE1_COLUMNS: list[tuple[str, str, str]] = [
    ("recon_dr_pcl", "Reconstruction RMSE (m)", "DR PCL"),
    ("recon_di", "Reconstruction RMSE (m)", "SVGP DI"),
    ("recon_ui", "Reconstruction RMSE (m)", "SVGP UI"),
    ("pred_di", "Prediction RMSE (m)", "SVGP DI"),
    ("pred_ui", "Prediction RMSE (m)", "SVGP UI"),
    ("steps_di", "Learning steps", "SVGP DI"),
    ("steps_ui", "Learning steps", "SVGP UI"),
    ("trkss_di", "Tr(K_ss) (m²)", "SVGP DI"),
    ("trkss_ui", "Tr(K_ss) (m²)", "SVGP UI"),
]
# Supplementary columns (not in the paper's table): the direct centre error (matched), the
# paper-literal grid-sampled versions of the consistency columns, the true seabed scored as a map
# (each form's floor), and the ones only a simulation can compute (gt_*).
_GRID = "paper sampling (grid)"
EXTRA_COLUMNS: list[tuple[str, str, str]] = [
    ("centre_di", "Centre consistency RMSE, matched (m)", "SVGP DI"),
    ("centre_ui", "Centre consistency RMSE, matched (m)", "SVGP UI"),
    ("recon_grid_di", f"Reconstruction RMSE, {_GRID} (m)", "SVGP DI"),
    ("recon_grid_ui", f"Reconstruction RMSE, {_GRID} (m)", "SVGP UI"),
    ("pred_grid_di", f"Prediction RMSE, {_GRID} (m)", "SVGP DI"),
    ("pred_grid_ui", f"Prediction RMSE, {_GRID} (m)", "SVGP UI"),
    ("centre_grid_di", f"Centre consistency RMSE, {_GRID} (m)", "SVGP DI"),
    ("centre_grid_ui", f"Centre consistency RMSE, {_GRID} (m)", "SVGP UI"),
    ("truth_recon", "True seabed as the map, reconstruction RMSE (m)", "matched"),
    ("truth_recon_grid", "True seabed as the map, reconstruction RMSE (m)", _GRID),
    ("gt_train_di", "RMSE vs true seabed, training area (m)", "SVGP DI"),
    ("gt_train_ui", "RMSE vs true seabed, training area (m)", "SVGP UI"),
    ("gt_centre_di", "RMSE vs true seabed, centre (m)", "SVGP DI"),
    ("gt_centre_ui", "RMSE vs true seabed, centre (m)", "SVGP UI"),
    ("var_centre_di", "Mean posterior variance, centre (m²)", "SVGP DI"),
    ("var_centre_ui", "Mean posterior variance, centre (m²)", "SVGP UI"),
]
_ROW_KEYS = ["yaw_noise", "seed"] + [c[0] for c in TABLE1_COLUMNS + EXTRA_COLUMNS] + [
    "full_di", "full_ui", "full_grid_di", "full_grid_ui", "truth_full", "truth_full_grid",
    "train_s_di", "train_s_ui", "fallback_di", "fallback_ui", "dr_drift_max_m", "n_train_beams", "n_centre_beams",
]
# Rows saved before the matched form existed held the grid-sampled numbers under the names the
# matched ones have now. ``Table1Result.load`` renames them (so no number is read under the
# wrong definition) and marks the row for re-evaluation (``table1(resume=True)`` does it from
# the saved maps, without retraining).
_PRE_MATCHED_RENAMES = {f"{m}_{k}": f"{m}_grid_{k}" for m in ("recon", "full", "pred", "centre") for k in ("di", "ui")}
NEEDS_REEVAL = "needs_reevaluation"


def _digits(key: str) -> int:
    return 1 if key.startswith(("steps", "trkss")) else 3


@dataclass
class Table1Result:
    """Per-run rows and the aggregated Table I.

    Attributes:
        rows: one dict per (yaw noise, seed) with the keys of ``TABLE1_COLUMNS``/``EXTRA_COLUMNS``
            plus ``full_*`` (consistency error vs the full GT point cloud), timings and sizes.
        yaw_noises: the DR yaw-rate noise levels (rad/s), in table order.
        config: the run's settings (survey, training, grid, seeds) as a JSON-able dict.
        map_files: ``{"di"|"ui": {"<noise>": {"<seed>": path}}}`` of the saved maps ('' if not saved).
        seconds: total wall time (s).
    """

    rows: list[dict[str, float]]
    yaw_noises: list[float]
    config: dict[str, Any] = field(default_factory=dict)
    map_files: dict[str, dict[str, dict[str, str]]] = field(default_factory=dict)
    seconds: float = 0.0

    def summary(self, key: str) -> list[tuple[float, float]]:
        """``(mean, 95 % CI half-width)`` of column ``key`` per noise level (Student t over seeds)."""
        out = []
        for nz in self.yaw_noises:
            vals = [r.get(key, float("nan")) for r in self.rows if r["yaw_noise"] == nz]
            out.append(mean_ci95(vals))
        return out

    def _markdown(self, columns: list[tuple[str, str, str]]) -> str:
        groups: list[tuple[str, int]] = []
        for _, g, _ in columns:
            if groups and groups[-1][0] == g:
                groups[-1] = (g, groups[-1][1] + 1)
            else:
                groups.append((g, 1))
        head1 = "| DR iid yaw noise (rad/s) | " + " | ".join(
            f"{g}: {s}" for (_, g, s) in columns) + " |"
        sep = "|---|" + "---:|" * len(columns)
        lines = [head1, sep]
        stats = {k: self.summary(k) for k, _, _ in columns}
        for i, nz in enumerate(self.yaw_noises):
            cells = [format_mean_ci(*stats[k][i], _digits(k)) for k, _, _ in columns]
            lines.append(f"| {nz:g} | " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def paired(self, metric: str) -> list[tuple[float, float]]:
        """Mean ± 95 % CI of ``<metric>_ui − <metric>_di`` over the seeds, per noise level.

        DI and UI maps of one seed share the survey, the training seed and the minibatches, so
        the paired difference removes the survey-to-survey spread that dominates the CIs of the
        columns themselves.
        """
        out = []
        for nz in self.yaw_noises:
            d = [r.get(f"{metric}_ui", float("nan")) - r.get(f"{metric}_di", float("nan"))
                 for r in self.rows if r["yaw_noise"] == nz]
            out.append(mean_ci95(d))
        return out

    def outdated(self) -> list[tuple[float, int]]:
        """``(yaw noise, seed)`` of the rows saved before the matched consistency error (see ``load``)."""
        return [(r["yaw_noise"], int(r["seed"])) for r in self.rows if r.get(NEEDS_REEVAL)]

    def to_markdown(self) -> str:
        """Table I in the paper's layout (mean ± 95 % CI over seeds), the supplementary table and paired UI − DI."""
        n = sorted({int(r["seed"]) for r in self.rows})
        metrics = [("recon", "Reconstruction RMSE, matched"), ("pred", "Prediction RMSE, matched"),
                   ("centre", "Centre consistency RMSE, matched"), ("pred_grid", f"Prediction RMSE, {_GRID}"),
                   ("gt_train", "RMSE vs true seabed, training area"),
                   ("gt_centre", "RMSE vs true seabed, centre"), ("var_centre", "Mean posterior variance, centre (m²)")]
        head = "| DR iid yaw noise (rad/s) | " + " | ".join(f"{t}: UI − DI" for _, t in metrics) + " |"
        lines = [head, "|---|" + "---:|" * len(metrics)]
        stats = {k: self.paired(k) for k, _ in metrics}
        for i, nz in enumerate(self.yaw_noises):
            lines.append(f"| {nz:g} | " + " | ".join(format_mean_ci(*stats[k][i], 3) for k, _ in metrics) + " |")
        g = self.config.get("grid")
        grid_txt = f"{int(g)} × {int(g)}" if g is not None else "a regular"
        old = self.outdated()
        note = (f"**{len(old)} run(s) were saved before the matched consistency error and have no matched numbers "
                "(nan); `auvgp table1 --resume --out <this folder>` re-evaluates them from the saved maps.**\n\n"
                if old else "")
        return (
            note + f"Table I: SVGP maps with deterministic (DI) vs uncertain (UI) inputs; mean ± 95 % CI over "
            f"{len(n)} seed(s). Consistency errors with the posterior mean sampled at the GT soundings "
            "(matched, no sampling floor).\n\n" + self._markdown(TABLE1_COLUMNS)
            + f"\n\nSupplementary (same runs; \"{_GRID}\" = the paper's literal form, posterior mean on the "
              f"{grid_txt} grid of cell centres):\n\n" + self._markdown(EXTRA_COLUMNS)
            + "\n\nPaired differences UI − DI (same survey and training seed; m unless stated; negative = UI "
              "lower):\n\n" + "\n".join(lines) + "\n"
        )

    def to_csv(self) -> str:
        """One line per noise level: ``<key>_mean`` and ``<key>_ci95`` for every column."""
        keys = [c[0] for c in TABLE1_COLUMNS + EXTRA_COLUMNS] + [
            "full_di", "full_ui", "full_grid_di", "full_grid_ui", "truth_full", "truth_full_grid"]
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["yaw_noise_rad_s", "n_seeds"] + [f"{k}_{s}" for k in keys for s in ("mean", "ci95")])
        stats = {k: self.summary(k) for k in keys}
        for i, nz in enumerate(self.yaw_noises):
            ns = sum(1 for r in self.rows if r["yaw_noise"] == nz)
            w.writerow([f"{nz:g}", ns] + [f"{v:.6g}" for k in keys for v in stats[k][i]])
        return buf.getvalue()

    def rows_csv(self) -> str:
        """Every (noise, seed) row."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(_ROW_KEYS)
        for r in self.rows:
            w.writerow([f"{r.get(k, float('nan')):.6g}" for k in _ROW_KEYS])
        return buf.getvalue()

    def save(self, out_dir: str | Path) -> list[Path]:
        """Write table1.md, table1.csv, table1_runs.csv and table1.json into ``out_dir``."""
        out = ensure_output_dir(out_dir)
        files = [out / "table1.md", out / "table1.csv", out / "table1_runs.csv", out / "table1.json"]
        texts = [self.to_markdown(), self.to_csv(), self.rows_csv(), json.dumps({
            "yaw_noises": self.yaw_noises, "config": self.config, "map_files": self.map_files,
            "rows": self.rows, "seconds": self.seconds,
        }, indent=1, allow_nan=True)]
        for p, text in zip(files, texts):  # each atomically: a crash never leaves a half table1.json to resume from
            write_text(p, text, force=True, what="table file")
        return files

    @classmethod
    def load(cls, out_dir: str | Path) -> Table1Result:
        """Read ``<out_dir>/table1.json`` written by :meth:`save`.

        Rows saved before the matched consistency error (no ``recon_grid_di``) have their
        grid-sampled numbers renamed to the ``*_grid_*`` keys and are listed by :meth:`outdated`;
        their matched columns read NaN until ``table1(..., resume=True)`` re-evaluates them.
        """
        p = Path(out_dir) / "table1.json"
        if not p.exists():
            raise FileNotFoundError(f"{p} not found; run `auvgp table1 --out {out_dir}` first")
        try:
            d = json.loads(p.read_text())
            res = cls(rows=d["rows"], yaw_noises=[float(v) for v in d["yaw_noises"]], config=d["config"],
                      map_files=d.get("map_files", {}), seconds=float(d.get("seconds", 0.0)))
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise ValueError(f"{p} is not a table1 result file ({exc}); rerun `auvgp table1`") from None
        for r in res.rows:
            if "recon_grid_di" not in r and "recon_di" in r:
                for old, new in _PRE_MATCHED_RENAMES.items():
                    if old in r:
                        r[new] = r.pop(old)
                r[NEEDS_REEVAL] = 1.0
        return res
