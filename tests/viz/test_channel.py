"""The pose channel: the wire format, the rate cap, and a publisher that never waits."""

from __future__ import annotations

import socket

import mujoco
import numpy as np
import pytest

from dexdash.viz.channel import (
    MAX_DATAGRAM_BYTES,
    FrameError,
    FrameMeta,
    PosePublisher,
    PoseReceiver,
    decode_frame,
    encode_frame,
    frame_bytes,
)

TWO_BODIES = """
<mujoco>
  <worldbody>
    <body name="a" pos="0.1 0.2 0.3"><freejoint/><geom size="0.05"/></body>
  </worldbody>
</mujoco>
"""


def _meta(index: int = 3) -> FrameMeta:
    return FrameMeta(
        job_id="job1",
        episode_index=index,
        worker="w0",
        model_id="abc123",
        env_args={"env_name": "lift_box", "type": 10, "env_kwargs": {}},
    )


def _data() -> mujoco.MjData:
    model = mujoco.MjModel.from_xml_string(TWO_BODIES)
    data = mujoco.MjData(model)
    data.qpos[3:7] = [np.cos(0.3), 0.0, np.sin(0.3), 0.0]
    data.time = 1.25
    mujoco.mj_kinematics(model, data)
    return data


def test_encode_decode_round_trip():
    data = _data()
    meta = _meta()
    raw = encode_frame(
        meta.encode(),
        data.xpos,
        data.xquat,
        seq=7,
        step=12,
        reward=1.0,
        return_=3.0,
        success=True,
        ended=False,
        sim_time_s=data.time,
    )
    assert len(raw) == frame_bytes(2, len(meta.encode()))
    frame = decode_frame(raw)
    assert frame.meta == meta
    assert frame.meta.env_args == meta.env_args
    assert (frame.seq, frame.step, frame.reward, frame.return_) == (7, 12, 1.0, 3.0)
    assert frame.success and not frame.ended
    assert frame.sim_time_s == 1.25
    assert frame.n_body == 2
    np.testing.assert_allclose(frame.body_pos_world_m, data.xpos, atol=1e-7)
    np.testing.assert_allclose(frame.body_quat_world_wxyz, data.xquat, atol=1e-7)


def test_decode_rejects_what_is_not_a_frame():
    with pytest.raises(FrameError, match="not a dexdash pose frame"):
        decode_frame(b"GET / HTTP/1.1\r\n")
    data = _data()
    raw = encode_frame(
        _meta().encode(),
        data.xpos,
        data.xquat,
        seq=0,
        step=0,
        reward=0.0,
        return_=0.0,
        success=False,
        ended=False,
        sim_time_s=0.0,
    )
    with pytest.raises(FrameError, match="should be"):
        decode_frame(raw[:-4])


def test_a_frame_that_does_not_fit_one_datagram_is_refused():
    n_body = MAX_DATAGRAM_BYTES // 28 + 1
    with pytest.raises(FrameError, match="datagram holds at most"):
        encode_frame(
            b"{}",
            np.zeros((n_body, 3)),
            np.zeros((n_body, 4)),
            seq=0,
            step=0,
            reward=0.0,
            return_=0.0,
            success=False,
            ended=False,
            sim_time_s=0.0,
        )


def test_publisher_reaches_receiver_and_caps_its_rate():
    data = _data()
    meta = _meta()
    with PoseReceiver() as receiver, PosePublisher(receiver.address, max_hz=1e-3) as publisher:
        assert publisher.publish(meta, data, step=0)  # the first frame always goes
        assert not publisher.publish(meta, data, step=1)  # the cap: 1000 s between frames
        assert publisher.publish(meta, data, step=2, ended=True, force=True)
        first = receiver.recv(5.0)
        last = receiver.recv(5.0)
        assert receiver.recv(0.05) is None
    assert (first.step, first.seq, first.ended) == (0, 0, False)
    assert (last.step, last.seq, last.ended) == (2, 1, True)
    assert (publisher.sent, publisher.skipped, publisher.dropped) == (2, 1, 0)


def test_receiver_counts_malformed_datagrams():
    with PoseReceiver() as receiver, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.sendto(b"hello", receiver.address)
        assert receiver.recv(5.0) is None
        assert receiver.malformed == 1
        assert "not a dexdash pose frame" in receiver.last_error


def test_publisher_without_a_listener_neither_blocks_nor_raises():
    # A port nobody listens on: bind one, note it, close it.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        address = probe.getsockname()
    data = _data()
    with PosePublisher(address, max_hz=float("inf")) as publisher:
        for step in range(2000):
            publisher.publish(_meta(), data, step=step)
    assert publisher.sent + publisher.dropped == 2000


def test_a_full_channel_drops_frames_instead_of_queueing_them():
    data = _data()
    n = 20_000
    with PoseReceiver() as receiver, PosePublisher(receiver.address, max_hz=float("inf")) as pub:
        for step in range(n):  # nobody reads meanwhile: the receiver's buffer fills up
            pub.publish(_meta(), data, step=step)
        received = []
        while (frame := receiver.recv(0.2)) is not None:
            received.append(frame.step)
    assert pub.sent + pub.dropped == n
    assert 0 < len(received) < n  # bounded: what did not fit was dropped
    assert received == sorted(received)
