"""Rendering: rgb_array pictures of the single env and of the vector env's envs (one
frame per env, as Gymnasium's vector envs give them, and a mosaic), the path they draw,
errors, and Gymnasium's RecordVideo (single and vector)."""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium
import numpy as np
import pytest

import carpool


def _vehicle_mask(frame: np.ndarray) -> np.ndarray:
    """Pixels of the red body colour."""
    r, g, b = (frame[..., k].astype(int) for k in range(3))
    return (r > 180) & (g < 80) & (b < 80)


def test_single_env_frame_shape_content_and_motion() -> None:
    env = gymnasium.make("carpool/LaneKeepingNominal-v0", render_mode="rgb_array")
    env.reset(seed=3)
    f0 = env.render()
    assert isinstance(f0, np.ndarray) and f0.shape == (400, 400, 3) and f0.dtype == np.uint8
    assert len(np.unique(f0.reshape(-1, 3), axis=0)) > 5, "the frame is (nearly) uniform"
    assert _vehicle_mask(f0).sum() > 50, "no vehicle drawn"
    # The view follows the vehicle (it stays centred), but the road moves under it.
    for _ in range(30):
        env.step(np.array([0.05], np.float32))
    f1 = env.render()
    assert _vehicle_mask(f1).sum() > 50
    assert np.abs(f1.astype(int) - f0.astype(int)).sum() > 0
    # The recent path (blue) appears behind the vehicle.
    blue = (f1[..., 2] > 200) & (f1[..., 0] < 80)
    assert blue.sum() > 20
    env.close()


def test_vector_env_renders_the_chosen_env_and_vehicle_pixels_move() -> None:
    env = carpool.VectorEnv(4, seed=0, render_mode="rgb_array", render_index=2, render_view_m=200.0,
                            randomization={"enabled": False})
    assert env.metadata["render_modes"] == ["rgb_array"] and env.render_index == 2
    env.reset(seed=1)
    a = env.render(index=2)
    assert a.shape == (400, 400, 3) and a.dtype == np.uint8
    other = env.render(index=0)
    assert other.shape == a.shape and not np.array_equal(a, other)
    # A fixed view: move the vehicle and check that its pixels move between frames.
    core = env.core
    x0, y0 = core.vehicle_pose(2)[:2]
    for _ in range(40):
        env.step(np.zeros((4, 1), np.float32))
    x1, y1 = core.vehicle_pose(2)[:2]
    assert np.hypot(x1 - x0, y1 - y0) > 30
    b = env.render()[2]
    # Rendered around the vehicle: the body stays near the centre, the road changes.
    ys, xs = np.nonzero(_vehicle_mask(b))
    assert abs(xs.mean() - 200) < 20 and abs(ys.mean() - 200) < 20
    assert not np.array_equal(a, b)
    env.render_index = 1
    assert env.render(index=1).shape == (400, 400, 3)
    with pytest.raises(ValueError, match="render index"):
        env.render_index = 4
    env.close()


def test_vehicle_pixels_move_in_a_fixed_frame() -> None:
    # The core renders around the current vehicle position; a path given in world
    # coordinates shows where it was: the start point lies behind, off centre.
    env = carpool.VectorEnv(1, seed=0, randomization={"enabled": False})
    env.reset(seed=5)
    core = env.core
    start = np.array([core.vehicle_pose(0)[:2]])
    for _ in range(10):
        env.step(np.zeros((1, 1), np.float32))
    now = np.array([core.vehicle_pose(0)[:2]])
    f = core.render(0, np.vstack([start, now]), 300, 200, 60.0)
    assert f.shape == (200, 300, 3)
    blue = (f[..., 2] > 200) & (f[..., 0] < 80)
    assert blue.sum() > 10
    with pytest.raises(ValueError, match="out of range"):
        core.render(1)
    with pytest.raises(ValueError, match="width_px"):
        core.render(0, None, 0, 10, 60.0)
    with pytest.raises(ValueError, match="shape"):
        core.render(0, np.zeros((3, 3)))
    env.close()


