"""The viewer end to end: a real viser server, real websocket clients speaking viser's
protocol, real envs published by EpisodeFeeds, episode files as workers write them."""

from __future__ import annotations

import numpy as np
import pytest

from dexdash.env import make_env
from dexdash.io.hdf5 import DatasetReader
from dexdash.jobs.artifacts import episode_artifact_names
from dexdash.viz import EpisodeNotFoundError, Target, Viewer
from dexdash.viz.channel import EpisodeKey
from dexdash.viz.recordings import EPISODES_DIR, scan_runs_dir
from dexdash.viz.view import FOLLOW_LABEL
from tests.helpers.viser_client import ViserTestClient
from tests.helpers.viz import (
    POS_ATOL_M,
    Driven,
    matches_bodies,
    poses_of_states,
    write_episode_file,
)


def _shows_body_at(client, body: str, pos: np.ndarray) -> bool:
    got = client.body_position(body)
    return got is not None and bool(np.allclose(got, pos, atol=POS_ATOL_M))


def _shows_state(client, body_pos: np.ndarray) -> bool:
    """Every handle the client has is drawn where `body_pos` (n_body, 3) puts its bodies."""
    nodes = client.nodes.values()
    return len(nodes) > 0 and all(matches_bodies(node.positions, body_pos) for node in nodes)


def _live_label(job_id: str, index: int, worker: str) -> str:
    return f"{Target('live', EpisodeKey(job_id, index)).label} · {worker}"


def test_live_frames_reach_the_client_as_body_poses(viewer, connect):
    client = connect()
    driven = Driven("lift_box", viewer.channel_address, "w0", max_hz=30.0)
    with driven.episode("jobL", 2):
        box_start = driven.body_pos("box")
        client.wait_for(lambda c: _shows_body_at(c, "box", box_start))
        for _ in range(60):
            driven.step(2)
        # The feed caps frames at 30 Hz; the last one may have been capped away, so let
        # the episode's end frame (always sent) carry the final poses.
    box_end = driven.body_pos("box")
    # The end frame follows the last step's frame, which may already show the final poses.
    client.wait_for(lambda c: _shows_body_at(c, "box", box_end) and "(ended)" in c.overlay())
    assert box_end[2] > box_start[2] + 0.02  # the expert lifted it, and the client saw it
    with client.lock:
        pos = driven.env.data.xpos
        assert all(matches_bodies(node.positions, pos) for node in client.nodes.values())
        n_updates = client.nodes["/bodies/box/group0"].updates
        overlay = client.overlay()
    assert n_updates > 2  # the box moved through frames, not only start and end
    assert "job `jobL`" in overlay and "episode 2" in overlay and "worker `w0`" in overlay
    assert "step 120" in overlay and "success so far: yes" in overlay
    assert "(ended)" in overlay
    driven.close()


