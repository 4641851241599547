"""Tests of auvgp_env.experiments.table1_result: Table I's aggregation over seeds, its Markdown/CSV and files."""

import csv
import io

import numpy as np
import pytest

from auvgp_env.experiments.table1_result import EXTRA_COLUMNS, NEEDS_REEVAL, TABLE1_COLUMNS, Table1Result
from maps.metrics import mean_ci95


def test_aggregation_is_mean_and_t_ci_over_seeds():
    keys = [c[0] for c in TABLE1_COLUMNS]
    rng = np.random.default_rng(0)
    rows = [{"yaw_noise": nz, "seed": float(s), **{k: float(rng.normal(1.0 + nz * 1e3, 0.1)) for k in keys}}
            for nz in (0.0, 1e-3) for s in range(5)]
    res = Table1Result(rows, [0.0, 1e-3])
    for k in keys:
        for i, nz in enumerate((0.0, 1e-3)):
            want = mean_ci95([r[k] for r in rows if r["yaw_noise"] == nz])
            assert res.summary(k)[i] == pytest.approx(want, rel=1e-12)
    md = res.to_markdown()
    m, h = res.summary("recon_ui")[1]
    assert f"{m:.3f} ± {h:.3f}" in md
    for i, nz in enumerate((0.0, 1e-3)):
        d = [r["recon_ui"] - r["recon_di"] for r in rows if r["yaw_noise"] == nz]
        assert res.paired("recon")[i] == pytest.approx(mean_ci95(d), rel=1e-12)
    assert "Paired differences UI − DI" in md
    csv_rows = list(csv.DictReader(io.StringIO(res.to_csv())))
    assert float(csv_rows[1]["recon_ui_ci95"]) == pytest.approx(h, rel=1e-5)
    assert csv_rows[0]["n_seeds"] == "5"


def test_save_load_round_trip_and_outdated_rows(tmp_path):
    rows = [{"yaw_noise": 1e-3, "seed": 0.0, **{k: 1.0 for k, _, _ in TABLE1_COLUMNS + EXTRA_COLUMNS}}]
    res = Table1Result(rows, [1e-3], {"grid": 30})
    files = res.save(tmp_path)
    assert [p.name for p in files] == ["table1.md", "table1.csv", "table1_runs.csv", "table1.json"]
    again = Table1Result.load(tmp_path)
    assert again.rows == rows and again.yaw_noises == [1e-3] and again.outdated() == []
    # A row saved before the matched consistency error: renamed to the grid keys and marked.
    old = {"yaw_noise": 1e-3, "seed": 1.0, "recon_di": 2.0}
    Table1Result([old], [1e-3]).save(tmp_path)
    (r,) = Table1Result.load(tmp_path).rows
    assert r["recon_grid_di"] == 2.0 and "recon_di" not in r and r[NEEDS_REEVAL] == 1.0
