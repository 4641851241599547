"""Tests of auvgp_env.experiments.table2 (Table II): tiny runs training their own maps and reusing a table1 folder."""

import argparse
import csv
import io
import json
import math

import numpy as np
import pytest

from agents.pf_agent import PFSettings
from agents.resampling import resampler_names
from auvgp_env.cli import main
from auvgp_env.experiments.survey import SurveyOptions
from auvgp_env.experiments.table1 import map_filename
from auvgp_env.experiments.table1_result import Table1Result
from auvgp_env.experiments.table2 import (
    INIT_ERRORS,
    METHODS,
    StartError,
    Table2Result,
    add_cli_arguments,
    table2,
    transect_geometry,
)
from maps.predictor import predictor_names
from maps.train import TrainConfig

TINY = SurveyOptions(terrain_size_m=(300.0, 300.0), terrain_resolution_m=4.0, n_beams=8)
TINY_TRAIN = TrainConfig(num_inducing=16, batch_size=256, max_steps=30, dtype="float32")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("table2")
    res = table2(survey=TINY, train_config=TINY_TRAIN, map_seeds=1, pf_seeds=2, length_m=500.0,
                 settings=PFSettings(particles=30, beams_per_ping=8, raster_resolution=2.0),
                 tune_measurement_noise=(0.5, 1.0), out_dir=out, progress=False)
    return res, out


def test_table_layout_finite_numbers_and_files(trained):
    res, out = trained
    for name in ("table2.md", "table2.csv", "table2.json"):
        assert (out / name).stat().st_size > 0
    assert (out / "trajectory.png").stat().st_size > 10_000
    for kind in ("di", "ui"):
        assert (out / "maps" / map_filename(kind, 1e-3, 0)).exists()
    rows = list(csv.DictReader(io.StringIO((out / "table2.csv").read_text())))
    assert [r["method"] for r in rows] == list(METHODS)
    for r in rows:
        assert r["n_runs"] == "2"  # 1 map pair x 2 filter seeds (the true-seabed PF: once per filter seed)
        for k in ("rmse_xyz_m_mean", "rmse_xyz_m_ci95", "rmse_heading_rad_mean", "rmse_heading_rad_ci95"):
            assert math.isfinite(float(r[k])), k
        assert float(r["rmse_heading_deg_mean"]) == pytest.approx(math.degrees(float(r["rmse_heading_rad_mean"])), rel=1e-5)
    md = (out / "table2.md").read_text()
    assert "| AUV localization | RMSE_xyz (m) | RMSE_θ (rad) |" in md
    for m in METHODS:
        assert f"| {m} |" in md


def test_runs_are_paired_and_scored(trained):
    res, _ = trained
    assert len(res.runs) == 2 * len(METHODS)
    oracle = [r for r in res.runs if r["method"] == "PF on true seabed"]
    assert len(oracle) == 2 and all(r["map_seed"] == -1 for r in oracle)
    # With the exact seabed the filter must beat dead reckoning from the 20 m offset start.
    assert np.mean([r["rmse_xyz"] for r in oracle]) < np.mean([r["rmse_xyz"] for r in res.runs if r["method"] == "DR"])
    dr = [r for r in res.runs if r["method"] == "DR"]
    # DR starts 20 m from the truth and never corrects: its RMSE is ~20 m (drift over a ~170 m
    # line at 1e-3 rad/s adds well under a metre).
    for r in dr:
        assert 18.0 < r["rmse_xyz"] < 23.0
    true_start = [r for r in res.runs if r["method"] == "DR (true start)"]
    assert all(r["rmse_xyz"] < 5.0 for r in true_start)
    m, h = res.paired_difference("rmse_xyz")
    di = {r["pf_seed"]: r["rmse_xyz"] for r in res.runs if r["method"] == "DI SVGP-PF"}
    ui = {r["pf_seed"]: r["rmse_xyz"] for r in res.runs if r["method"] == "UI SVGP-PF"}
    assert m == pytest.approx(np.mean([ui[s] - di[s] for s in di]), rel=1e-12)
    # Tuning picked one of the candidates, the one with the lowest tuning RMSE, for both maps.
    assert set(res.tuning) == {"0.5", "1"}
    assert res.settings.measurement_noise_std == float(min(res.tuning, key=res.tuning.get))
    assert res.config["transect"]["length_m"] < 500.0  # capped to the tiny centre's diagonal


