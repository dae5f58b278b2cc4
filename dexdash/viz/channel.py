"""The worker -> viewer channel: body poses as UDP datagrams, one frame per datagram.

A datagram socket is bounded (the kernel's socket buffers) and never makes the sender wait:
when the viewer is slow, absent or its buffer is full, frames are dropped, never queued.
Workers may be other processes or other machines (Ray), so the channel is an address.

Wire format (little-endian), version 1::

    magic b"DXV1" | meta_len u16 | n_body u16 | meta (UTF-8 JSON, meta_len bytes)
    | seq u32 | step u32 | reward f32 | return f32 | success u8 | ended u8 | pad 2 | sim_time f64
    | body positions f32 (n_body, 3), world frame, metres
    | body quaternions f32 (n_body, 4), world frame, wxyz

The meta JSON names the episode (job, index, worker) and its model (id and env_args); it
is the same for every frame of an episode, so the publisher encodes it once.

The same address takes a second kind of datagram, an episode's camera images and point cloud
(magic b"DXO1", `dexdash.viz.observations`); `PoseReceiver.recv` returns either kind.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import socket
import struct
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from dexdash.closing import Closing
from dexdash.errors import DexdashError

if TYPE_CHECKING:
    from dexdash.viz.observations import ObsFrame

__all__ = [
    "DEFAULT_MAX_HZ",
    "MAX_DATAGRAM_BYTES",
    "DatagramSender",
    "EpisodeKey",
    "FrameError",
    "FrameMeta",
    "PoseFrame",
    "PosePublisher",
    "PoseReceiver",
    "decode_frame",
    "decode_meta",
    "encode_frame",
    "frame_bytes",
    "model_id",
]

DEFAULT_MAX_HZ = 30.0
# The largest UDP payload over IPv4; a frame must fit in one datagram.
MAX_DATAGRAM_BYTES = 65_507
# The receiving socket's buffer: about a second of frames from a dozen workers.
RECEIVE_BUFFER_BYTES = 1 << 20

_MAGIC = b"DXV1"
_HEAD = struct.Struct("<4sHH")
_STEP = struct.Struct("<IIffBBxxd")
_FLOATS_PER_BODY = 7


class FrameError(DexdashError, ValueError):
    """A datagram that is not a dexdash pose frame, or a frame that cannot be sent."""


@dataclass(frozen=True, order=True)
class EpisodeKey:
    """Names one episode: the job it belongs to and its index in that job."""

    job_id: str
    episode_index: int

    def __str__(self) -> str:
        return f"{self.job_id}/{self.episode_index}"


@dataclass(frozen=True)
class FrameMeta:
    """What every frame of one episode carries: who runs it and which model it moves."""

    job_id: str
    episode_index: int
    worker: str
    model_id: str  # `model_id(env.model_xml)`: the scene is rebuilt when it changes
    env_args: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def key(self) -> EpisodeKey:
        return EpisodeKey(self.job_id, self.episode_index)

    def encode(self) -> bytes:
        return json.dumps(
            {
                "job_id": self.job_id,
                "episode_index": self.episode_index,
                "worker": self.worker,
                "model_id": self.model_id,
                "env_args": self.env_args,
            },
            separators=(",", ":"),
        ).encode()


@dataclass(frozen=True, eq=False)
class PoseFrame:
    """One frame: the body poses of an episode after `step` control steps."""

    meta: FrameMeta
    seq: int  # frames the publisher sent before this one (gaps: dropped or capped frames)
    step: int
    reward: float  # of the last step
    return_: float  # sum of rewards so far
    success: bool  # the task succeeded at some step so far
    ended: bool  # the episode's last frame
    sim_time_s: float
    body_pos_world_m: np.ndarray  # (n_body, 3) float32
    body_quat_world_wxyz: np.ndarray  # (n_body, 4) float32

    @property
    def key(self) -> EpisodeKey:
        return self.meta.key

    @property
    def n_body(self) -> int:
        return int(self.body_pos_world_m.shape[0])


def model_id(model_xml: str) -> str:
    """A short digest of a model's MJCF: frames and recordings of one model share it."""
    return hashlib.sha1(model_xml.encode()).hexdigest()[:16]


def frame_bytes(n_body: int, meta_bytes: int) -> int:
    """The size of a frame's datagram."""
    return _HEAD.size + meta_bytes + _STEP.size + 4 * _FLOATS_PER_BODY * n_body