def test_each_client_chooses_its_episode_and_the_api_sets_the_default(viewer, connect):
    follower, chooser = connect(), connect()
    box = Driven("lift_box", viewer.channel_address, "w0")
    can = Driven("pick_place", viewer.channel_address, "w1")
    with box.episode("jobA", 0), can.episode("jobB", 4):
        box.step(5)
        can.step(5)
        # Both follow the newest running episode at first: jobB's pick_place.
        for client in (follower, chooser):
            client.wait_for(lambda c: _shows_body_at(c, "can", can.body_pos("can")))

        def offers_both(c):
            options = c.options("Episode")
            return (
                _live_label("jobA", 0, "w0") in options and _live_label("jobB", 4, "w1") in options
            )

        chooser.wait_for(offers_both)
        chooser.set_gui("GuiDropdownMessage", "Episode", _live_label("jobA", 0, "w0"))
        # The scene is rebuilt for lift_box's model: the can's handle goes, the box's comes.
        chooser.wait_for(lambda c: _shows_body_at(c, "box", box.body_pos("box")))
        assert chooser.body_position("can") is None
        assert chooser.removed > 0
        box.step(10)
        chooser.wait_for(lambda c: _shows_body_at(c, "box", box.body_pos("box")))
        can.step(10)
        follower.wait_for(lambda c: _shows_body_at(c, "can", can.body_pos("can")))
        assert follower.body_position("box") is None  # another's choice changed nothing here

        # The API's choice moves the clients that follow the default, not the chooser.
        assert viewer.show("jobA", 0) == Target("live", EpisodeKey("jobA", 0))
        follower.wait_for(lambda c: _shows_body_at(c, "box", box.body_pos("box")))
        chooser.set_gui("GuiDropdownMessage", "Episode", _live_label("jobB", 4, "w1"))
        can.step(3)
        chooser.wait_for(lambda c: _shows_body_at(c, "can", can.body_pos("can")))
        box.step(3)
        follower.wait_for(lambda c: _shows_body_at(c, "box", box.body_pos("box")))
        assert viewer.status().default == Target("live", EpisodeKey("jobA", 0))

        viewer.follow_live()
        can.step(3)
        follower.wait_for(lambda c: _shows_body_at(c, "can", can.body_pos("can")))
        chooser.set_gui("GuiDropdownMessage", "Episode", FOLLOW_LABEL)
        can.step(3)
        chooser.wait_for(lambda c: _shows_body_at(c, "can", can.body_pos("can")))

        status = viewer.status()
        assert status.clients == 2 and status.default is None
        running = {(e.job_id, e.episode_index, e.worker, e.task) for e in status.running}
        assert running == {("jobA", 0, "w0", "lift_box"), ("jobB", 4, "w1", "pick_place")}
    box.close()
    can.close()


