"""What the policy sees, on the viewer's channel and in its scene: camera images and point
clouds as datagrams (real sockets), a real env's episode published by its feed through
`run_episode`, a real viewer keeping them and drawing the cloud for a real websocket client,
and the replay of a recording with its cloud."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from dexdash.env import make_env
from dexdash.io.hdf5 import DatasetWriter
from dexdash.policy import bind_policy
from dexdash.policy.agents.expert import ExpertAgent
from dexdash.rollout.hooks import EpisodeHook
from dexdash.rollout.runner import run_episode
from dexdash.viz import EpisodeFeed, FrameError, FrameMeta, PoseReceiver
from dexdash.viz.channel import MAX_DATAGRAM_BYTES
from dexdash.viz.observations import (
    MAX_CLOUD_POINTS,
    CloudFrame,
    ImageFrame,
    ObsPublisher,
    decode_obs_frame,
    encode_cloud_frame,
    encode_image_frame,
    vision_keys,
)
from dexdash.viz.view import CLOUD_NODE
from tests.helpers.viser_client import ViserTestClient

VISION_KWARGS = {
    "camera_names": ["agentview"],
    "pointcloud": True,
    "camera_height": 64,
    "camera_width": 64,
}
META = FrameMeta("jobO", 3, "w0", "m" * 16, {"env_name": "lift_box", "env_kwargs": {}})


class CloudClient(ViserTestClient):
    """A viser client that also keeps the point clouds it is sent (name -> points)."""

    def __init__(self, port: int) -> None:
        self.clouds: dict[str, np.ndarray] = {}
        self.cloud_colors: dict[str, np.ndarray] = {}
        super().__init__(port)

    def _apply(self, m: dict) -> None:
        kind = m["type"]
        if kind == "PointCloudMessage":
            self.clouds[m["name"]] = np.asarray(m["props"]["points"], np.float32).reshape(-1, 3)
            self.cloud_colors[m["name"]] = np.asarray(m["props"]["colors"]).reshape(-1, 3)
        elif kind == "SceneNodeUpdateMessage" and m["name"] in self.clouds:
            if "points" in m["updates"]:
                points = np.asarray(m["updates"]["points"], np.float32).reshape(-1, 3)
                self.clouds[m["name"]] = points
        elif kind in ("RemoveSceneNodeMessage", "ResetSceneMessage"):
            if kind == "ResetSceneMessage":
                self.clouds.clear()
            self.clouds.pop(m.get("name", ""), None)
        super()._apply(m)


def _scene_image(height: int, width: int, seed: int = 0) -> np.ndarray:
    """A rendered-looking image: smooth gradients and a few flat boxes."""
    y, x = np.mgrid[0:height, 0:width]
    image = np.stack([x * 255 // max(width - 1, 1), y * 255 // max(height - 1, 1), 0 * x + 90], -1)
    rng = np.random.default_rng(seed)
    for _ in range(4):
        r, c = rng.integers(0, height // 2), rng.integers(0, width // 2)
        image[r : r + height // 4, c : c + width // 4] = rng.integers(0, 255, 3)
    return image.astype(np.uint8)


def test_an_image_round_trips_losslessly_within_one_datagram():
    image = _scene_image(96, 128)
    datagram = encode_image_frame(META.encode(), "agentview_image", image, seq=5, step=17)
    assert datagram is not None and len(datagram) <= MAX_DATAGRAM_BYTES
    frame = decode_obs_frame(datagram)
    assert isinstance(frame, ImageFrame)
    assert (frame.meta, frame.seq, frame.step, frame.key) == (META, 5, 17, "agentview_image")
    assert (frame.source_height, frame.source_width) == (96, 128)
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(frame.png))), image)


def test_an_image_too_large_for_a_datagram_is_halved_until_it_fits():
    noise = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    datagram = encode_image_frame(META.encode(), "wrist_image", noise, seq=0, step=0)
    assert datagram is not None and len(datagram) <= MAX_DATAGRAM_BYTES
    frame = decode_obs_frame(datagram)
    assert isinstance(frame, ImageFrame)
    assert (frame.source_height, frame.source_width) == (480, 640)  # what the policy saw
    shown = np.asarray(Image.open(io.BytesIO(frame.png)))
    assert shown.shape[0] < 480 and shown.shape[0] / shown.shape[1] == 480 / 640
    np.testing.assert_array_equal(shown, noise[:: 480 // shown.shape[0], :: 640 // shown.shape[1]])
    # Meta that fills the datagram leaves no room: the image is skipped, not sent broken.
    huge = FrameMeta("j", 0, "w", "m", {"pad": "x" * (MAX_DATAGRAM_BYTES - 200)}).encode()
    assert encode_image_frame(huge, "wrist_image", noise, seq=0, step=0) is None


def test_a_cloud_is_subsampled_to_fit_and_keeps_world_metres_and_colours():
    rng = np.random.default_rng(1)
    cloud = np.concatenate(
        [rng.uniform(-1.5, 1.5, (5000, 3)), rng.uniform(0, 1, (5000, 3))], axis=1
    ).astype(np.float32)
    datagram = encode_cloud_frame(META.encode(), "pointcloud", cloud, seq=2, step=9)
    assert datagram is not None and len(datagram) <= MAX_DATAGRAM_BYTES
    frame = decode_obs_frame(datagram)
    assert isinstance(frame, CloudFrame)
    assert frame.source_points == 5000 and len(frame.points_world_m) == MAX_CLOUD_POINTS
    taken = np.linspace(0, 4999, MAX_CLOUD_POINTS).astype(int)
    np.testing.assert_allclose(frame.points_world_m, cloud[taken, :3], atol=1e-3)  # float16
    np.testing.assert_allclose(frame.colors_rgb / 255.0, cloud[taken, 3:], atol=0.5 / 255 + 1e-6)


def test_malformed_observation_datagrams_say_what_is_wrong():
    good = encode_cloud_frame(META.encode(), "pointcloud", np.zeros((10, 6)), seq=0, step=0)
    assert good is not None
    with pytest.raises(FrameError, match="should hold 90 bytes"):
        decode_obs_frame(good[:-1])
    with pytest.raises(FrameError, match="not a dexdash observation frame"):
        decode_obs_frame(b"DXV1" + good[4:])
    bad_kind = bytearray(good)
    bad_kind[8] = 7
    with pytest.raises(FrameError, match=r"valid: 1 \(image\), 2 \(pointcloud\)"):
        decode_obs_frame(bytes(bad_kind))


def test_the_publisher_sends_only_vision_keys_at_its_rate_to_a_real_receiver():
    obs = {
        "robot0_eef_pos": np.zeros(6),
        "agentview_image": _scene_image(32, 32),
        "pointcloud": np.zeros((50, 6), np.float32),
    }
    assert vision_keys(obs) == {"agentview_image": "image", "pointcloud": "pointcloud"}
    with PoseReceiver() as receiver:
        publisher = ObsPublisher(receiver.address, max_hz=1.0)
        assert publisher.publish(META, obs, step=0) == 2
        assert publisher.publish(META, obs, step=1) == 0  # within a second: capped
        assert publisher.publish(META, obs, step=2, force=True) == 2
        assert publisher.publish(META, {"robot0_eef_pos": np.zeros(6)}, step=3, force=True) == 0
        got = [receiver.recv(2.0) for _ in range(4)]
        publisher.close()
    assert receiver.malformed == 0
    assert sorted((f.step, f.key) for f in got) == [
        (0, "agentview_image"), (0, "pointcloud"), (2, "agentview_image"), (2, "pointcloud"),
    ]  # fmt: skip


def test_a_vision_episode_reaches_the_viewer_and_its_cloud_the_scene(viewer):
    env = make_env("lift_box", **VISION_KWARGS)
    feed = EpisodeFeed(viewer.channel_address, worker="w0", obs_hz=float("inf"))
    client = CloudClient(viewer.port)
    seen: list[np.ndarray] = []
    drawn: list[np.ndarray] = []

    class Watch(EpisodeHook):
        """Keeps what the policy saw; at step 10 waits until the client draws a cloud."""

        def after_observation(self, env, step, obs):
            seen.append(np.asarray(obs["pointcloud"]).copy())

        def after_step(self, env, step, reward, info):
            if step == 10:
                drawn.append(
                    client.wait_for(
                        lambda c: (
                            [c.clouds.get(CLOUD_NODE)][0:1] if CLOUD_NODE in c.clouds else None
                        ),
                        30,
                    )[0]
                )

    try:
        hook = feed.episode(env, job_id="jobV", episode_index=0)
        policy = bind_policy(ExpertAgent(), env)
        result = run_episode(env, policy, horizon=40, seed=0, hooks=[hook, Watch()])
        assert len(result.trajectory) == 40 and len(seen) == 41
        # The cloud drawn while it ran is one the policy saw (world metres, float16).
        assert any(np.allclose(drawn[0], c[:, :3], atol=2e-3) for c in seen[:12])
        frames = viewer.observations("jobV", 0)
        assert set(frames) == {"agentview_image", "pointcloud"}
        image, cloud = frames["agentview_image"], frames["pointcloud"]
        assert isinstance(image, ImageFrame)
        assert (image.source_height, image.source_width) == (64, 64)
        assert isinstance(cloud, CloudFrame) and cloud.source_points == 1024
        np.testing.assert_allclose(cloud.points_world_m, seen[cloud.step][:, :3], atol=2e-3)
        # The episode ended: its cloud is taken out of the scene.
        client.wait_for(lambda c: CLOUD_NODE not in c.clouds and "(ended)" in c.overlay(), 30)
        assert "cameras: agentview_image" in client.overlay()
        assert feed.obs_publisher is not None and feed.obs_publisher.too_large == 0
    finally:
        client.close()
        feed.close()
        env.close()


def test_a_low_dim_episode_sends_no_observations(viewer):
    env = make_env("lift_box")
    feed = EpisodeFeed(viewer.channel_address, worker="w1")
    hook = feed.episode(env, job_id="jobL", episode_index=0)
    run_episode(env, bind_policy(ExpertAgent(), env), horizon=5, seed=0, hooks=[hook])
    assert feed.obs_publisher is None
    assert viewer.observations("jobL", 0) == {}
    feed.close()
    env.close()


def test_the_replay_shows_the_recorded_cloud_at_the_replayed_step(viewer, runs_dir):
    env = make_env("lift_box", **VISION_KWARGS)
    result = run_episode(env, bind_policy(ExpertAgent(), env), horizon=30, seed=4, record_obs=True)
    path = runs_dir / "jobR" / "episodes" / "episode_0000.hdf5"
    path.parent.mkdir(parents=True)
    with DatasetWriter(path, env_args=env.serialize()) as writer:
        writer.write_episode(0, result.trajectory.to_episode_data(result.stats.hdf5_attrs()))
    clouds = result.trajectory.obs["pointcloud"]
    env.close()
    client = CloudClient(viewer.port)
    try:
        viewer.show("jobR", 0)
        # The replay plays from the first state to the last (30 states at 20 a second).
        client.wait_for(lambda c: CLOUD_NODE in c.clouds and "Replay" in c.overlay(), 60)
        client.wait_for(lambda c: "step 29 of 30" in c.overlay(), 60)
        np.testing.assert_allclose(client.clouds[CLOUD_NODE], clouds[29][:, :3], atol=2e-3)
        assert "point cloud (recorded): 1024 points" in client.overlay()
    finally:
        client.close()
