"""Tests of auvgp_env.experiments.table1 (Table I): a tiny end-to-end run through the CLI, resume, redraw, fallback counting."""

import csv
import io
import json
import math
import shutil

import pytest

import maps.train
from auvgp_env.cli import main
from auvgp_env.experiments.survey import SurveyOptions
from auvgp_env.experiments.table1 import map_filename, table1
from auvgp_env.experiments.table1_result import TABLE1_COLUMNS, Table1Result
from maps.train import TrainConfig

# A 300 m x 300 m seabed at 4 m with 8 beams per ping: ~3 k pings, ~25 k beams; seconds to run.
TINY = SurveyOptions(terrain_size_m=(300.0, 300.0), terrain_resolution_m=4.0, n_beams=8)
TINY_ARGS = ["--terrain-size", "300", "300", "--terrain-resolution", "4", "--beams", "8",
             "--inducing", "16", "--steps", "30", "--batch", "256", "--grid", "30"]


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("table1")
    rc = main(["table1", "--yaw-noise", "0", "2e-3", "--seeds", "1", *TINY_ARGS, "--threads", "1",
               "--out", str(out), "--quiet"])
    return rc, out


def test_cli_writes_tables_maps_and_figures(cli_run, capsys):
    rc, out = cli_run
    assert rc == 0
    for name in ("table1.md", "table1.csv", "table1_runs.csv", "table1.json"):
        assert (out / name).stat().st_size > 0
    for kind in ("di", "ui"):
        for nz in (0.0, 2e-3):
            assert (out / "maps" / map_filename(kind, nz, 0)).exists()
    for tag in ("yaw0_seed0", "yaw0.002_seed0"):
        assert (out / f"maps_{tag}.png").stat().st_size > 10_000
        assert (out / f"variance_{tag}.png").stat().st_size > 5_000


def test_cli_table_layout_and_finite_numbers(cli_run):
    _, out = cli_run
    md = (out / "table1.md").read_text().splitlines()
    header = next(line for line in md if line.startswith("| DR iid yaw noise"))
    cells = [c.strip() for c in header.strip("|").split("|")]
    assert cells[1:] == [f"{g}: {s}" for _, g, s in TABLE1_COLUMNS]  # the paper's column order
    rows = [line for line in md if line.startswith("| 0 |") or line.startswith("| 0.002 |")]
    assert len(rows) == 6  # two noise levels: main, supplementary and paired-difference tables
    rows = list(csv.DictReader(io.StringIO((out / "table1.csv").read_text())))
    assert [r["yaw_noise_rad_s"] for r in rows] == ["0", "0.002"]
    for r in rows:
        for key, _, _ in TABLE1_COLUMNS:
            assert math.isfinite(float(r[f"{key}_mean"])), key
    by = {r["yaw_noise_rad_s"]: r for r in rows}
    # With zero yaw noise (and no other DR noise) the DR point cloud IS the GT one: error 0 up to
    # round-off of the georeferencing; corrupted DR must be visibly worse (drift of metres).
    assert float(by["0"]["recon_dr_pcl_mean"]) < 1e-9
    assert float(by["0.002"]["recon_dr_pcl_mean"]) > 0.1
    for r in rows:
        assert float(r["steps_di_mean"]) == 30 == float(r["steps_ui_mean"])  # the step cap (no early stop at 30)
        # Tr(K_ss) of the prior = S * outputscale > 0 with S = 16.
        assert float(r["trkss_di_mean"]) > 0 and float(r["trkss_ui_mean"]) > 0
        # Paper's prediction column = full-area minus reconstruction error, by definition.
        for k in ("di", "ui"):
            assert float(r[f"pred_{k}_mean"]) == pytest.approx(
                float(r[f"full_{k}_mean"]) - float(r[f"recon_{k}_mean"]), abs=1e-4)


