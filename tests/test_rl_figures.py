"""evaluate-agents' figures: the drawing functions on small synthetic traces, and one tiny baselines-only run."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from auvgp_env.experiments.rl_figures import (
    Background,
    RunCurve,
    Traces,
    error_over_time_figure,
    example_tracks_figure,
    learning_curves_figure,
    pad_traces,
    read_learning_curve,
    read_traces,
    write_traces,
)
from maps.figures import save_figure

PNG = b"\x89PNG\r\n\x1a\n"


def _a(values: object) -> np.ndarray:
    """A line's data as a float array (matplotlib types its getters as ArrayLike)."""
    return np.asarray(values, dtype=np.float64)


def _traces() -> Traces:
    """Two policies, three episodes of 4, 3 and 5 steps (NaN-padded to 5); errors chosen per step."""
    err = [[[1.0, 2.0, 3.0, 4.0], [3.0, 4.0, 5.0], [2.0, 3.0, 4.0, 5.0, 6.0]],
           [[0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0, 2.0, 2.0]]]
    gt = [[np.c_[np.arange(len(e)) * 10.0, np.zeros(len(e))] for e in eps] for eps in err]
    est = [[g + [0.0, 5.0] for g in eps] for eps in gt]
    return Traces(["dr", "pf"], [7, 8, 9], pad_traces(err), pad_traces(gt, 2), pad_traces(est, 2))


def test_pad_traces_nan_pads_and_refuses_ragged_policies():
    a = pad_traces([[[1.0], [2.0, 3.0]], [[4.0, 5.0], [6.0]]])
    assert a.shape == (2, 2, 2)
    np.testing.assert_array_equal(a, [[[1, np.nan], [2, 3]], [[4, 5], [6, np.nan]]])
    with pytest.raises(ValueError, match="same episodes"):
        pad_traces([[[1.0]], [[1.0], [2.0]]])
    with pytest.raises(ValueError, match="at least one policy"):
        pad_traces([])


def test_traces_check_shapes_and_round_trip(tmp_path: Path):
    tr = _traces()
    with pytest.raises(ValueError, match="position_error must be"):
        Traces(["a"], [1, 2], np.zeros((1, 3, 4)), np.zeros((1, 3, 4, 2)), np.zeros((1, 3, 4, 2)))
    with pytest.raises(ValueError, match="gt_xy must have shape"):
        Traces(["a"], [1], np.zeros((1, 1, 4)), np.zeros((1, 1, 3, 2)), np.zeros((1, 1, 4, 2)))
    with pytest.raises(ValueError, match="position_error must be"):
        Traces([], [], np.zeros((0, 0, 0)), np.zeros((0, 0, 0, 2)), np.zeros((0, 0, 0, 2)))
    back = read_traces(write_traces(tmp_path / "t.npz", tr))
    assert back.policies == ["dr", "pf"] and back.episode_seeds == [7, 8, 9]
    np.testing.assert_array_equal(back.position_error, tr.position_error)  # NaNs compare equal here
    np.testing.assert_array_equal(back.est_xy, tr.est_xy)


def test_error_over_time_draws_median_and_iqr_over_reached_steps(tmp_path: Path):
    tr = _traces()
    fig = error_over_time_figure(tr)
    ax = fig.axes[0]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert set(lines) == {"dr", "pf"}
    x, y = (_a(v) for v in lines["dr"].get_data())
    np.testing.assert_array_equal(x, [1, 2, 3, 4, 5])
    # step 4: values 4 and 5 (episode 1 ended after 3 steps) -> median 4.5; step 5: episode 2 only -> 6
    np.testing.assert_allclose(y, [2.0, 3.0, 4.0, 4.5, 6.0])
    np.testing.assert_allclose(_a(lines["pf"].get_ydata()), [1.0, 1.0, 1.0, 1.0, 2.0])
    # the dr band's upper edge at step 1: 75th percentile of (1, 3, 2) = 2.5
    band = _a(ax.collections[0].get_paths()[0].vertices)
    assert np.any(np.isclose(band[:, 0], 1.0) & np.isclose(band[:, 1], 2.5))
    p = save_figure(fig, tmp_path / "e.png")
    assert p.read_bytes()[:8] == PNG


def test_example_tracks_draws_the_inputs_over_the_map(tmp_path: Path):
    tr = _traces()
    bg = Background(np.linspace(-50, -40, 12).reshape(3, 4), (-10.0, 50.0, -20.0, 30.0))
    fig = example_tracks_figure(tr, (0, 2), [bg, None])
    ax0, ax1 = fig.axes[0], fig.axes[1]
    lines = {ln.get_label(): ln for ln in ax0.get_lines()}
    # episode 0 has 4 steps: the NaN padding (step 5) is not drawn
    np.testing.assert_allclose(_a(lines["ground truth"].get_xydata()), tr.gt_xy[0, 0, :4])
    np.testing.assert_allclose(_a(lines["pf estimate"].get_xydata()), tr.est_xy[1, 0, :4])
    np.testing.assert_allclose(_a(lines["dead reckoning (dr)"].get_xydata()), tr.est_xy[0, 0, :4])
    assert _a(ax0.get_images()[0].get_array()).shape == (3, 4) and ax0.get_aspect() == 1.0
    assert "no map background" not in ax0.get_title() and "no map background" in ax1.get_title()
    assert len(ax1.get_images()) == 0
    gt1 = _a({ln.get_label(): ln for ln in ax1.get_lines()}["ground truth"].get_xydata())
    assert gt1.shape == (5, 2)  # episode 2 has 5 steps
    assert any("depth" in a.get_ylabel() for a in fig.axes[2:])  # panel 0's colourbar, in metres
    assert save_figure(fig, tmp_path / "t.png").read_bytes()[:8] == PNG
    with pytest.raises(ValueError, match="out of range"):
        example_tracks_figure(tr, (3,))
    with pytest.raises(ValueError, match="at least one episode"):
        example_tracks_figure(tr, ())