def encode_frame(
    meta: bytes,
    body_pos_world_m: np.ndarray,
    body_quat_world_wxyz: np.ndarray,
    *,
    seq: int,
    step: int,
    reward: float,
    return_: float,
    success: bool,
    ended: bool,
    sim_time_s: float,
) -> bytes:
    """One datagram; `meta` is `FrameMeta.encode()`."""
    n_body = int(body_pos_world_m.shape[0])
    size = frame_bytes(n_body, len(meta))
    if size > MAX_DATAGRAM_BYTES:
        raise FrameError(
            f"a frame of {n_body} bodies with {len(meta)} bytes of meta is {size} bytes; "
            f"a datagram holds at most {MAX_DATAGRAM_BYTES}"
        )
    return b"".join(
        (
            _HEAD.pack(_MAGIC, len(meta), n_body),
            meta,
            _STEP.pack(
                seq & 0xFFFFFFFF,
                step & 0xFFFFFFFF,
                reward,
                return_,
                bool(success),
                bool(ended),
                sim_time_s,
            ),
            np.asarray(body_pos_world_m, dtype="<f4").tobytes(),
            np.asarray(body_quat_world_wxyz, dtype="<f4").tobytes(),
        )
    )


def decode_frame(datagram: bytes, *, meta_cache: dict[bytes, FrameMeta] | None = None) -> PoseFrame:
    """The frame in `datagram`, or a FrameError that says what is wrong with it.

    `meta_cache` maps meta bytes to their decoded `FrameMeta`, so that each episode's JSON
    is parsed once however many frames it sends.
    """
    if len(datagram) < _HEAD.size or datagram[:4] != _MAGIC:
        raise FrameError(
            f"not a dexdash pose frame ({len(datagram)} bytes, magic {datagram[:4]!r})"
        )
    _, meta_len, n_body = _HEAD.unpack_from(datagram)
    expected = frame_bytes(n_body, meta_len)
    if len(datagram) != expected:
        raise FrameError(
            f"frame of {n_body} bodies and {meta_len} bytes of meta should be {expected} "
            f"bytes, got {len(datagram)}"
        )
    start = _HEAD.size
    meta_raw = datagram[start : start + meta_len]
    meta = decode_meta(meta_raw, cache=meta_cache)
    start += meta_len
    seq, step, reward, return_, success, ended, sim_time_s = _STEP.unpack_from(datagram, start)
    start += _STEP.size
    poses = np.frombuffer(datagram, dtype="<f4", offset=start).astype(np.float32)
    return PoseFrame(
        meta=meta,
        seq=seq,
        step=step,
        reward=reward,
        return_=return_,
        success=bool(success),
        ended=bool(ended),
        sim_time_s=sim_time_s,
        body_pos_world_m=poses[: 3 * n_body].reshape(n_body, 3),
        body_quat_world_wxyz=poses[3 * n_body :].reshape(n_body, 4),
    )


def decode_meta(raw: bytes, *, cache: dict[bytes, FrameMeta] | None = None) -> FrameMeta:
    """The `FrameMeta` of its `encode()`d bytes, or a FrameError; with `cache`, each
    distinct meta is decoded once (an episode sends the same meta with every frame)."""
    meta = None if cache is None else cache.get(raw)
    if meta is None:
        meta = _decode_meta(raw)
        if cache is not None:
            cache[raw] = meta
    return meta


def _decode_meta(raw: bytes) -> FrameMeta:
    try:
        obj = json.loads(raw)
        return FrameMeta(
            job_id=str(obj["job_id"]),
            episode_index=int(obj["episode_index"]),
            worker=str(obj["worker"]),
            model_id=str(obj["model_id"]),
            env_args=dict(obj["env_args"]),
        )
    except (ValueError, KeyError, TypeError) as exc:
        raise FrameError(f"frame meta is not valid: {exc!r}") from None


