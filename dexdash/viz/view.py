"""`ClientView`: what one browser sees: its own scene, episode choice, replay controls, overlay.

Every element is created on the `viser.ClientHandle`, so it exists for that browser only:
one browser choosing an episode, pausing or scrubbing never changes what another sees.
`mjviser.ViserMujocoScene` takes anything with viser's `scene` / `gui` / `atomic()` /
`flush()` API; given the client handle, its batched mesh handles (one per body geometry,
created once per model) are this client's, and each frame only moves them.
"""

from __future__ import annotations

import copy
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import mujoco
import numpy as np
import viser
from mjviser import ViserMujocoScene

from dexdash.viz.channel import EpisodeKey
from dexdash.viz.models import ViewModel, quat_to_mat
from dexdash.viz.recordings import Recording

__all__ = ["FOLLOW_LABEL", "SPEEDS", "ClientView", "EpisodeAlias", "Target", "episode_title"]

FOLLOW_LABEL = "Follow: newest / dashboard"
CLOUD_NODE = "/dexdash/pointcloud"  # the policy's point cloud, in the world frame
CLOUD_POINT_SIZE_M = 0.006
SPEEDS = {"0.25x": 0.25, "0.5x": 0.5, "1x": 1.0, "2x": 2.0, "4x": 4.0}
_CAMERA = "agentview"  # the first view of a scene, when its model has this camera


@dataclass(frozen=True)
class Target:
    """An episode to show: `live` (its newest frames) or `replay` (its recorded states)."""

    kind: Literal["live", "replay"]
    key: EpisodeKey

    @property
    def label(self) -> str:
        return self.titled(None)

    def titled(self, alias: EpisodeAlias | None) -> str:
        """The label, the episode named by `alias` when it has a name for it."""
        named = None if alias is None else alias(self.key.job_id, self.key.episode_index)
        return f"{self.kind} · {named or f'{self.key.job_id} · episode {self.key.episode_index}'}"


# What a viewer may call an episode (job id, index) instead of by its job (None: by its job).
EpisodeAlias = Callable[[str, int], "str | None"]


def episode_title(key: EpisodeKey, alias: EpisodeAlias | None) -> str:
    """The overlay's name of an episode: ``job `<id>` · episode <k>``, or `alias`'s."""
    named = None if alias is None else alias(key.job_id, key.episode_index)
    return named or f"job `{key.job_id}` · episode {key.episode_index}"


