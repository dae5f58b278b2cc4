"""MP4 rollout videos: real renders of the env, encoded with imageio-ffmpeg, decoded back."""

from __future__ import annotations

import subprocess
import sys

import imageio
import numpy as np
import pytest

from dexdash.env import make_env
from dexdash.errors import DexdashError
from dexdash.io.video import VideoSink, VideoWriter, episode_video_path, render_frame


@pytest.fixture(scope="module")
def env():
    env = make_env("lift_box", seed=0)
    yield env
    env.close()


def decode(path) -> list[np.ndarray]:
    with imageio.get_reader(path, format="FFMPEG") as reader:
        return [np.asarray(frame) for frame in reader]


def test_cameras_are_side_by_side(env):
    frame = render_frame(env, ("agentview", "top"), height=64, width=96)
    assert frame.shape == (64, 192, 3) and frame.dtype == np.uint8
    alone = env.render(height=64, width=96, camera_name="top")
    np.testing.assert_array_equal(frame[:, 96:], alone)


def test_sink_writes_decodable_video_of_the_expected_size(env, tmp_path):
    paths = [tmp_path / "all.mp4", tmp_path / "one.mp4"]
    writers = [VideoWriter(p, fps=20) for p in paths]
    sink = VideoSink(
        writers, camera_names=("agentview", "top"), height=48, width=64, keep_frames=True
    )
    hold = env.hold_action()
    for step in range(4):
        sink.on_frame(env, step)
        env.step(hold)
    for writer in writers:
        assert writer.n_frames == 4
        writer.close()
        writer.close()  # closing twice is fine
    assert len(sink.frames) == 4
    for path in paths:
        frames = decode(path)
        assert len(frames) == 4
        assert frames[0].shape == (48, 128, 3)
        # Lossy H.264, but close to what was rendered.
        error = np.abs(frames[-1].astype(float) - sink.frames[-1].astype(float)).mean()
        assert error < 12.0
    with imageio.get_reader(paths[0], format="FFMPEG") as reader:
        assert reader.get_meta_data()["fps"] == 20.0


def test_writer_refuses_frames_it_cannot_encode(tmp_path):
    with VideoWriter(tmp_path / "v.mp4", fps=10) as writer:
        writer.append(np.zeros((16, 16, 3), np.uint8))
        with pytest.raises(DexdashError, match=r"frame of shape \(16, 32, 3\) after frames of"):
            writer.append(np.zeros((16, 32, 3), np.uint8))
        with pytest.raises(DexdashError, match="frames must be uint8"):
            writer.append(np.zeros((16, 16, 3), np.float32))
    with pytest.raises(DexdashError, match="writer is closed"):
        writer.append(np.zeros((16, 16, 3), np.uint8))
    assert len(decode(tmp_path / "v.mp4")) == 1


def test_episode_video_names(tmp_path):
    assert episode_video_path(tmp_path, 7) == tmp_path / "episode_0007.mp4"


def test_a_writer_killed_mid_video_leaves_nothing_under_its_name(tmp_path):
    """The video is written under a hidden name and renamed once complete: a process killed
    before it closed its writer leaves no truncated MP4 where the video belongs."""
    path = tmp_path / "episode_0000.mp4"
    code = (
        "import os, sys, numpy as np; from dexdash.io.video import VideoWriter; "
        "w = VideoWriter(sys.argv[1], fps=10); "
        "[w.append(np.zeros((16, 16, 3), np.uint8)) for _ in range(30)]; os._exit(0)"
    )
    subprocess.run([sys.executable, "-c", code, str(path)], check=True, timeout=120)
    assert not path.exists()
    with VideoWriter(path, fps=10) as writer:  # the rerun of the episode
        writer.append(np.zeros((16, 16, 3), np.uint8))
        assert not path.exists()
    assert len(decode(path)) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode_0000.mp4"]
