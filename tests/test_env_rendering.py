"""Rendering: rgb_array frames (shape, dtype, content), human mode on a headless backend, RecordVideo."""

import gymnasium as gym
import numpy as np
import pytest
from _env_helpers import FAST, IDS

from auvgp_env.envs.assets import get_predictor, get_terrain_cached
from auvgp_env.envs.config import SharedConfig
from auvgp_env.envs.rendering import RENDER_FPS, RENDER_MODES, TrackRenderer


@pytest.mark.parametrize("env_id", IDS)
def test_rgb_array_frames(env_id):
    e = gym.make(env_id, render_mode="rgb_array", **FAST)
    assert e.metadata["render_modes"] == RENDER_MODES and e.metadata["render_fps"] == RENDER_FPS
    e.reset(seed=0)
    f0 = e.render()
    assert f0.dtype == np.uint8 and f0.ndim == 3 and f0.shape[2] == 3 and f0.shape[:2] == (400, 480)
    for _ in range(15):
        e.step(e.action_space.sample() * 0)
    f1 = e.render()
    assert f1.shape == f0.shape
    # The tracks were drawn on top of the same background: some pixels changed, most did not.
    changed = np.mean(np.any(f1 != f0, axis=-1))
    assert 0.0005 < changed < 0.5
    e.close()


def test_background_is_the_map_mean_in_a_bathymetry_colour_map():
    t = get_terrain_cached("default")
    pred, ext = get_predictor(SharedConfig(map_path="oracle"), t)
    r = TrackRenderer(pred, ext, "rgb_array")
    assert r.background.shape == (120, 120)
    # Oracle map: the background is the terrain itself, lower-left node first.
    assert r.background[0, 0] == pytest.approx(t.height(np.array([ext[0]]), np.array([ext[2]]))[0])
    cb = [a for a in r.fig.axes if a is not r.ax]
    assert len(cb) == 1 and "(m)" in cb[0].get_ylabel()
    frame = r.draw(np.array([[100.0, 100], [200, 200]]), None, None, np.random.default_rng(0).uniform(0, 1000, (50, 2)))
    assert frame.dtype == np.uint8
    r.close()
    with pytest.raises(ValueError, match="render_mode"):
        TrackRenderer(pred, ext, "ansi")


def test_human_mode_does_not_crash_headless():
    e = gym.make(IDS[1], render_mode="human", **FAST)
    e.reset(seed=0)
    e.step(e.unwrapped.baseline_action())
    assert e.render() is None
    e.close()


def test_render_without_mode_warns_and_returns_none():
    e = gym.make(IDS[0], **FAST).unwrapped
    e.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert e.render() is None


def test_bad_render_mode():
    with pytest.warns(UserWarning, match="ansi"), pytest.raises(ValueError, match="render_mode"):
        gym.make(IDS[0], render_mode="ansi", **FAST)


def test_frames_collected_through_a_wrapper_stack():
    # What RecordVideo records, without moviepy: RenderCollection gathers every frame of an episode.
    from gymnasium.wrappers import RenderCollection

    e = RenderCollection(gym.make(IDS[2], render_mode="rgb_array", episode_steps=5, **FAST))
    e.reset(seed=0)
    for _ in range(5):
        e.step(np.zeros(1, np.float32))
    frames = e.render()
    assert len(frames) == 6 and all(f.shape == (400, 480, 3) and f.dtype == np.uint8 for f in frames)


def test_record_video(tmp_path):
    # RecordVideo writes with moviepy: in the dev extra, not a run-time dependency.
    from gymnasium.wrappers import RecordVideo

    videos = tmp_path / "videos"  # a fresh folder: RecordVideo warns when it overwrites one
    e = RecordVideo(gym.make(IDS[1], render_mode="rgb_array", episode_steps=10, **FAST), str(videos),
                    episode_trigger=lambda k: True)
    e.reset(seed=0)
    for _ in range(10):
        e.step(e.unwrapped.baseline_action())
    e.close()
    mp4 = list(videos.glob("*.mp4"))
    assert mp4 and mp4[0].stat().st_size > 0
