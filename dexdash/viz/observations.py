"""What the policy sees, on the viewer's channel: camera images and point clouds as datagrams.

A second kind of datagram beside the pose frames (`dexdash.viz.channel`), sent to the same
address and, like them, dropped never queued. One datagram carries one observation key of
one step: a camera image as PNG, or a point cloud made compact (xyz float16, world frame,
metres; rgb uint8), subsampled to at most `MAX_CLOUD_POINTS` for display. A datagram must fit
`MAX_DATAGRAM_BYTES`: an image whose PNG does not is halved until it does (a cloud of
`MAX_CLOUD_POINTS` always fits). They are sent a few times a second (`DEFAULT_OBS_HZ`), and
only for the vision keys of an episode's observations (`vision_keys`).

Wire format (little-endian), version 1::

    magic b"DXO1" | meta_len u16 | key_len u16 | kind u8 | pad 3 | seq u32 | step u32
    | meta (UTF-8 JSON, as a pose frame's) | key (UTF-8)
    | image: source height u16 | source width u16 | PNG bytes (the image, maybe downscaled)
    | cloud: points sent u32 | source points u32 | xyz f16 (n, 3) | rgb u8 (n, 3)
"""

from __future__ import annotations

import io
import struct
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from dexdash.viz.channel import (
    MAX_DATAGRAM_BYTES,
    DatagramSender,
    FrameError,
    FrameMeta,
    decode_meta,
)

__all__ = [
    "DEFAULT_OBS_HZ",
    "MAX_CLOUD_POINTS",
    "OBS_MAGIC",
    "CloudFrame",
    "ImageFrame",
    "ObsFrame",
    "ObsPublisher",
    "cloud_for_display",
    "decode_obs_frame",
    "encode_cloud_frame",
    "encode_image_frame",
    "encode_png",
    "vision_keys",
]

DEFAULT_OBS_HZ = 2.0  # observations per second per episode: enough to see, cheap to send
MAX_CLOUD_POINTS = 2000  # a display cloud: 18 kB in one datagram
OBS_MAGIC = b"DXO1"
IMAGE_SUFFIX = "_image"  # `<camera>_image` (dexdash.contract.image_obs_key)
POINTCLOUD_KEY = "pointcloud"  # dexdash.contract.OBS_POINTCLOUD
_MIN_SIDE = 8  # an image is not downscaled below this to fit a datagram: it is skipped

_HEAD = struct.Struct("<4sHHBxxxII")
_IMAGE = struct.Struct("<HH")
_CLOUD = struct.Struct("<II")
_KIND_IMAGE = 1
_KIND_CLOUD = 2


@dataclass(frozen=True, eq=False)
class ImageFrame:
    """A camera image of an episode after `step` control steps, as PNG."""

    meta: FrameMeta
    seq: int
    step: int
    key: str  # the observation key, `<camera>_image`
    png: bytes
    source_height: int  # the image the policy saw (the PNG may be smaller)
    source_width: int

    kind: Literal["image"] = "image"


@dataclass(frozen=True, eq=False)
class CloudFrame:
    """A point cloud of an episode after `step` control steps, subsampled for display."""

    meta: FrameMeta
    seq: int
    step: int
    key: str  # "pointcloud"
    points_world_m: np.ndarray  # (n, 3) float32 (sent as float16)
    colors_rgb: np.ndarray  # (n, 3) uint8
    source_points: int  # the points the policy saw

    kind: Literal["pointcloud"] = "pointcloud"


ObsFrame = ImageFrame | CloudFrame


def vision_keys(obs: Mapping[str, Any]) -> dict[str, Literal["image", "pointcloud"]]:
    """The keys of `obs` the viewer shows: RGB images (`<camera>_image`, uint8 H x W x 3) and
    the point cloud (`pointcloud`, N x 6: xyz + rgb in [0, 1])."""
    found: dict[str, Literal["image", "pointcloud"]] = {}
    for key, value in obs.items():
        shape = np.shape(value)
        if key.endswith(IMAGE_SUFFIX) and len(shape) == 3 and shape[2] == 3:
            found[key] = "image"
        elif key == POINTCLOUD_KEY and len(shape) == 2 and shape[1] >= 6:
            found[key] = "pointcloud"
    return found


