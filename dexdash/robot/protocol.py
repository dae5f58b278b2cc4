"""The wire protocol between dexdash (`RealBimanualEnv`, `estop`, ...) and a robot agent.

Transport: one WebSocket connection per client; every WebSocket binary message is one
msgpack map (no other framing). Why WebSocket + msgpack rather than ZeroMQ: the agent's
safety rule is "hold the moment the controller is gone", and a WebSocket is a connection
whose loss both ends see at once (TCP close), while ZeroMQ hides connections, reconnects
silently and queues messages, so a stale action could reach the arm after a network
hiccup and a vanished peer is only noticed through extra socket monitors. msgpack carries
numpy arrays as raw bytes (no base64, no pickle: a message cannot run code) and the sync
`websockets` client needs no event loop in the rollout process.

Numpy arrays travel as msgpack extension type 1: `u8 len(dtype) | dtype str | u8 ndim |
ndim x u32 shape | raw C-order bytes` (little-endian; dtypes bool, uint8, int32, int64,
float32, float64). Other values are plain msgpack (map keys are str).

Every message has `type` (str); a request has `id` (int) and its reply echoes it. Versioning:
the client's first message is `hello` with `version`; an agent that speaks another version
answers `error` with code `version` and closes.

client -> agent                             agent -> client
-----------------------------------------   ----------------------------------------------
hello {version, role: control|monitor,      welcome {version, driver, task, hz, deadline_s,
  client, task, hand_convention, camera_      heartbeat_timeout_s, obs_keys, cameras
  names, camera_height, camera_width,         (names), model_xml (str|None), estopped}
  pointcloud, pointcloud_camera,
  pointcloud_points}       (control only)
reset {seed (int|None)}                     obs {obs_id, obs (map of arrays), state,
observe {}                                    obs_times {key: capture time, agent clock},
step {seq, action (46 f8), obs_id,            sent_s (agent clock), late_frames [keys],
  sent_at (client clock, echoed back)}        released_estop (reset only), step (step only:
reset_to {state}                              {seq, dropped, age_s, late_frame, sent_at,
                                              clamped: {workspace, speed, hand}})}
render {camera, height, width}              image {image (H x W x 3 uint8)}
estop {reason}  release {}  status {}       status {driver, task, hz, estopped,
                                              estop_reason, controller, steps, episodes}
heartbeat {}   (no reply)
bye {}                                      status {...}, then the agent closes
(any request)                               error {code, message}: codes below

`role`: one `control` connection at a time drives the robot (a second gets `busy`);
`monitor` connections (the e-stop button, a dashboard) may send only estop, release and
status. Heartbeat: a controller must send some message at least every
`heartbeat_timeout_s` (the client sends `heartbeat` every quarter of it from a thread);
otherwise, or when its connection drops, the agent holds the robot and closes it.
Cameras: the hello's `camera_names` give `<camera>_image` in `obs` (uint8 camera_height x
camera_width x 3) and `pointcloud` gives `pointcloud` ((pointcloud_points, 6) float32:
world xyz in metres, rgb in [0, 1]) from `pointcloud_camera`'s depth; a camera the agent
lacks is a `bad_request` error that names the `cameras` it has (also in `welcome`).
Timing: `obs_id` names the observation an action answers; the agent drops (holds) an action
whose observation is older than `deadline_s` when it arrives, measured on the agent's own
clock, so no clock synchronisation is needed. An observation is as old as its oldest
reading (`obs_times`); `late_frames` lists the camera keys already older than `deadline_s`
at `sent_s`, and the action answering such an observation is dropped as late
(`late_frame` true). `sent_at` is echoed for round-trip times.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from typing import Any

import msgpack
import numpy as np

from dexdash.robot.errors import (
    ProtocolError,
    RobotBusyError,
    RobotDriverError,
    RobotError,
    RobotEStopped,
)

PROTOCOL_VERSION = 1
# Images and point clouds fit easily; a message above this is a client bug.
MAX_MESSAGE_BYTES = 64 * 2**20

ROLES = ("control", "monitor")
MONITOR_REQUESTS = ("estop", "release", "status")
CONTROL_REQUESTS = ("reset", "observe", "step", "reset_to", "render", "bye", *MONITOR_REQUESTS)

# Error codes of `error` replies, each with the exception the client raises for it.
ERROR_CODES: dict[str, type[RobotError]] = {
    "version": ProtocolError,
    "bad_request": ProtocolError,
    "not_allowed": ProtocolError,
    "task_mismatch": ProtocolError,
    "busy": RobotBusyError,
    "estopped": RobotEStopped,
    "driver": RobotDriverError,
}

_ND_EXT = 1
_DTYPES = {np.dtype(t).str: np.dtype(t) for t in ("?", "u1", "<i4", "<i8", "<f4", "<f8")}


def _pack_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        dtype = value.dtype.newbyteorder("<") if value.dtype.byteorder == ">" else value.dtype
        if dtype.str not in _DTYPES:
            raise ProtocolError(
                f"arrays of dtype {value.dtype} cannot be sent; allowed: {', '.join(_DTYPES)}"
            )
        array = np.asarray(value, dtype=dtype, order="C")  # keeps 0-d arrays 0-d
        code = dtype.str.encode()
        header = struct.pack(
            f"<B{len(code)}sB{array.ndim}I", len(code), code, array.ndim, *array.shape
        )
        return msgpack.ExtType(_ND_EXT, header + array.tobytes())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple):
        return list(value)
    raise ProtocolError(f"values of type {type(value).__name__} cannot be sent")


def _unpack_ext(code: int, data: bytes) -> np.ndarray:
    if code != _ND_EXT:
        raise ProtocolError(f"unknown msgpack extension type {code}; this protocol uses {_ND_EXT}")
    try:
        (n,) = struct.unpack_from("<B", data, 0)
        dtype_str = data[1 : 1 + n].decode()
        (ndim,) = struct.unpack_from("<B", data, 1 + n)
        shape = struct.unpack_from(f"<{ndim}I", data, 2 + n)
        offset = 2 + n + 4 * ndim
    except (struct.error, UnicodeDecodeError) as exc:
        raise ProtocolError(f"malformed array header: {exc}") from None
    dtype = _DTYPES.get(dtype_str)
    if dtype is None:
        raise ProtocolError(
            f"array dtype {dtype_str!r} is not allowed; allowed: {', '.join(_DTYPES)}"
        )
    count = int(np.prod(shape, dtype=np.int64))
    if len(data) - offset != count * dtype.itemsize:
        raise ProtocolError(
            f"array of shape {tuple(shape)} and dtype {dtype_str} needs "
            f"{count * dtype.itemsize} bytes; got {len(data) - offset}"
        )
    # A copy: the receiver owns a writable array, not a view of the message buffer.
    return np.frombuffer(data, dtype=dtype, count=count, offset=offset).reshape(shape).copy()


def encode(message: Mapping[str, Any]) -> bytes:
    """One message as the bytes of one WebSocket binary message."""
    if not isinstance(message.get("type"), str):
        raise ProtocolError(f"a message needs a str 'type'; got {message!r}")
    return msgpack.packb(dict(message), default=_pack_default, use_bin_type=True)


def decode(data: bytes | str) -> dict[str, Any]:
    """The message in one WebSocket message; ProtocolError when it is not one."""
    if isinstance(data, str):
        raise ProtocolError("text frames are not part of the protocol; send msgpack as binary")
    try:
        message = msgpack.unpackb(data, ext_hook=_unpack_ext, raw=False, strict_map_key=True)
    except ProtocolError:
        raise
    except Exception as exc:  # msgpack raises several unrelated types for bad input
        raise ProtocolError(f"not a msgpack message: {exc}") from None
    if not isinstance(message, dict) or not isinstance(message.get("type"), str):
        raise ProtocolError(f"a message is a map with a str 'type'; got {type(message).__name__}")
    return message


def require(message: Mapping[str, Any], name: str, kind: type | tuple[type, ...]) -> Any:
    """`message[name]`, checked to be of `kind`; ProtocolError names the field."""
    if name not in message:
        raise ProtocolError(f"{message.get('type')!r} message lacks field {name!r}")
    value = message[name]
    if isinstance(value, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,)):
        raise ProtocolError(f"{message.get('type')!r} field {name!r} must not be a bool")
    if not isinstance(value, kind):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise ProtocolError(
            f"{message.get('type')!r} field {name!r} must be {names}; got {type(value).__name__}"
        )
    return value


def error_reply(request_id: int | None, code: str, message: str) -> dict[str, Any]:
    """The `error` reply to request `request_id`."""
    assert code in ERROR_CODES, code
    return {"type": "error", "id": request_id, "code": code, "message": message}


def raise_for_error(reply: Mapping[str, Any]) -> None:
    """Raise the exception an `error` reply stands for (nothing for other replies)."""
    if reply.get("type") != "error":
        return
    code = str(reply.get("code"))
    raise ERROR_CODES.get(code, RobotError)(f"robot agent: {reply.get('message')} [{code}]")
