"""LiveEpisodes: which episodes run, the newest first, from the frames received."""

from __future__ import annotations

import numpy as np

from dexdash.viz.channel import EpisodeKey, FrameMeta, PoseFrame
from dexdash.viz.live import LiveEpisodes


def _frame(job: str, index: int, worker: str, seq: int, *, ended: bool = False) -> PoseFrame:
    return PoseFrame(
        meta=FrameMeta(job, index, worker, "m0", {"env_name": "lift_box"}),
        seq=seq,
        step=seq,
        reward=0.0,
        return_=0.0,
        success=False,
        ended=ended,
        sim_time_s=0.0,
        body_pos_world_m=np.zeros((2, 3), np.float32),
        body_quat_world_wxyz=np.tile(np.float32([1, 0, 0, 0]), (2, 1)),
    )


def _keys(live: LiveEpisodes, now_s: float) -> list[tuple[str, int]]:
    return [(e.key.job_id, e.key.episode_index) for e in live.running(now_s)]


def test_running_episodes_newest_first_until_they_end():
    live = LiveEpisodes(stale_after_s=10.0)
    live.add(_frame("a", 0, "w0", 0), now_s=1.0)
    live.add(_frame("b", 0, "w1", 0), now_s=2.0)
    live.add(_frame("a", 0, "w0", 1), now_s=3.0)  # a newer frame does not make it newer
    assert _keys(live, 3.0) == [("b", 0), ("a", 0)]
    version = live.version
    live.add(_frame("b", 0, "w1", 1, ended=True), now_s=4.0)
    assert _keys(live, 4.0) == [("a", 0)]
    assert live.version != version
    assert live.get(EpisodeKey("b", 0)).ended  # kept, for a browser that shows it


def test_a_workers_next_episode_ends_its_previous_one():
    live = LiveEpisodes()
    live.add(_frame("a", 0, "w0", 5), now_s=1.0)
    live.add(_frame("a", 1, "w0", 6), now_s=2.0)  # the end frame of episode 0 was lost
    assert _keys(live, 2.0) == [("a", 1)]


def test_silent_episodes_stop_counting_as_running():
    live = LiveEpisodes(stale_after_s=10.0)
    live.add(_frame("a", 0, "w0", 0), now_s=0.0)
    assert _keys(live, 9.0) == [("a", 0)]
    assert _keys(live, 11.0) == []


def test_late_datagrams_are_ignored_and_reruns_are_not():
    live = LiveEpisodes()
    live.add(_frame("a", 0, "w0", 7), now_s=1.0)
    live.add(_frame("a", 0, "w0", 6), now_s=1.1)  # overtaken on the way
    assert live.get(EpisodeKey("a", 0)).latest.seq == 7
    live.add(_frame("a", 0, "w0", 8, ended=True), now_s=1.2)
    live.add(_frame("a", 0, "w0", 7), now_s=1.3)  # a straggler after the end
    assert _keys(live, 1.3) == []
    live.add(_frame("a", 0, "w2", 0), now_s=5.0)  # re-queued, run again by another worker
    assert _keys(live, 5.0) == [("a", 0)]
    assert live.get(EpisodeKey("a", 0)).first_seen_s == 5.0