def test_reuse_of_a_table1_folder_gives_the_same_table(trained, tmp_path):
    res, out = trained
    # A table1 folder holding exactly these maps: table2 --from must reproduce the numbers.
    t1 = Table1Result([], [1e-3], {"survey": TINY.to_dict(), "centre_extent": res.config["centre_extent"]})
    t1.save(out)
    rc = main(["table2", "--from", str(out), "--seeds", "1", "--pf-seeds", "2", "--particles", "30",
               "--pf-beams", "8", "--raster-resolution", "2", "--measurement-noise",
               f"{res.settings.measurement_noise_std:g}", "--likelihoods", "correlated", "--out", str(tmp_path),
               "--quiet", "--no-figures"])
    assert rc == 0
    again = json.loads((tmp_path / "table2.json").read_text())["runs"]
    # The CLI run has the correlated rows only (its one --measurement-noise is the correlated tuning's).
    want = [{k: v for k, v in r.items() if not k.startswith("_")} for r in res.runs if "paper" not in r["method"]]
    assert len(again) == len(want)
    for a, b in zip(again, want):
        assert a["method"] == b["method"]
        # Same maps, transects and seeds: identical up to the raster rebuild (float round-off).
        assert a["rmse_xyz"] == pytest.approx(b["rmse_xyz"], rel=1e-9, abs=1e-9)


def test_reuse_of_a_table2_folder_gives_the_same_table(trained, tmp_path):
    """A table2 run that trained its maps is itself a source: --from reads its table2.json and maps/."""
    from auvgp_env.experiments.table2 import source_config

    res, out = trained
    src = tmp_path / "src"
    src.mkdir()
    (src / "maps").symlink_to(out / "maps")
    res.save(src)  # table2.json only: no table1.json in this folder
    cfg, file = source_config(src)
    assert cfg["centre_extent"] == res.config["centre_extent"] and file == src / "table2.json"
    st = PFSettings(particles=30, beams_per_ping=8, raster_resolution=2.0,
                    measurement_noise_std=res.settings.measurement_noise_std)
    again = table2(from_dir=src, map_seeds=1, pf_seeds=2, settings=st, likelihoods=("correlated",),
                   out_dir=tmp_path / "again", figures=False, progress=False)
    want = [r for r in res.runs if "paper" not in r["method"]]
    assert [r["method"] for r in again.runs] == [r["method"] for r in want]
    for a, b in zip(again.runs, want):
        assert a["rmse_xyz"] == pytest.approx(b["rmse_xyz"], rel=1e-9, abs=1e-9)  # same maps, transects, seeds
    # Its table files are this run's inputs: writing the new table over them is refused.
    with pytest.raises(ValueError, match="the folder the maps are read from"):
        table2(from_dir=src, map_seeds=1, pf_seeds=1, settings=st, out_dir=src, progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="neither table1.json nor table2.json"):
        table2(from_dir=tmp_path / "empty", map_seeds=1, pf_seeds=1, progress=False)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "table2.json").write_text('{"config": {"survey": null}}')
    with pytest.raises(ValueError, match="not a table2 result"):
        table2(from_dir=tmp_path / "bad", map_seeds=1, pf_seeds=1, progress=False)