def encode_png(image: np.ndarray, *, compress_level: int = 1) -> bytes:
    """`image` (H x W x 3, uint8; floats are taken as [0, 1]) as PNG bytes."""
    from PIL import Image

    array = np.asarray(image)
    if array.dtype != np.uint8:
        array = (np.clip(array, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    out = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(array[..., :3])).save(
        out, format="PNG", compress_level=compress_level
    )
    return out.getvalue()


def cloud_for_display(
    cloud: np.ndarray, *, max_points: int = MAX_CLOUD_POINTS
) -> tuple[np.ndarray, np.ndarray]:
    """`cloud` (N x 6: world xyz in metres, rgb in [0, 1]) as (xyz float32, rgb uint8), at
    most `max_points` of it, taken evenly (the same points for the same N: no flicker)."""
    array = np.asarray(cloud, dtype=np.float32)
    if array.ndim != 2 or array.shape[1] < 6:
        raise FrameError(f"a point cloud is N x 6 (xyz, rgb); got shape {array.shape}")
    finite = np.isfinite(array[:, :6]).all(axis=1)
    array = array[finite]
    if len(array) > max_points:
        array = array[np.linspace(0, len(array) - 1, max_points).astype(np.int64)]
    rgb = (np.clip(array[:, 3:6], 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    return np.ascontiguousarray(array[:, :3]), rgb


def _head(meta: bytes, key: bytes, kind: int, seq: int, step: int) -> bytes:
    return _HEAD.pack(OBS_MAGIC, len(meta), len(key), kind, seq & 0xFFFFFFFF, step & 0xFFFFFFFF)


def encode_image_frame(
    meta: bytes, key: str, image: np.ndarray, *, seq: int, step: int
) -> bytes | None:
    """One datagram of `image`, halved until its PNG fits; None when even an image of
    `_MIN_SIDE` pixels does not (meta and key fill the datagram)."""
    array = np.asarray(image)
    height, width = int(array.shape[0]), int(array.shape[1])
    key_bytes = key.encode()
    head = _head(meta, key_bytes, _KIND_IMAGE, seq, step)
    budget = MAX_DATAGRAM_BYTES - len(head) - len(meta) - len(key_bytes) - _IMAGE.size
    while True:
        png = encode_png(array)
        if len(png) <= budget:
            sub = _IMAGE.pack(min(height, 0xFFFF), min(width, 0xFFFF))
            return b"".join((head, meta, key_bytes, sub, png))
        if min(array.shape[0], array.shape[1]) // 2 < _MIN_SIDE:
            return None
        array = array[::2, ::2]


def encode_cloud_frame(
    meta: bytes, key: str, cloud: np.ndarray, *, seq: int, step: int
) -> bytes | None:
    """One datagram of `cloud` (N x 6), subsampled for display; None when meta and key
    leave no room for it."""
    xyz, rgb = cloud_for_display(cloud)
    key_bytes = key.encode()
    body = b"".join(
        (
            _CLOUD.pack(len(xyz), len(cloud)),
            xyz.astype("<f2").tobytes(),
            rgb.tobytes(),
        )
    )
    head = _head(meta, key_bytes, _KIND_CLOUD, seq, step)
    if len(head) + len(meta) + len(key_bytes) + len(body) > MAX_DATAGRAM_BYTES:
        return None
    return b"".join((head, meta, key_bytes, body))


def decode_obs_frame(
    datagram: bytes, *, meta_cache: dict[bytes, FrameMeta] | None = None
) -> ObsFrame:
    """The observation in `datagram`, or a FrameError that says what is wrong with it."""
    if len(datagram) < _HEAD.size or datagram[:4] != OBS_MAGIC:
        raise FrameError(
            f"not a dexdash observation frame ({len(datagram)} bytes, magic {datagram[:4]!r})"
        )
    _, meta_len, key_len, kind, seq, step = _HEAD.unpack_from(datagram)
    start = _HEAD.size
    if len(datagram) < start + meta_len + key_len:
        raise FrameError(
            f"observation frame of {len(datagram)} bytes is shorter than its meta "
            f"({meta_len} bytes) and key ({key_len} bytes)"
        )
    meta_raw = datagram[start : start + meta_len]
    meta = decode_meta(meta_raw, cache=meta_cache)
    start += meta_len
    try:
        key = datagram[start : start + key_len].decode()
    except UnicodeDecodeError:
        raise FrameError("observation frame key is not UTF-8") from None
    start += key_len
    if kind == _KIND_IMAGE:
        if len(datagram) < start + _IMAGE.size + 8:
            raise FrameError(f"image frame {key!r} holds no PNG")
        height, width = _IMAGE.unpack_from(datagram, start)
        png = datagram[start + _IMAGE.size :]
        if not png.startswith(b"\x89PNG"):
            raise FrameError(f"image frame {key!r} does not hold a PNG")
        return ImageFrame(meta, seq, step, key, png, height, width)
    if kind == _KIND_CLOUD:
        if len(datagram) < start + _CLOUD.size:
            raise FrameError(f"cloud frame {key!r} is cut short")
        n, source = _CLOUD.unpack_from(datagram, start)
        start += _CLOUD.size
        if len(datagram) != start + 9 * n:
            raise FrameError(
                f"cloud frame {key!r} of {n} points should hold {9 * n} bytes of points, "
                f"got {len(datagram) - start}"
            )
        xyz = np.frombuffer(datagram, dtype="<f2", count=3 * n, offset=start)
        rgb = np.frombuffer(datagram, dtype=np.uint8, count=3 * n, offset=start + 6 * n)
        return CloudFrame(
            meta,
            seq,
            step,
            key,
            xyz.astype(np.float32).reshape(n, 3),
            rgb.copy().reshape(n, 3),
            source,
        )
    raise FrameError(f"observation frame kind {kind}; valid: 1 (image), 2 (pointcloud)")


class ObsPublisher(DatagramSender):
    """Sends the vision observations of episodes to `address`, at most `max_hz` per episode
    step (all of its keys at once), never waiting: see `dexdash.viz.channel.PosePublisher`.

    `publish()` returns at once when the rate cap says wait; otherwise it encodes each vision
    key (a PNG of a small image takes a millisecond or two) and sends one datagram each.
    A key that cannot fit a datagram is counted in `too_large` and not sent."""

    def __init__(self, address: tuple[str, int], *, max_hz: float = DEFAULT_OBS_HZ) -> None:
        super().__init__(address, max_hz=max_hz, what="observations")
        self.too_large = 0

    def publish(
        self, meta: FrameMeta, obs: Mapping[str, Any], *, step: int, force: bool = False
    ) -> int:
        """Send the vision keys of `obs` unless the rate cap says wait (`force` sends
        anyway); the number of datagrams that left the socket."""
        now = time.monotonic()
        if not force and now - self._last_sent_s < self.min_interval_s:
            return 0
        keys = vision_keys(obs)
        if not keys:
            return 0
        self._last_sent_s = now
        meta_bytes = self._meta_of(meta)
        sent = 0
        for key, kind in keys.items():
            encode = encode_image_frame if kind == "image" else encode_cloud_frame
            datagram = encode(meta_bytes, key, obs[key], seq=self.seq, step=step)
            self.seq += 1
            if datagram is None:
                self.too_large += 1
                continue
            sent += self._send(datagram)
        self.sent += sent
        return sent