def test_example_tracks_with_per_policy_truth_and_without_dr():
    tr = _traces()
    gt = tr.gt_xy.copy()
    gt[1] += 3.0  # the second policy steered elsewhere
    tr2 = Traces(["straight", "pf"], tr.episode_seeds, tr.position_error, gt, tr.est_xy)
    ax = example_tracks_figure(tr2).axes[0]
    labels = [ln.get_label() for ln in ax.get_lines()]
    assert "ground truth" not in labels and "pf true track" in labels and "straight true track" in labels
    assert "no DR track" in ax.get_title() and "differ per policy" in ax.get_title()


def test_learning_curves_seeds_and_mean(tmp_path: Path):
    text = ("kind,timesteps,mean_return,std_return,episodes\nvalidation,32,-10.0,1.0,2\nvalidation,64,-6.0,1.0,2\n"
            "train_env0,,-20.0,,1\ntrain_env0,,-10.0,,1\ntrain_env0,,-30.0,,1\n")
    (tmp_path / "lc.csv").write_text(text)
    c0 = read_learning_curve(tmp_path / "lc.csv", "ppo", 0)
    np.testing.assert_array_equal(c0.timesteps, [32, 64])
    np.testing.assert_array_equal(c0.train_returns[0], [-20, -10, -30])
    c1 = RunCurve("ppo", 1, np.array([32.0, 64.0, 96.0]), np.array([-8.0, -4.0, -2.0]), [np.array([-10.0, -20.0])])
    c2 = RunCurve("sac", 0, np.array([50.0]), np.array([-3.0]))
    fig = learning_curves_figure([c0, c1, c2], smooth=2)
    ax_v, ax_t = fig.axes[:2]
    mean = {ln.get_label(): ln for ln in ax_v.get_lines()}["ppo (mean of 2 seed(s))"]
    np.testing.assert_array_equal(_a(mean.get_xdata()), [32, 64])  # the timesteps both seeds evaluated
    np.testing.assert_allclose(_a(mean.get_ydata()), [-9.0, -5.0])
    tmean = {ln.get_label(): ln for ln in ax_t.get_lines()}["ppo (mean of 2 seed(s))"]
    # moving mean of 2: seed 0 -> (-20, -15, -20), seed 1 -> (-10, -15); mean over the 2 common episodes
    np.testing.assert_allclose(_a(tmean.get_ydata()), [-15.0, -15.0])
    assert "(m)" in ax_v.get_ylabel() and "timesteps" in ax_v.get_xlabel()
    assert save_figure(fig, tmp_path / "lc.png").read_bytes()[:8] == PNG
    with pytest.raises(ValueError, match="at least one run"):
        learning_curves_figure([])
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="not a train-agent learning_curve.csv"):
        read_learning_curve(tmp_path / "bad.csv", "ppo", 0)


def test_tiny_evaluate_writes_figures_and_links(tmp_path: Path):
    from auvgp_env.cli import main

    kw = '{"n_particles": 12, "beams_per_ping": 8, "episode_steps": 20}'
    args = ["evaluate-agents", "--env", "auvgp_env/TerrainLocalization-v1", "--maps", "ui", "--env-kwargs", kw,
            "--n-episodes", "2"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    assert main([*args, "--out", str(tmp_path / "b"), "--no-figures"]) == 0
    a, b = tmp_path / "a", tmp_path / "b"
    for name in ("error_over_time.png", "example_tracks.png"):
        assert (a / name).read_bytes()[:8] == PNG and not (b / name).exists()
        assert f"]({name})" in (a / "report.md").read_text()
    assert not (a / "learning_curves.png").exists()  # baselines only: no runs, no curves
    for name in ("episodes.csv", "summary.csv", "paired.csv"):  # the figures change no table
        assert (a / name).read_text() == (b / name).read_text(), name
    assert (b / "report.md").read_text() in (a / "report.md").read_text()
    assert "Figures" not in (b / "report.md").read_text()
    tr = read_traces(a / "traces.npz")
    assert tr.policies == ["dr", "pf"] and tr.position_error.shape == (2, 2, 20)
    rows = list(csv.DictReader((a / "episodes.csv").open()))
    for r in rows:  # the traces are the episodes the table scored (its 6 significant digits: rtol 1e-5)
        i, e = tr.policies.index(r["policy"]), tr.episode_seeds.index(int(r["episode_seed"]))
        np.testing.assert_allclose(tr.position_error[i, e, -1], float(r["final_error_m"]), rtol=1e-5)
        np.testing.assert_allclose(np.mean(tr.position_error[i, e]), float(r["mean_error_m"]), rtol=1e-5)
    with pytest.raises(ValueError, match="example episodes"):
        from auvgp_env.experiments.rl_evaluate import evaluate_agents

        evaluate_agents([], str(tmp_path / "c"), n_episodes=2, env_id="auvgp_env/TerrainLocalization-v1",
                        maps="ui", example_episodes=(2,))