def test_joint_tuning_picks_the_best_combination_for_both_maps(trained, tmp_path):
    res, out = trained
    Table1Result([], [1e-3], {"survey": TINY.to_dict(), "centre_extent": res.config["centre_extent"]}).save(out)
    r2 = table2(from_dir=out, map_seeds=1, pf_seeds=1, settings=PFSettings(particles=20, beams_per_ping=8,
                raster_resolution=2.0), tune_measurement_noise=(1.0,), tune_yaw_noise=(0.002, 0.01),
                tune_xy_noise=(0.1, 0.3), out_dir=tmp_path, figures=False, progress=False)
    assert len(r2.tuning) == 4  # 1 x 2 x 2 grid
    cover = r2.config["tuning_by_likelihood"]["correlated"]["coverage95"]
    ok = [k for k in r2.tuning if cover[k] >= 0.8]
    # The lowest RMSE among the candidates that are consistent enough, else the most consistent one.
    best = min(ok, key=r2.tuning.get) if ok else max(cover, key=cover.get)
    st = r2.settings
    assert best == f"sqrt_Qz=1 m, yaw={st.yaw_noise:g} rad/sqrt(s), xy={st.xy_noise:g} m/sqrt(s)"
    assert json.loads((tmp_path / "table2.json").read_text())["settings"]["yaw_noise"] == st.yaw_noise


def test_map_error_scale_is_tuned_per_kind_and_applied_to_the_correlated_rows(trained, tmp_path):
    res, out = trained
    Table1Result([], [1e-3], {"survey": TINY.to_dict(), "centre_extent": res.config["centre_extent"]}).save(out)
    kw = dict(from_dir=out, map_seeds=1, pf_seeds=1, settings=PFSettings(particles=20, beams_per_ping=8,
              raster_resolution=2.0), likelihoods=("correlated",), figures=False, progress=False)
    r = table2(tune_map_error_scale=(1.0, 8.0), out_dir=tmp_path / "a", **kw)
    scores = r.config["tuning_by_likelihood"]["correlated"]["map_error_scale"]
    for kind in ("DI", "UI"):
        by_k = scores[kind]
        assert set(by_k) == {"1", "8"}
        ok = [k for k, sc in by_k.items() if sc["coverage95"] >= 0.8]
        best = min(ok, key=lambda k: by_k[k]["rmse_xyz"]) if ok else max(by_k, key=lambda k: by_k[k]["coverage95"])
        assert r.config["map_error_scale"][kind] == float(best)
    assert r.config["max_tuning_coverage"] is None
    # The "band" rule sees the same tuning scores (same transects) and picks by them.
    from auvgp_env.experiments.table2 import _pick_candidate
    rb = table2(tune_map_error_scale=(1.0, 8.0), map_error_scale_rule="band", out_dir=tmp_path / "band", **kw)
    assert rb.config["tuning_by_likelihood"]["correlated"]["map_error_scale"] == scores
    assert rb.config["map_error_scale"] == {kind: float(_pick_candidate(scores[kind], "band")[0]) for kind in scores}
    assert rb.config["max_tuning_coverage"] == 0.99
    # The chosen scale is the one the table's rows fly with: a table with that single candidate
    # gives the same runs (the tuning transects are separate from the evaluation ones).
    fixed = table2(tune_map_error_scale=(r.config["map_error_scale"]["UI"],), out_dir=tmp_path / "b", **kw)
    ui = [x["rmse_xyz"] for x in r.runs if x["method"] == "UI SVGP-PF"]
    assert ui == [x["rmse_xyz"] for x in fixed.runs if x["method"] == "UI SVGP-PF"]
    # A larger map error makes the filter trust the map less: its cloud cannot be narrower.
    at = {float(k): table2(tune_map_error_scale=(float(k),), out_dir=tmp_path / f"k{k}", **kw) for k in ("1", "8")}
    cov = {k: np.mean([x["coverage95"] for x in t.runs if x["method"].endswith("SVGP-PF")]) for k, t in at.items()}
    assert cov[8.0] >= cov[1.0] - 0.05  # 5 %: two 1-seed runs of a 20-particle filter (resampling noise)
    with pytest.raises(ValueError, match="map error scale"):
        table2(tune_map_error_scale=(0.0,), out_dir=tmp_path / "c", **kw)


