"""Tests of auvgp_env.experiments.table1's two consistency-error forms (matched vs the paper's grid sampling) on a tiny Table I."""

import json
import math

import pytest

from auvgp_env.experiments.survey import SurveyOptions
from auvgp_env.experiments.table1 import table1
from auvgp_env.experiments.table1_result import EXTRA_COLUMNS, TABLE1_COLUMNS, Table1Result
from maps.train import TrainConfig

# The tiny survey of tests/test_table1.py: 300 m x 300 m at 4 m, 8 beams per ping (~25 k
# beams), a 30 x 30 grid (10 m cells, the paper's cell size), 16 inducing points, 30 steps.
TINY = SurveyOptions(terrain_size_m=(300.0, 300.0), terrain_resolution_m=4.0, n_beams=8)
CFG = TrainConfig(num_inducing=16, max_steps=30, batch_size=256)
MATCHED = ["recon_di", "recon_ui", "full_di", "full_ui", "pred_di", "pred_ui", "centre_di", "centre_ui"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("table1_matched")
    res = table1(yaw_noises=(0.0, 2e-3), seeds=1, train_config=CFG, survey=TINY, grid=30, out_dir=out,
                 figures=False, progress=False)
    return res, out


def test_new_columns_finite_and_both_forms_follow_the_papers_definition(run):
    res, _ = run
    for r in res.rows:
        for key in [c[0] for c in TABLE1_COLUMNS + EXTRA_COLUMNS] + ["full_grid_di", "truth_full", "truth_full_grid"]:
            assert math.isfinite(r[key]), key
        for form in ("", "_grid"):
            for k in ("di", "ui"):
                assert r[f"pred{form}_{k}"] == r[f"full{form}_{k}"] - r[f"recon{form}_{k}"]


def test_true_seabed_floor_only_in_the_grid_form(run):
    res, _ = run
    for r in res.rows:
        # The true seabed as the map, sampled at the GT soundings: what is left is the sonar's
        # 0.05 m range noise on the GT points (a 3-D nearest neighbour is at most that far).
        assert r["truth_recon"] < 0.1 and r["truth_full"] < 0.1
        # The same seabed on the paper's 10 m grid: the horizontal spacing enters every distance.
        assert r["truth_recon_grid"] > 1.0 and r["truth_full_grid"] > 1.0
        # A trained map cannot beat the true seabed in the matched form; in the grid form the
        # floor dominates both.
        for k in ("di", "ui"):
            assert r[f"recon_{k}"] > r["truth_recon"]
            assert r[f"recon_grid_{k}"] > 0.5 * r["truth_recon_grid"]


def test_markdown_names_both_forms(run):
    res, _ = run
    md = res.to_markdown()
    assert "matched, no sampling floor" in md and "paper sampling (grid)" in md and "30 × 30 grid" in md
    assert "saved before the matched" not in md


def _as_pre_matched(d: dict) -> dict:
    """A table1.json as the code before the matched form wrote it (grid numbers under the plain names)."""
    for r in d["rows"]:
        for m in ("recon", "full", "pred", "centre"):
            for k in ("di", "ui"):
                r[f"{m}_{k}"] = r.pop(f"{m}_grid_{k}")
        for key in ("truth_recon", "truth_recon_grid", "truth_full", "truth_full_grid"):
            r.pop(key)
    return d


def test_old_results_are_renamed_on_load_and_reevaluated_on_resume(run, tmp_path, monkeypatch):
    res, out = run
    old = _as_pre_matched(json.loads((out / "table1.json").read_text()))
    for sub in ("maps",):
        (tmp_path / sub).mkdir()
        for p in (out / sub).iterdir():
            (tmp_path / sub / p.name).write_bytes(p.read_bytes())
    # An option TrainConfig gained later (here: trace_every) is absent from an old run's settings.
    old["config"]["train"].pop("trace_every")
    (tmp_path / "table1.json").write_text(json.dumps(old))
    loaded = Table1Result.load(tmp_path)
    assert loaded.outdated() == [(0.0, 0), (2e-3, 0)]
    r0 = loaded.rows[0]
    # The old grid-sampled numbers are kept under their grid names, never read as matched ones.
    assert r0["recon_grid_di"] == res.rows[0]["recon_grid_di"] and "recon_di" not in r0
    md = loaded.to_markdown()  # no KeyError: matched cells read nan and a note says what to do
    assert "saved before the matched consistency error" in md and "--resume" in md

    def no_training(*a, **k):
        raise AssertionError("re-evaluating old runs must reuse their saved maps")

    monkeypatch.setattr("auvgp_env.experiments.table1.train_pair", no_training)
    again = table1(yaw_noises=(0.0, 2e-3), seeds=1, train_config=CFG, survey=TINY, grid=30, out_dir=tmp_path,
                   figures=False, progress=False, resume=True)
    assert again.outdated() == []
    for a, b in zip(again.rows, res.rows):
        # Same saved maps and the same seeded draws: the re-evaluation reproduces every metric
        # (train_s is the saved map's own training time in both).
        for key in MATCHED + ["recon_grid_di", "pred_grid_ui", "truth_recon", "steps_di", "trkss_ui"]:
            assert a[key] == b[key], key
    assert Table1Result.load(tmp_path).outdated() == []
    # A missing option only matches its default: num_inducing 16 is not the default 1000.
    old["config"]["train"].pop("num_inducing")
    (tmp_path / "table1.json").write_text(json.dumps(old))
    with pytest.raises(ValueError, match="cannot resume"):
        table1(yaw_noises=(0.0, 2e-3), seeds=1, train_config=CFG, survey=TINY, grid=30, out_dir=tmp_path,
               figures=False, progress=False, resume=True)
