"""Connections to a robot agent: the controller's, and one-shot e-stop / release / status.

`estop(address)` is what an e-stop button calls (an API endpoint, the dashboard): it opens
its own monitor connection, so it works while a job's env holds the controller connection.
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import dataclass
from typing import Any

from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI
from websockets.sync.client import ClientConnection, connect

from dexdash.robot.address import websocket_uri
from dexdash.robot.errors import RobotBusyError, RobotConnectionError
from dexdash.robot.protocol import (
    MAX_MESSAGE_BYTES,
    PROTOCOL_VERSION,
    decode,
    encode,
    raise_for_error,
)

__all__ = ["AgentConnection", "AgentStatus", "estop", "release", "status"]

DEFAULT_CONNECT_TIMEOUT_S = 10.0
DEFAULT_REQUEST_TIMEOUT_S = 5.0
_RETRY_S = 0.2
_HEARTBEAT = encode({"type": "heartbeat"})


def _closed_reason(exc: ConnectionClosed) -> str:
    close = exc.rcvd or exc.sent
    if close is not None and close.reason:
        return close.reason
    return "the connection dropped (agent stopped, or the network failed)"


class AgentConnection:
    """One open, greeted connection; `welcome` is the agent's greeting."""

    def __init__(self, address: str, ws: ClientConnection, welcome: dict[str, Any]) -> None:
        self.address = address
        self.welcome = welcome
        self._ws = ws
        self._next_id = 0
        self._stop = threading.Event()
        self._beats: threading.Thread | None = None
        self.closed = False

    @classmethod
    def open(
        cls,
        address: str,
        *,
        role: str,
        hello: dict[str, Any] | None = None,
        timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
    ) -> AgentConnection:
        """Connect and say hello, retrying refused or busy connections for `timeout_s`.

        A refused connection is an agent not started yet (or restarting); a busy one is a
        controller the agent has not yet noticed is gone (it does within its heartbeat
        timeout). Version and task mismatches fail at once.
        """
        uri = websocket_uri(address)
        message = {
            "type": "hello",
            "id": 0,
            "version": PROTOCOL_VERSION,
            "role": role,
            **(hello or {}),
        }
        deadline = time.monotonic() + timeout_s
        last: Exception | None = None
        while True:
            remaining = deadline - time.monotonic()
            try:
                ws = connect(
                    uri,
                    open_timeout=max(remaining, _RETRY_S),
                    compression=None,
                    max_size=MAX_MESSAGE_BYTES,
                    ping_interval=None,
                    proxy=None,
                )
            except (OSError, InvalidHandshake, TimeoutError) as exc:
                last = exc
            except InvalidURI as exc:
                raise RobotConnectionError(f"robot address {address!r}: {exc}") from None
            else:
                try:
                    ws.send(encode(message))
                    welcome = decode(ws.recv(timeout=max(remaining, _RETRY_S)))
                    raise_for_error(welcome)
                    return cls(address, ws, welcome)
                except RobotBusyError as exc:
                    ws.close()
                    last = exc
                except (ConnectionClosed, TimeoutError, OSError) as exc:
                    ws.close()
                    last = exc
                except BaseException:
                    ws.close()
                    raise
            if time.monotonic() >= deadline:
                kind = RobotBusyError if isinstance(last, RobotBusyError) else RobotConnectionError
                raise kind(
                    f"cannot reach robot agent {address} within {timeout_s:g} s ({last}); start "
                    "it on the robot's computer with `dexdash robot-agent --port PORT`, or check "
                    "the address"
                )
            time.sleep(min(_RETRY_S, max(deadline - time.monotonic(), 0.0)))

    def start_heartbeat(self, interval_s: float) -> None:
        """Send a heartbeat every `interval_s` from a thread until `close()`."""

        def beat() -> None:
            while not self._stop.wait(interval_s):
                try:
                    self._ws.send(_HEARTBEAT)
                except Exception:  # closed: the next request reports it
                    return

        self._beats = threading.Thread(target=beat, name="dexdash-robot-heartbeat", daemon=True)
        self._beats.start()

    def request(
        self, message: dict[str, Any], *, timeout_s: float = DEFAULT_REQUEST_TIMEOUT_S
    ) -> dict[str, Any]:
        """Send a request and return its reply; error replies raise their exception."""
        if self.closed:
            raise RobotConnectionError(f"the connection to robot agent {self.address} is closed")
        self._next_id += 1
        rid = self._next_id
        deadline = time.monotonic() + timeout_s
        try:
            self._ws.send(encode({**message, "id": rid}))
            while True:
                reply = decode(self._ws.recv(timeout=max(deadline - time.monotonic(), 0.0)))
                if reply.get("id") == rid:
                    break
        except TimeoutError:
            self.close()
            raise RobotConnectionError(
                f"robot agent {self.address} did not answer {message['type']!r} within "
                f"{timeout_s:g} s; the connection is closed and the agent holds the robot"
            ) from None
        except ConnectionClosed as exc:
            self.close()
            raise RobotConnectionError(
                f"lost the connection to robot agent {self.address}: {_closed_reason(exc)}; the "
                "agent holds the robot"
            ) from None
        except OSError as exc:
            self.close()
            raise RobotConnectionError(
                f"lost the connection to robot agent {self.address}: {exc}"
            ) from None
        raise_for_error(reply)
        return reply

    def close(self) -> None:
        self.closed = True
        self._stop.set()
        with contextlib.suppress(Exception):  # already gone: nothing left to release
            self._ws.close()


@dataclass(frozen=True)
class AgentStatus:
    """The state of the agent at `address` as its `status` reply gives it: driver, task,
    control rate, action deadline, e-stop."""

    address: str
    driver: str
    task: str
    hz: float
    deadline_s: float
    estopped: bool
    estop_reason: str | None
    controller: str | None
    steps: int
    episodes: int

    @classmethod
    def from_reply(cls, address: str, reply: dict[str, Any]) -> AgentStatus:
        replied = (name for name in cls.__dataclass_fields__ if name != "address")
        return cls(address=address, **{name: reply[name] for name in replied})


def _monitor(address: str, message: dict[str, Any], timeout_s: float) -> AgentStatus:
    conn = AgentConnection.open(address, role="monitor", timeout_s=timeout_s)
    try:
        return AgentStatus.from_reply(address, conn.request(message, timeout_s=timeout_s))
    finally:
        conn.close()


def estop(
    address: str, *, reason: str = "e-stop", timeout_s: float = DEFAULT_REQUEST_TIMEOUT_S
) -> AgentStatus:
    """Latch the agent's e-stop: the robot holds, steps are refused until a release."""
    return _monitor(address, {"type": "estop", "reason": reason}, timeout_s)


def release(address: str, *, timeout_s: float = DEFAULT_REQUEST_TIMEOUT_S) -> AgentStatus:
    """Release a latched e-stop (the robot keeps holding until the next command)."""
    return _monitor(address, {"type": "release"}, timeout_s)


def status(address: str, *, timeout_s: float = DEFAULT_REQUEST_TIMEOUT_S) -> AgentStatus:
    """The agent's driver, task, rate, e-stop and controller."""
    return _monitor(address, {"type": "status"}, timeout_s)