def test_calibration_on_the_centre_lines_adds_them_to_the_calibration_only(trained, tmp_path):
    """calibrate_on_centre: the survey's centre beams join the held-out lines in the calibration;
    the maps train on the same beams as without it, and the table records and says it."""
    from auvgp_env.experiments.calibrated_maps import heldout_beams
    from auvgp_env.experiments.survey import build_terrain, simulate_survey_data

    data = simulate_survey_data(build_terrain(TINY), 1e-3, 0, TINY)
    ring, lines = heldout_beams(data)
    both, lines2 = heldout_beams(data, centre=True)
    np.testing.assert_array_equal(both, ring | ~data.train)
    np.testing.assert_array_equal(lines, lines2)
    assert (~data.train).sum() > 0 and not (ring & ~data.train).any()
    np.testing.assert_array_equal(data.train & ~both, data.train & ~ring)  # the training beams are unchanged
    res0, _ = trained
    res = table2(survey=TINY, train_config=TINY_TRAIN, map_seeds=1, pf_seeds=1, length_m=500.0,
                 settings=PFSettings(particles=30, beams_per_ping=8, raster_resolution=2.0), likelihoods=("correlated",),
                 calibrate_on_centre=True, out_dir=tmp_path, figures=False, progress=False)
    assert res.config["calibrate_on_centre"] is True and res0.config["calibrate_on_centre"] is False
    for kind in ("di", "ui"):
        rep, rep0 = res.config["calibration"]["0"][kind]["report"], res0.config["calibration"]["0"][kind]["report"]
        assert rep["n_centre_beams"] == int((~data.train).sum()) and rep0["n_centre_beams"] == 0
        assert rep["n_heldout_beams"] == rep0["n_heldout_beams"] + rep["n_centre_beams"]
    assert "calibrated on their held-out survey lines and on the survey's centre lines" in res.to_markdown()
    for bad in ({"from_dir": tmp_path}, {"calibrate": False}):
        with pytest.raises(ValueError, match="calibrate_on_centre"):
            table2(calibrate_on_centre=True, map_seeds=1, pf_seeds=1, progress=False, **bad)


def test_prior_start_draws_each_seed_its_own_error_from_the_cloud_and_pairs_dr_with_the_filters(trained, tmp_path):
    """init_error="prior": each filter seed starts from an x, y error drawn from the filter's initial
    cloud (init_std), the same for DR and every filter of that seed; "offset" keeps the paper's 20 m."""
    from auvgp_env.experiments.survey import build_terrain
    from auvgp_env.experiments.table2 import simulate_transects

    res0, _ = trained
    st = PFSettings(particles=30, beams_per_ping=8, raster_resolution=2.0, init_std=6.0)
    res = table2(survey=TINY, train_config=TINY_TRAIN, map_seeds=1, pf_seeds=2, length_m=500.0, settings=st,
                 likelihoods=("correlated",), init_error="prior", out_dir=tmp_path, figures=False, progress=False)
    assert res.config["init_error"] == "prior" and res.config["init_error_std_m"] == 6.0
    assert res0.config["init_error"] == "offset" and res0.config["init_error_std_m"] is None
    assert "drawn from the filter's initial cloud (std 6 m" in res.to_markdown()
    # The draws themselves: seeded by the filter seed alone, x and y only, different per seed.
    centre = res.config["centre_extent"]
    ms = simulate_transects(build_terrain(TINY), centre, TINY, [0, 1], 500.0, 1e-3)
    start = StartError("prior", 20.0, 6.0)
    p0, p1 = start.initial_pose(ms[0], 0), start.initial_pose(ms[1], 1)
    assert p0 is not None and p1 is not None
    np.testing.assert_array_equal(p0, start.initial_pose(ms[0], 0))  # deterministic under the seed
    e0, e1 = p0[:2] - ms[0].poses_gt[0, :2], p1[:2] - ms[1].poses_gt[0, :2]
    assert not np.allclose(e0, e1) and 0 < np.hypot(*e0) < 6 * 6.0  # a 6-sigma bound on a 2-D normal draw
    np.testing.assert_array_equal(p0[2:], ms[0].poses_gt[0, 2:])
    assert StartError("offset").initial_pose(ms[0], 0) is None  # run_localization's own 20 m draw
    # DR's first estimate is the drawn start, so its error at the first ping is that draw's (m; DR
    # integrates one ping of odometry, so the first error moves by at most a few cm).
    for seed, e in ((0, e0), (1, e1)):
        dr = [r for r in res.runs if r["method"] == "DR" and r["pf_seed"] == seed][0]["_res"]
        assert dr.position_error[0] == pytest.approx(np.hypot(*e), abs=0.1)
        pf = [r for r in res.runs if r["method"] == "UI SVGP-PF" and r["pf_seed"] == seed][0]["_res"]
        np.testing.assert_array_equal(pf.initial_pose, dr.initial_pose)
    assert set(INIT_ERRORS) == {"offset", "prior"}
    with pytest.raises(ValueError, match="init_error must be one of"):
        table2(init_error="uniform", progress=False)
    with pytest.raises(ValueError, match="x and y stds differ"):
        table2(init_error="prior", settings=PFSettings(initial_std=(15.0, 5.0, 0.1, 0.0, 0.0, 0.05)), progress=False)
    with pytest.raises(ValueError, match="std_m"):
        StartError("prior", 20.0, -1.0)