class ClientView:
    """One browser's view state and GUI. The viewer's thread calls `draw`, `set_overlay`,
    `set_options` and `replay_index`; the GUI callbacks (viser's threads) only change the
    choice and the playback state, under `lock`."""

    def __init__(self, client: viser.ClientHandle) -> None:
        self.client = client
        self.lock = threading.Lock()
        # What this browser chose (None: follow the viewer's default).
        self.selection: Target | None = None
        self.shown: Target | None = None  # what was drawn last
        self.drawn: tuple[object, ...] | None = None  # identity of the last frame drawn
        self.drawn_at_s = -math.inf  # when (monotonic seconds)
        self.options_version: object = None
        self._targets: dict[str, Target | None] = {FOLLOW_LABEL: None}
        self._scene: ViserMujocoScene | None = None
        self._scene_model_id: str | None = None
        self._mocap_bodies = np.zeros(0, dtype=np.int64)
        self._camera_set = False
        self._overlay_text = ""
        self._cloud: Any = None  # viser's PointCloudHandle of the shown cloud
        self._cloud_identity: object = None
        # Replay playback, in stored states (control steps).
        self.playing = True
        self.speed = 1.0
        self.position = 0.0
        self._played_at_s: float | None = None
        self._n_states = 0
        self._seek_to: int | None = None
        self.replay_of: Recording | None = None

        gui = client.gui
        # viser types the handles' `value` as read-only; it is set at run time (Any here).
        self.overlay: Any = gui.add_markdown("_Waiting for an episode to run..._")
        self.episode_dropdown: Any = gui.add_dropdown(
            "Episode", (FOLLOW_LABEL,), initial_value=FOLLOW_LABEL
        )
        self.replay_folder = gui.add_folder("Replay", visible=False)
        with self.replay_folder:
            self.play_button = gui.add_button("Pause")
            self.speed_dropdown: Any = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value="1x")
            self.step_slider: Any = gui.add_slider("Step", min=0, max=1, step=1, initial_value=0)
        self.episode_dropdown.on_update(self._on_choose)
        self.play_button.on_click(self._on_play)
        self.speed_dropdown.on_update(self._on_speed)
        self.step_slider.on_update(self._on_seek)

    # -- GUI callbacks (only events a browser caused; the viewer's own updates have no client)

    def _on_choose(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return
        with self.lock:
            self.selection = self._targets.get(self.episode_dropdown.value)

    def _on_play(self, event: viser.GuiEvent) -> None:
        with self.lock:
            if not self.playing and self.position >= self._n_states - 1:
                self.position = 0.0  # play again from the start
            self.playing = not self.playing
            self._played_at_s = None
        self.play_button.label = "Pause" if self.playing else "Play"

    def _on_speed(self, event: viser.GuiEvent) -> None:
        with self.lock:
            self.speed = SPEEDS.get(self.speed_dropdown.value, 1.0)

    def _on_seek(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return
        with self.lock:
            self._seek_to = int(self.step_slider.value)

    # -- called by the viewer's thread

    def set_options(self, entries: Sequence[tuple[Target, str]], version: object) -> None:
        """Offer `(target, label)` entries in the episode dropdown; the current choice stays
        listed and selected, whatever happened to it meanwhile."""
        with self.lock:
            chosen = self.selection
        mapping: dict[str, Target | None] = {FOLLOW_LABEL: None}
        chosen_label = FOLLOW_LABEL
        for target, label in entries:
            mapping[label] = target
            if target == chosen:
                chosen_label = label
        if chosen is not None and chosen_label == FOLLOW_LABEL:
            chosen_label = chosen.label
            mapping[chosen_label] = chosen
        labels = tuple(mapping)
        if labels != tuple(self.episode_dropdown.options):
            self._targets = mapping
            self.episode_dropdown.options = labels
            self.episode_dropdown.value = chosen_label  # a relabelled choice stays selected
        self.options_version = version

    def start_replay(self, recording: Recording) -> None:
        """A new recording is shown: play it from its first state."""
        self.replay_of = recording
        with self.lock:
            self._n_states = len(recording)
            self.position = 0.0
            self.playing = True
            self._played_at_s = None
            self._seek_to = None
        self.play_button.label = "Pause"
        self.step_slider.max = max(1, self._n_states - 1)
        self.step_slider.value = 0
        self.replay_folder.visible = True

    def stop_replay(self) -> None:
        self.replay_of = None
        self.replay_folder.visible = False

    def replay_index(self, now_s: float, states_per_s: float) -> int:
        """The stored state to show now, advancing playback by the time since the last call."""
        with self.lock:
            last = self._n_states - 1
            if self._seek_to is not None:
                self.position = float(min(max(self._seek_to, 0), last))
                self._seek_to = None
                self._played_at_s = None
            if self.playing:
                if self._played_at_s is not None:
                    self.position += (now_s - self._played_at_s) * states_per_s * self.speed
                self._played_at_s = now_s
                if self.position >= last:
                    self.position = float(last)
                    self.playing = False
            index = math.floor(self.position)
            finished = not self.playing and index == last
        if finished and self.play_button.label != "Play":
            self.play_button.label = "Play"
        self.step_slider.value = index
        return index

    def set_overlay(self, text: str) -> None:
        if text != self._overlay_text:
            self._overlay_text = text
            self.overlay.content = text

    def show_cloud(self, identity: object, points_world_m: np.ndarray, rgb: np.ndarray) -> None:
        """Show a point cloud (world frame, metres; uint8 colours); `identity` names it, so
        that the same cloud is sent once."""
        if identity == self._cloud_identity and self._cloud is not None:
            return
        if len(points_world_m) == 0:
            self.hide_cloud()
            return
        if self._cloud is None:
            self._cloud = self.client.scene.add_point_cloud(
                CLOUD_NODE,
                points=points_world_m,
                colors=rgb,
                point_size=CLOUD_POINT_SIZE_M,
                point_shape="circle",
                point_shading="flat",
            )
        else:
            self._cloud.points = points_world_m
            self._cloud.colors = rgb
        self._cloud_identity = identity

    def hide_cloud(self) -> None:
        if self._cloud is not None:
            self._cloud.remove()
        self._cloud = None
        self._cloud_identity = None

    def draw(self, view_model: ViewModel, pos_world_m: np.ndarray, quat_wxyz: np.ndarray) -> None:
        """Move this browser's bodies to the given poses (building the scene on a new model)."""
        model = view_model.model
        if pos_world_m.shape[0] != model.nbody:
            raise ValueError(
                f"frame has {pos_world_m.shape[0]} bodies; model {view_model.model_id} "
                f"({view_model.task}) has {model.nbody}"
            )
        if self._scene_model_id != view_model.model_id:
            self._build_scene(view_model)
        assert self._scene is not None
        mocap = self._mocap_bodies
        self._scene.update_from_arrays(
            np.asarray(pos_world_m, dtype=np.float64)[None],
            quat_to_mat(quat_wxyz)[None],
            mocap_pos=np.asarray(pos_world_m, dtype=np.float64)[mocap][None],
            mocap_quat=np.asarray(quat_wxyz, dtype=np.float64)[mocap][None],
        )

    def _build_scene(self, view_model: ViewModel) -> None:
        self.client.scene.reset()  # the previous model's handles, all of them this client's
        self._cloud = None
        self._cloud_identity = None
        # Each scene gets its own copy: mjviser rescales the model's visual options.
        model = copy.copy(view_model.model)
        _own_colors_over_materials(model)
        scene = ViserMujocoScene(self.client, model, num_envs=1)
        scene.camera_tracking_enabled = False  # the world stays put; the robot moves in it
        # Image-based lighting washes MuJoCo's flat colours out to near white; viser's
        # default lights alone show them as MuJoCo renders them.
        self.client.scene.configure_environment_map(hdri=None)
        mocap_ids = model.body_mocapid
        order = np.argsort(mocap_ids[mocap_ids >= 0])
        self._mocap_bodies = np.flatnonzero(mocap_ids >= 0)[order]
        self._scene = scene
        self._scene_model_id = view_model.model_id
        if not self._camera_set:
            self._camera_set = True
            position, look_at = _initial_camera(model)
            self.client.camera.position = position
            self.client.camera.look_at = look_at


def _own_colors_over_materials(model: mujoco.MjModel) -> None:
    """MuJoCo draws a geom in its own rgba when that differs from the default, whatever its
    material's colour; mjviser takes the material's. Untextured materials are dropped from
    such geoms so that both draw the same colours (the table is brown, not white)."""
    default_rgba = np.array([0.5, 0.5, 0.5, 1.0])
    for geom in range(model.ngeom):
        mat = model.geom_matid[geom]
        if mat < 0 or (model.mat_texid[mat] >= 0).any():
            continue
        if not np.allclose(model.geom_rgba[geom], default_rgba):
            model.geom_matid[geom] = -1


def _initial_camera(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """The pose of the model's `agentview` camera (or its first one) as position, look-at."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    centre = np.asarray(model.stat.center, dtype=np.float64)
    if model.ncam == 0:
        return centre + np.array([2.0, 0.0, 1.0]) * max(model.stat.extent, 0.5), centre
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, _CAMERA)
    cam = 0 if cam < 0 else cam
    position = data.cam_xpos[cam].copy()
    forward = -data.cam_xmat[cam].reshape(3, 3)[:, 2]  # MuJoCo cameras look along -z
    distance = max(float(np.dot(centre - position, forward)), 0.5)
    return position, position + forward * distance