def test_replay_moves_bodies_through_the_recorded_states(viewer, connect, runs_dir):
    path = write_episode_file(runs_dir, "jobR", 1, horizon=200)
    with DatasetReader(path) as reader:
        states = reader.episode(1).states
    expected = poses_of_states("lift_box", states)
    env = make_env("lift_box")
    box_id = env.model.body("box").id
    env.close()

    client = connect()
    label = Target("replay", EpisodeKey("jobR", 1)).label
    client.wait_for(lambda c: label in c.options("Episode"))
    client.set_gui("GuiDropdownMessage", "Episode", label)

    def shows_a_recorded_state(c):
        got = c.body_position("box")
        return got is not None and bool(
            (np.linalg.norm(expected[:, box_id] - got, axis=-1) <= POS_ATOL_M).any()
        )

    # It plays on its own (a client that falls behind is sent only the newest poses, so
    # which states it saw is not fixed; pausing and stepping below is).
    client.wait_for(shows_a_recorded_state)
    client.set_gui("GuiButtonMessage", "Pause", True)  # pause
    n = len(states)
    for index in (n // 2, 3, n - 1, 0):
        client.set_gui("GuiSliderMessage", "Step", index)
        # Every body (arms, hands, box) where recorded state `index` has it.
        client.wait_for(lambda c, i=index: _shows_state(c, expected[i]))
        client.wait_for(lambda c, i=index: f"step {i} of {n}" in c.overlay())
        if index == n - 1:  # the last stored state counts the step that ended the episode
            assert "success so far: yes" in client.overlay()
        if index == 0:
            assert "success so far: no" in client.overlay()

    # Play again at 4x from state 0: every pose shown is a recorded one, in order, to the end.
    with client.lock:
        seen_from = len(client.pose_updates)
    client.set_gui("GuiDropdownMessage", "Speed", "4x")
    client.set_gui("GuiButtonMessage", "Play", True)
    client.wait_for(lambda c: _shows_body_at(c, "box", expected[-1, box_id]))
    with client.lock:
        shown = [
            p for _, name, p in client.pose_updates[seen_from:] if name == "/bodies/box/group0"
        ]
        overlay = client.overlay()
    indices = []
    for positions in shown:
        dist = np.linalg.norm(expected[:, box_id] - positions[0], axis=-1)
        assert dist.min() <= POS_ATOL_M
        indices.append(int(np.flatnonzero(dist <= POS_ATOL_M).max()))
    assert indices == sorted(indices) and len(set(indices)) > 2
    assert "**Replay**" in overlay and "episode: success" in overlay


def test_the_api_can_show_a_finished_episode_and_reports_unknown_ones(viewer, connect, runs_dir):
    write_episode_file(runs_dir, "jobS", 0, horizon=20)
    client = connect()
    assert viewer.show("jobS", 0) == Target("replay", EpisodeKey("jobS", 0))
    client.wait_for(lambda c: "**Replay**" in c.overlay() and "`jobS`" in c.overlay())
    with pytest.raises(EpisodeNotFoundError, match=r"jobS/7 is not running and not recorded"):
        viewer.show("jobS", 7)
    # Job ids come from HTTP requests: one naming a path elsewhere finds nothing there.
    (runs_dir / "outside" / "episodes").mkdir(parents=True)
    (runs_dir / "outside" / "episodes" / "episode_0000.hdf5").write_bytes(b"")
    with pytest.raises(EpisodeNotFoundError):
        viewer.show("jobS/../outside", 0)


def test_a_job_with_no_client_connected_is_never_drawn(viewer):
    driven = Driven("lift_box", viewer.channel_address, "w0", max_hz=30.0)
    with driven.episode("jobN", 0):
        for _ in range(40):
            driven.step()
        status = viewer.status()
    assert [(e.job_id, e.episode_index) for e in status.running] == [("jobN", 0)]
    assert status.clients == 0
    assert viewer.frames_drawn == 0  # nothing was packed or sent for nobody
    assert driven.feed.publisher.dropped == 0  # and the publisher was never held up
    assert status.frames_received > 0
    driven.close()


def test_the_viewer_survives_a_client_vanishing_mid_stream(viewer, connect):
    leaving, staying = connect(), connect()
    driven = Driven("lift_box", viewer.channel_address, "w0")
    with driven.episode("jobD", 0):
        for client in (leaving, staying):
            client.wait_for(lambda c: c.body_position("box") is not None)
        driven.step(10)
        leaving.drop()  # no closing handshake, while frames flow
        driven.step(60)
        staying.wait_for(lambda c: viewer.status().clients == 1)
        driven.step(5)
        staying.wait_for(lambda c: _shows_body_at(c, "box", driven.body_pos("box")))
        late = connect()  # and new clients still get the scene
        driven.step(5)
        late.wait_for(lambda c: _shows_body_at(c, "box", driven.body_pos("box")))
    assert leaving.closed
    driven.close()


def test_scan_finds_episode_files_where_workers_write_them(runs_dir):
    name = episode_artifact_names(7)["hdf5"]
    assert name == f"{EPISODES_DIR}/episode_0007.hdf5"
    (runs_dir / "jobX" / EPISODES_DIR).mkdir(parents=True)
    (runs_dir / "jobX" / name).write_bytes(b"")
    (runs_dir / "jobX" / EPISODES_DIR / ".episode_0008.hdf5.tmp").write_bytes(b"")
    assert [r.key for r in scan_runs_dir(runs_dir)] == [EpisodeKey("jobX", 7)]


def test_an_alias_names_an_episode_in_the_overlay_and_the_list(runs_dir):
    """A blind duel's episodes are named by the viewer's alias: neither the overlay nor
    the episode list shows their job."""

    blind = {"jobSecret"}

    def alias(job_id: str, index: int) -> str | None:
        return f"duel d1 · pair {index} · policy 2" if job_id in blind else None

    with Viewer(port=0, runs_dir=runs_dir, alias=alias) as viewer:
        client = ViserTestClient(viewer.port)
        try:
            driven = Driven("lift_box", viewer.channel_address, "w0")
            with driven.episode("jobSecret", 3):
                driven.step(3)
                client.wait_for(lambda c: "duel d1 · pair 3 · policy 2" in c.overlay())
                assert "jobSecret" not in client.overlay()
                client.wait_for(lambda c: len(c.options("Episode")) > 1)
                assert not any("jobSecret" in o for o in client.options("Episode"))
                assert "live · duel d1 · pair 3 · policy 2 · w0" in client.options("Episode")
                blind.clear()  # the duel has ended: the list names the job again
                client.wait_for(
                    lambda c: "live · jobSecret · episode 3 · w0" in c.options("Episode")
                )
                assert not any("duel d1" in o for o in client.options("Episode"))
            driven.close()
        finally:
            client.close()