def test_scale_rules_pick_by_rmse_or_by_coverage_nearest_the_target():
    from auvgp_env.experiments.table2 import _pick_candidate

    by_k = {"1": {"rmse_xyz": 14.0, "coverage95": 0.71}, "2": {"rmse_xyz": 14.5, "coverage95": 0.93},
            "4": {"rmse_xyz": 13.9, "coverage95": 1.00}, "8": {"rmse_xyz": 15.0, "coverage95": 0.97}}
    assert _pick_candidate(by_k, "rmse") == ("4", True)  # lowest RMSE among coverage >= 0.8 ("1" is excluded)
    assert _pick_candidate(by_k, "coverage") == ("2", True)  # 0.93 and 0.97 both 0.02 away: the lower RMSE
    # The distances are compared at the reported 0.01: 0.90 and 1.00 tie, and the RMSE decides.
    tie = {"8": {"rmse_xyz": 22.1, "coverage95": 0.90}, "16": {"rmse_xyz": 19.9, "coverage95": 1.00}}
    assert _pick_candidate(tie, "coverage") == ("16", True)
    low = {"1": {"rmse_xyz": 9.0, "coverage95": 0.4}, "2": {"rmse_xyz": 12.0, "coverage95": 0.6}}
    assert _pick_candidate(low, "coverage") == ("2", False)  # none reaches 0.8: the most consistent one
    assert _pick_candidate(low, "band") == ("2", False)
    # "band": "4" has the lowest RMSE but covers 1.00 (> 0.99), so the next lowest inside [0.8, 0.99].
    assert _pick_candidate(by_k, "band") == ("2", True)
    # The sand-wave UI tuning of docs/results.md: K = 16 (1.00) is outside, K = 8 (0.967) is the pick.
    sand_ui = {"4": {"rmse_xyz": 20.51, "coverage95": 0.944}, "8": {"rmse_xyz": 19.84, "coverage95": 0.967},
               "16": {"rmse_xyz": 18.88, "coverage95": 1.0}}
    assert _pick_candidate(sand_ui, "band") == ("8", True)
    assert _pick_candidate(sand_ui, "rmse") == ("16", True)
    # None at or below 0.99 (all at 1.00): the "rmse" choice, not the most consistent or an error.
    high = {"8": {"rmse_xyz": 16.0, "coverage95": 1.0}, "16": {"rmse_xyz": 15.0, "coverage95": 1.0}}
    assert _pick_candidate(high, "band") == ("16", True)
    with pytest.raises(ValueError, match="rule"):
        _pick_candidate(by_k, "nees")
    with pytest.raises(ValueError, match="map_error_scale_rule"):
        table2(map_error_scale_rule="best", progress=False)


def test_transect_geometry_centred_on_the_centre_and_capped():
    start, heading, length = transect_geometry((100.0, 500.0, 200.0, 600.0), 500.0)
    end = start + length * np.array([np.cos(heading), np.sin(heading)])
    np.testing.assert_allclose(0.5 * (start + end), [300.0, 400.0], atol=1e-9)
    assert length == 500.0 and heading == pytest.approx(np.pi / 4)
    _, _, short = transect_geometry((0.0, 100.0, 0.0, 100.0), 500.0)
    assert short == pytest.approx(0.9 * np.hypot(100.0, 100.0))
    with pytest.raises(ValueError, match="centre extent"):
        transect_geometry((0.0, 0.0, 0.0, 1.0), 10.0)