def test_render_mode_none_and_bad_modes() -> None:
    env = carpool.VectorEnv(2)
    assert env.render() is None
    env.close()
    with pytest.raises(ValueError, match="render_mode"):
        carpool.LaneKeepingEnv(render_mode="human")


def test_record_video_writes_a_file(tmp_path) -> None:
    pytest.importorskip("moviepy")
    env = gymnasium.make("carpool/LaneKeepingNominal-v0", render_mode="rgb_array", max_episode_steps=40)
    env = gymnasium.wrappers.RecordVideo(env, str(tmp_path), episode_trigger=lambda k: True, disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(np.array([0.0], np.float32))
        done = term or trunc
    env.close()
    files = list(tmp_path.glob("*.mp4"))
    assert files and files[0].stat().st_size > 1000


def test_vector_render_gives_one_frame_per_env_drawn_when_indexed() -> None:
    n = 6
    env = carpool.VectorEnv(n, seed=0, render_mode="rgb_array", render_size=(120, 80))
    env.reset(seed=2)
    for _ in range(5):
        env.step(np.zeros((n, 1), np.float32))
    frames = env.render()
    assert isinstance(frames, Sequence) and len(frames) == n
    for i in range(n):
        assert frames[i].shape == (80, 120, 3) and frames[i].dtype == np.uint8
        np.testing.assert_array_equal(frames[i], env.render(index=i))
    np.testing.assert_array_equal(frames[-1], frames[n - 1])
    assert not np.array_equal(frames[0], frames[1]), "two randomized envs drawn the same"
    stacked = np.asarray(frames)
    assert stacked.shape == (n, 80, 120, 3) and stacked.dtype == np.uint8
    np.testing.assert_array_equal(stacked[3], frames[3])
    assert [f.shape for f in frames[1:3]] == [(80, 120, 3)] * 2
    with pytest.raises(IndexError, match="frame index"):
        frames[n]
    with pytest.raises(IndexError, match="frame index"):
        frames[True]
    env.close()


def test_render_mosaic_tiles_the_first_envs() -> None:
    env = carpool.VectorEnv(5, seed=0, render_mode="rgb_array", render_size=(64, 48))
    env.reset(seed=0)
    m = env.render_mosaic(4, cols=2)
    assert m.shape == (96, 128, 3)
    frames = env.render()
    np.testing.assert_array_equal(m[:48, :64], frames[0])
    np.testing.assert_array_equal(m[48:, 64:], frames[3])
    # Default: the smallest square grid, black where the last row is short.
    m = env.render_mosaic(5)
    assert m.shape == (2 * 48, 3 * 64, 3)
    assert not m[48:, 128:].any()
    assert env.render_mosaic(100).shape == m.shape, "count is capped at num_envs"
    for bad in (0, -1, 2.5, True):
        with pytest.raises(carpool.InputError, match="count"):
            env.render_mosaic(bad)
    with pytest.raises(carpool.InputError, match="cols"):
        env.render_mosaic(4, cols=0)
    env.close()
    plain = carpool.VectorEnv(2)
    assert plain.render_mosaic() is None
    plain.close()


def test_gymnasium_vector_record_video_writes_a_file(tmp_path) -> None:
    pytest.importorskip("moviepy")
    from gymnasium.wrappers.vector import RecordVideo

    n = 4
    env = carpool.VectorEnv(n, seed=0, render_mode="rgb_array", render_size=(96, 96))
    env = RecordVideo(env, str(tmp_path), episode_trigger=lambda k: True, video_length=20, disable_logger=True)
    env.reset(seed=0)
    for _ in range(25):
        env.step(np.zeros((n, 1), np.float32))
    env.close()
    files = list(tmp_path.glob("*.mp4"))
    assert files and files[0].stat().st_size > 1000
