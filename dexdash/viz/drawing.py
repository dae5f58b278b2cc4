"""Drawing one browser's view: a live episode's newest frame, or a recorded episode at the
step its replay has reached, with the overlay that says what is shown.

`dexdash.viz.viewer.Viewer`'s draw thread chooses what each browser shows and calls these;
a frame already drawn (the same episode, frame and cloud) is not drawn again.
"""

from __future__ import annotations

import traceback

from dexdash.viz.live import LiveEpisodes, LiveObservations
from dexdash.viz.models import ModelCache
from dexdash.viz.observations import POINTCLOUD_KEY, CloudFrame, ObsFrame
from dexdash.viz.recordings import Recording, Recordings
from dexdash.viz.view import ClientView, EpisodeAlias, Target, episode_title

__all__ = ["draw_live", "draw_replay"]


def draw_live(
    view: ClientView,
    target: Target,
    now_s: float,
    *,
    live: LiveEpisodes,
    observed: LiveObservations,
    models: ModelCache,
    alias: EpisodeAlias | None = None,
) -> bool:
    """Draw the newest frame of a live episode (its point cloud while it runs) and the
    overlay, the episode named by `alias` when it has a name for it; True when a new frame
    was drawn."""
    episode = live.get(target.key)
    title = episode_title(target.key, alias)
    if episode is None:
        view.set_overlay(f"**Live** · {title}\n\n_waiting for its first frame..._")
        return False
    frame = episode.latest
    running = live.is_running(episode, now_s)
    seen = observed.of(target.key)
    cloud = seen.get(POINTCLOUD_KEY)
    if not isinstance(cloud, CloudFrame) or cloud.meta.worker != frame.meta.worker:
        cloud = None  # none sent, or one of an earlier run of this episode
    identity = (target, frame.meta.worker, frame.seq, running, cloud and cloud.seq)
    if view.drawn == identity:
        return False
    view_model = models.get(frame.meta.model_id, frame.meta.env_args)
    view.draw(view_model, frame.body_pos_world_m, frame.body_quat_world_wxyz)
    if cloud is not None and running:
        view.show_cloud(
            (target, cloud.meta.worker, cloud.seq), cloud.points_world_m, cloud.colors_rgb
        )
    else:
        view.hide_cloud()
    view.drawn = identity
    view.drawn_at_s = now_s
    if running:
        state = ""
    elif episode.ended:
        state = " (ended)"
    else:
        state = f" (silent for over {live.stale_after_s:.0f} s)"
    view.set_overlay(
        f"**Live{state}** · {title} · worker `{frame.meta.worker}` · {view_model.task}\n\n"
        f"step {frame.step} · reward {frame.reward:.3g} · return {frame.return_:.3g} · "
        f"success so far: {'yes' if frame.success else 'no'}"
        f"{_sees(seen, cloud if running else None)}"
    )
    return True


def draw_replay(
    view: ClientView,
    target: Target,
    now_s: float,
    *,
    recordings: Recordings,
    states_per_s: float,
    alias: EpisodeAlias | None = None,
) -> bool:
    """Draw a recorded episode at the step its replay has reached (its recorded point
    cloud, when stored) and the overlay (the episode named as in `draw_live`); True when a
    new frame was drawn."""
    head = f"**Replay** · {episode_title(target.key, alias)}"
    ref = recordings.find(target.key)
    if ref is None:
        view.set_overlay(f"{head}\n\n_no recording found_")
        return False
    future = recordings.get(ref)
    if not future.done():
        view.set_overlay(f"{head}\n\n_loading {ref.path.name}..._")
        return False
    error = future.exception()
    if error is not None:
        text = "".join(traceback.format_exception_only(type(error), error)).strip()
        view.set_overlay(f"{head}\n\n**cannot replay:** {text}")
        return False
    recording: Recording = future.result()
    if view.replay_of is not recording:
        view.start_replay(recording)
    index = view.replay_index(now_s, states_per_s)
    identity = (target, index)
    if view.drawn == identity:
        return False
    view.draw(
        recording.view_model,
        recording.body_pos_world_m[index],
        recording.body_quat_world_wxyz[index],
    )
    clouds = recording.clouds
    if clouds is not None:
        view.show_cloud((target, recording.ref, index), *clouds[index])
    else:
        view.hide_cloud()
    view.drawn = identity
    view.drawn_at_s = now_s
    # State t is the state after t steps; rewards[t] is the reward of step t + 1. The state
    # after the last step is not stored (robomimic's layout), so the last stored state also
    # counts the last step's reward: the step that ends a successful episode.
    last_state = index == len(recording) - 1
    earned = recording.rewards if last_state else recording.rewards[:index]
    last_reward = float(earned[-1]) if len(earned) else 0.0
    verdict = {None: "not stored", True: "success", False: "failure"}[recording.success]
    view.set_overlay(
        f"{head} · {recording.view_model.task}\n\n"
        f"step {index} of {len(recording)} · reward {last_reward:.3g} · "
        f"return {float(earned.sum()):.3g} · "
        f"success so far: {'yes' if (earned > 0).any() else 'no'} · episode: {verdict}"
        + ("" if clouds is None else f"\n\npoint cloud (recorded): {len(clouds[index][0])} points")
    )
    return True


def _sees(seen: dict[str, ObsFrame], cloud: CloudFrame | None) -> str:
    """The overlay's line on what the policy sees (empty for a low-dim episode)."""
    cameras = sorted(k for k, f in seen.items() if f.kind == "image")
    parts = []
    if cameras:
        parts.append(f"cameras: {', '.join(cameras)} (on the dashboard)")
    if cloud is not None:
        parts.append(
            f"point cloud: {len(cloud.points_world_m)} of {cloud.source_points} points "
            f"(step {cloud.step})"
        )
    return "\n\n" + " · ".join(parts) if parts else ""