class DatagramSender:
    """A non-blocking datagram socket to `address` with a rate cap of `max_hz` sends a
    second: what the pose and the observation publishers share.

    A send never waits: a full socket buffer or an unreachable viewer drops the datagram
    (counted in `dropped`); nothing is raised. `seq` numbers what was packed, `sent` what
    left the socket.
    """

    def __init__(self, address: tuple[str, int], *, max_hz: float, what: str) -> None:
        if not (max_hz > 0):
            raise ValueError(f"max_hz must be {what} per second > 0 (inf: no cap); got {max_hz}")
        host, port = address
        family, _, _, _, sockaddr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        self.address = sockaddr
        self.min_interval_s = 0.0 if math.isinf(max_hz) else 1.0 / max_hz
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._last_sent_s = -math.inf
        self._meta: FrameMeta | None = None
        self._meta_bytes = b""
        self.seq = 0
        self.sent = 0
        self.dropped = 0

    def due(self) -> bool:
        """Whether a frame published now would be sent (the rate cap allows it)."""
        return time.monotonic() - self._last_sent_s >= self.min_interval_s

    def _meta_of(self, meta: FrameMeta) -> bytes:
        """`meta.encode()`, encoded once for as long as the same meta is published."""
        if meta is not self._meta:
            self._meta = meta
            self._meta_bytes = meta.encode()
        return self._meta_bytes

    def _send(self, datagram: bytes) -> bool:
        try:
            self._sock.sendto(datagram, self.address)
        except OSError:  # EAGAIN, ENOBUFS, unreachable: the datagram is dropped, by design
            self.dropped += 1
            return False
        return True

    def close(self) -> None:
        self._sock.close()


class PosePublisher(DatagramSender, Closing):
    """Sends pose frames to `address`, at most `max_hz` per second, never waiting.

    `publish()` returns at once: too soon after the last frame it does nothing; otherwise it
    packs the poses and does one non-blocking `sendto`. A full socket buffer or an
    unreachable viewer drops the frame (counted in `dropped`); nothing is raised.
    """

    def __init__(self, address: tuple[str, int], *, max_hz: float = DEFAULT_MAX_HZ) -> None:
        super().__init__(address, max_hz=max_hz, what="frames")
        self.skipped = 0

    def publish(
        self,
        meta: FrameMeta,
        data: Any,
        *,
        step: int,
        reward: float = 0.0,
        return_: float = 0.0,
        success: bool = False,
        ended: bool = False,
        force: bool = False,
    ) -> bool:
        """Send the body poses of `data` (an `MjData`: `xpos`, `xquat`, `time`) unless the
        rate cap says wait (`force` sends anyway). True when the frame left the socket."""
        now = time.monotonic()
        if not force and now - self._last_sent_s < self.min_interval_s:
            self.skipped += 1
            return False
        datagram = encode_frame(
            self._meta_of(meta),
            data.xpos,
            data.xquat,
            seq=self.seq,
            step=step,
            reward=reward,
            return_=return_,
            success=success,
            ended=ended,
            sim_time_s=float(data.time),
        )
        self.seq += 1
        self._last_sent_s = now
        if not self._send(datagram):
            return False
        self.sent += 1
        return True


class PoseReceiver(Closing):
    """The viewer's end: a datagram socket bound to `(host, port)` (port 0: any free one).

    It takes both kinds of datagram: pose frames and observation frames."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        family, _, _, _, sockaddr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        with contextlib.suppress(OSError):  # the kernel may cap it lower; that is fine
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        self._sock.bind(sockaddr)
        bound = self._sock.getsockname()
        self.address: tuple[str, int] = (bound[0], bound[1])
        self._meta_cache: dict[bytes, FrameMeta] = {}
        self.received = 0
        self.malformed = 0
        self.last_error: str | None = None

    def recv(self, timeout_s: float | None) -> PoseFrame | ObsFrame | None:
        """The next frame (a `PoseFrame`, or an `ImageFrame` / `CloudFrame` of
        `dexdash.viz.observations`), or None when none came within `timeout_s` or a
        datagram was not a frame (counted in `malformed`, its reason in `last_error`)."""
        from dexdash.viz.observations import OBS_MAGIC, decode_obs_frame

        self._sock.settimeout(timeout_s)
        try:
            datagram = self._sock.recv(MAX_DATAGRAM_BYTES)
        except (TimeoutError, BlockingIOError):
            return None
        frame: PoseFrame | ObsFrame
        try:
            if datagram[:4] == OBS_MAGIC:
                frame = decode_obs_frame(datagram, meta_cache=self._meta_cache)
            else:
                frame = decode_frame(datagram, meta_cache=self._meta_cache)
        except FrameError as exc:
            self.malformed += 1
            self.last_error = str(exc)
            return None
        if len(self._meta_cache) > 1024:  # episodes come and go; keep the cache bounded
            self._meta_cache.clear()
        self.received += 1
        return frame

    def close(self) -> None:
        self._sock.close()