def test_result_round_trip_and_config(cli_run):
    _, out = cli_run
    res = Table1Result.load(out)
    assert res.yaw_noises == [0.0, 2e-3]
    assert res.config["survey"]["n_beams"] == 8
    assert res.config["train"]["num_inducing"] == 16
    assert len(res.config["centre_extent"]) == 4
    assert res.map_files["ui"]["0.002"]["0"] == "maps/" + map_filename("ui", 2e-3, 0)
    js = json.loads((out / "table1.json").read_text())
    assert len(js["rows"]) == 2


def test_redraw_rebuilds_the_figures_from_saved_maps(cli_run):
    _, out = cli_run
    fig = out / "maps_yaw0.002_seed0.png"
    fig.unlink()
    assert main(["table1", "--out", str(out), "--redraw"]) == 0
    assert fig.stat().st_size > 10_000


def test_resume_keeps_finished_runs_without_retraining(cli_run, monkeypatch):
    _, out = cli_run
    before = Table1Result.load(out)
    assert before.config["complete"] is True

    def no_training(*a, **k):
        raise AssertionError("resume must not retrain finished runs")

    monkeypatch.setattr("auvgp_env.experiments.table1.train_pair", no_training)
    assert main(["table1", "--yaw-noise", "0", "2e-3", "--seeds", "1", *TINY_ARGS, "--out", str(out),
                 "--resume", "--quiet", "--no-figures"]) == 0
    after = Table1Result.load(out)
    assert after.rows == before.rows
    # Other settings than the saved run: refuse rather than mix two experiments in one table.
    assert main(["table1", "--yaw-noise", "0", "--seeds", "1", *TINY_ARGS[:-2], "--grid", "31", "--out", str(out),
                 "--resume", "--quiet"]) == 2


class _Retrained(Exception):
    """Raised by the stand-in train_pair: resume decided to retrain a run."""


def test_resume_rejects_a_zero_byte_map_and_retrains_that_run(cli_run, tmp_path, monkeypatch, capsys):
    """issue 16 defect 10: ``table1 --resume`` accepted a 0-byte map (a run killed while saving it)."""
    _, src = cli_run
    out = tmp_path / "copy"
    shutil.copytree(src, out)
    broken = out / "maps" / map_filename("ui", 2e-3, 0)
    broken.write_bytes(b"")

    def retrain(*a, **k):
        raise _Retrained

    monkeypatch.setattr("auvgp_env.experiments.table1.train_pair", retrain)
    with pytest.raises(_Retrained):
        main(["table1", "--yaw-noise", "0", "2e-3", "--seeds", "1", *TINY_ARGS, "--out", str(out),
              "--resume", "--quiet", "--no-figures"])
    err = capsys.readouterr().err
    assert "rejecting the saved ui map of yaw 0.002 seed 0" in err and str(broken) in err


def test_precision_fallbacks_are_counted_in_rows_and_config(monkeypatch):
    # train_map itself redoes a float32 run that broke down in float64 and says so in the map's
    # metadata (tested in tests/test_train.py); Table I only has to count it, per map and per table.
    real = maps.train.train_map

    def fallback_for_di(xy, z, cov, config, progress=True):
        m = real(xy, z, cov, config, progress=progress)
        if config.mode == "di":
            m.metadata["precision_fallback"] = "float32 training broke down; retrained in float64"
        return m

    monkeypatch.setattr("auvgp_env.experiments.table1.train_map", fallback_for_di)
    res = table1(yaw_noises=(2e-3,), seeds=1, survey=TINY, grid=30, figures=False, progress=False,
                 train_config=TrainConfig(num_inducing=8, max_steps=3, batch_size=256, dtype="float32"))
    (row,) = res.rows
    assert (row["fallback_di"], row["fallback_ui"]) == (1.0, 0.0)
    assert res.config["n_precision_fallbacks"] == 1


def test_bad_input_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="seeds"):
        table1(seeds=[], survey=TINY, train_config=TrainConfig(num_inducing=8, max_steps=2))
    assert main(["table1", "--seeds", "0", "--out", str(tmp_path)]) == 2
    with pytest.raises(FileNotFoundError, match="table1"):
        Table1Result.load(tmp_path)