def test_bad_input_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="predictor"):
        PFSettings(predictor="gpu").validate()
    assert main(["table2", "--from", str(tmp_path / "nope"), "--out", str(tmp_path)]) == 2
    assert main(["table2", "--pf-seeds", "0", "--out", str(tmp_path)]) == 2
    # A bad map error scale is refused before any map is trained (the survey would take minutes).
    assert main(["table2", "--tune-map-error-scale", "1", "-2", "--out", str(tmp_path / "k")]) == 2
    with pytest.raises(FileNotFoundError, match="no DI map"):
        Table1Result([], [1e-3], {"survey": TINY.to_dict(), "centre_extent": [0, 1, 0, 1]}).save(tmp_path)
        table2(from_dir=tmp_path, map_seeds=1, pf_seeds=1, progress=False)


def test_markdown_of_known_runs():
    runs = [{"map_seed": 0, "pf_seed": s, "method": m, "rmse_xyz": v + s, "rmse_heading": 0.01, "final_error": 1.0}
            for s in range(2) for m, v in zip(METHODS, (20.0, 1.0, 30.0, 25.0, 10.0, 8.0, 0.5))]
    res = Table2Result(runs, PFSettings())
    assert res.stats("UI SVGP-PF", "rmse_xyz")[0] == pytest.approx(8.5)
    assert res.paired_difference() == (pytest.approx(-2.0), 0.0)
    assert "| UI SVGP-PF | 8.500 ± 6.353 |" in res.to_markdown()  # t_{0.975,1} * 0.7071 / sqrt(2) = 6.353
    assert "over 1 map(s) × 2 filter seed(s)" in res.to_markdown()
    res.runs += [{"map_seed": -1, "pf_seed": 0, "method": "PF on true seabed", "rmse_xyz": 1.0, "rmse_heading": 0.0,
                  "final_error": 1.0}]
    assert "over 1 map(s) × 2 filter seed(s)" in res.to_markdown()  # the true-seabed runs are no map
    # No covariances in these runs: the consistency columns say n/a, the paired rows use the pairs.
    assert "| n/a | n/a |" in res.to_markdown()
    assert res.paired_difference("rmse_xyz", "UI SVGP-PF", "DR") == (pytest.approx(-12.0), 0.0)
    assert "Paired UI SVGP-PF − DR: RMSE_xyz -12.000" in res.to_markdown()
    # The map error scale line names the rule that picked it.
    res.config = {"map_error_scale": {"DI": 1.0, "UI": 8.0}, "map_error_scale_rule": "band"}
    assert "DI 1, UI 8 (tuned per map kind on the tuning seeds, the lowest RMSE with coverage in [0.8, 0.99]" \
        in res.to_markdown()
    res.config["map_error_scale_rule"] = "rmse"
    assert "DI 1, UI 8 (tuned per map kind on the tuning seeds; the paper PF rows" in res.to_markdown()



def test_cli_choices_come_from_the_registries():
    parser = argparse.ArgumentParser()
    add_cli_arguments(parser)
    for name in predictor_names():
        assert parser.parse_args(["--out", "x", "--predictor", name]).predictor == name
    for name in resampler_names():
        assert parser.parse_args(["--out", "x", "--resampler", name]).resampler == name
    assert parser.parse_args(["--out", "x"]).resampler == PFSettings().resampler
    for name in INIT_ERRORS:
        assert parser.parse_args(["--out", "x", "--init-error", name]).init_error == name
    assert parser.parse_args(["--out", "x"]).init_error == "offset"  # the paper's protocol by default
    for flag in ("--predictor", "--resampler", "--init-error"):
        with pytest.raises(SystemExit):
            parser.parse_args(["--out", "x", flag, "nope"])
