"""A minimal viser websocket client for tests: it speaks viser's wire protocol, as the
browser does, and keeps the scene and GUI state the server sent it.

Server -> client: each websocket message is [u64 msgpack size][u64 zstd size][zstd(msgpack
{"messages", "binaryBufferLengths"})], then the binary buffers, each 8-byte aligned; numpy
arrays in the messages are placeholders {"__binary_index": i, "dtype": ...}.
Client -> server: plain msgpack of one message dict with its "type".
A client counts as connected once it has reported its camera (`ViewerCameraMessage`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np
import viser
import zstandard
from viser import _messages
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect


def decode_ws_message(raw: bytes) -> list[dict[str, Any]]:
    """The viser messages in one websocket message, numpy arrays in place."""
    size = int.from_bytes(raw[:8], "little")
    zsize = int.from_bytes(raw[8:16], "little")
    inner = msgspec.msgpack.decode(
        zstandard.ZstdDecompressor().decompress(raw[16 : 16 + zsize], max_output_size=size)
    )
    offset = 16 + zsize
    buffers = []
    for length in inner["binaryBufferLengths"]:
        offset += (8 - offset % 8) % 8
        buffers.append(raw[offset : offset + length])
        offset += length

    def resolve(value: Any) -> Any:
        if isinstance(value, dict):
            if "__binary_index" in value and "dtype" in value:
                return np.frombuffer(buffers[value["__binary_index"]], dtype=value["dtype"])
            return {k: resolve(v) for k, v in value.items()}
        if isinstance(value, list):
            return [resolve(v) for v in value]
        return value

    return [resolve(m) for m in inner["messages"]]


@dataclass
class Node:
    """A batched mesh handle as the client knows it."""

    kind: str
    positions: np.ndarray
    wxyzs: np.ndarray
    updates: int = 0  # position updates received since it was created


@dataclass
class Gui:
    kind: str
    label: str | None
    value: Any
    props: dict[str, Any] = field(default_factory=dict)


class ViserTestClient:
    """Connects to a viser server, reports a camera, and records what it is sent."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self._ws = connect(
            f"ws://{host}:{port}",
            subprotocols=[f"viser-v{viser.__version__}"],
            max_size=None,
            open_timeout=10,
        )
        self.lock = threading.Condition()
        self.nodes: dict[str, Node] = {}
        self.gui: dict[str, Gui] = {}
        self.bytes_received = 0
        self.ws_messages = 0
        self.created = 0  # batched mesh handles created (a scene build creates many)
        self.removed = 0
        self.pose_updates: list[tuple[float, str, np.ndarray]] = []  # (t, name, positions)
        self.scene_bytes: int | None = None  # received up to the first pose update
        self.closed = False
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.send(
            _messages.ViewerCameraMessage(
                wxyz=(1.0, 0.0, 0.0, 0.0),
                position=(2.0, 0.0, 1.5),
                fov=1.0,
                near=0.01,
                far=100.0,
                image_height=480,
                image_width=640,
                look_at=(0.4, 0.0, 0.75),
                up_direction=(0.0, 0.0, 1.0),
            )
        )

    def send(self, message: _messages.Message) -> None:
        self._ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))

    def close(self) -> None:
        self._ws.close()
        self._reader.join(timeout=5)

    def drop(self) -> None:
        """Vanish mid-stream, without a closing handshake (a killed browser tab)."""
        self._ws.socket.close()
        self._reader.join(timeout=5)

    def _read(self) -> None:
        try:
            while True:
                raw = self._ws.recv()
                assert isinstance(raw, bytes)
                messages = decode_ws_message(raw)
                with self.lock:
                    self.bytes_received += len(raw)
                    self.ws_messages += 1
                    for message in messages:
                        self._apply(message)
                    self.lock.notify_all()
        except (ConnectionClosed, OSError):
            with self.lock:
                self.closed = True
                self.lock.notify_all()

    def _apply(self, m: dict[str, Any]) -> None:
        kind = m["type"]
        if kind in ("BatchedGlbMessage", "BatchedMeshesMessage"):
            props = m["props"]
            self.nodes[m["name"]] = Node(
                kind,
                np.asarray(props["batched_positions"]).reshape(-1, 3),
                np.asarray(props["batched_wxyzs"]).reshape(-1, 4),
            )
            self.created += 1
        elif kind == "RemoveSceneNodeMessage":
            if self.nodes.pop(m["name"], None) is not None:
                self.removed += 1
        elif kind == "SceneNodeUpdateMessage":
            node = self.nodes.get(m["name"])
            updates = m["updates"]
            if node is None:
                return
            if "batched_positions" in updates:
                node.positions = np.asarray(updates["batched_positions"]).reshape(-1, 3)
                node.updates += 1
                self.pose_updates.append((time.monotonic(), m["name"], node.positions))
                if self.scene_bytes is None:
                    self.scene_bytes = self.bytes_received
            if "batched_wxyzs" in updates:
                node.wxyzs = np.asarray(updates["batched_wxyzs"]).reshape(-1, 4)
        elif kind.startswith("Gui") and "uuid" in m and "props" in m:
            props = m["props"]
            value = m.get("value", props.get("_markdown"))
            self.gui[m["uuid"]] = Gui(kind, props.get("label"), value, dict(props))
        elif kind == "GuiUpdateMessage":
            gui = self.gui.get(m["uuid"])
            if gui is None:
                return
            for key, value in m["updates"].items():
                if key in ("value", "_markdown"):
                    gui.value = value
                elif key == "label":
                    gui.label = value
                else:
                    gui.props[key] = value
        elif kind == "GuiRemoveMessage":
            self.gui.pop(m["uuid"], None)

    # -- queries

    def wait_for(self, condition: Callable[[ViserTestClient], Any], timeout_s: float = 30.0) -> Any:
        """Wait until `condition(self)` is truthy (checked under the lock); return it."""
        deadline = time.monotonic() + timeout_s
        with self.lock:
            while True:
                result = condition(self)
                if result:
                    return result
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"condition not met within {timeout_s} s")
                self.lock.wait(min(remaining, 0.1))

    def find_gui(self, kind: str, label: str | None = None) -> tuple[str, Gui]:
        for uuid, gui in self.gui.items():
            if gui.kind == kind and (label is None or gui.label == label):
                return uuid, gui
        raise KeyError(
            f"no {kind} {label!r}; have {[(g.kind, g.label) for g in self.gui.values()]}"
        )

    def options(self, label: str) -> tuple[str, ...]:
        """The options of the dropdown `label` (none before it arrived)."""
        for gui in self.gui.values():
            if gui.kind == "GuiDropdownMessage" and gui.label == label:
                return tuple(gui.props["options"])
        return ()

    def overlay(self) -> str:
        texts = [g.value for g in self.gui.values() if g.kind == "GuiMarkdownMessage"]
        return texts[0] if texts else ""

    def set_gui(self, kind: str, label: str, value: Any) -> None:
        """Change a GUI input as a user would (a dropdown choice, a slider, a click)."""
        with self.lock:
            uuid, _ = self.find_gui(kind, label)
        self.send(_messages.GuiUpdateMessage(uuid, {"value": value}))

    def body_position(self, body: str) -> np.ndarray | None:
        """The world position of a body drawn alone in its handle (`/bodies/<body>/group0`)."""
        node = self.nodes.get(f"/bodies/{body}/group0")
        return None if node is None else node.positions[0].copy()
