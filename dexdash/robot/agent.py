"""`RobotAgent`: the process beside the robot that owns its driver and serves the protocol.

One controller connection drives the robot at a time; monitor connections may e-stop,
release and ask for the status (`dexdash.robot.protocol`). Whatever a client sends, the
agent enforces:

- safety (`dexdash.robot.safety`): workspace box per arm, end-effector speed per period,
  hand joint ranges; every clamp is counted in the step reply;
- timing (`dexdash.robot.timing`): commands on a grid of the configured rate; an action
  whose observation is older than the deadline when it arrives is dropped, and the robot
  keeps the previous command for that period; an observation's age counts from its oldest
  reading, a camera frame included (`late_frames`: frames already past the deadline when
  the observation is sent);
- the e-stop: latched; the robot holds its measured pose and steps are refused until a
  `release` or the next `reset` (which the runner sends only after the operator has
  confirmed the next episode);
- the controller's liveness: when its connection drops or it sends nothing for
  `heartbeat_timeout_s`, the robot holds and the session ends (the client reconnects).

Each connection runs in its own thread (`websockets.sync.server`); this module is the
network side (hello, one controller at a time, the heartbeat, the message loop), and
`dexdash.robot.control` what is done with the robot. Its cameras (`dexdash.robot.cameras`)
give the images and point clouds a controller's hello asks for.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.server import Server, ServerConnection, serve

from dexdash.errors import DexdashError
from dexdash.robot.camera_obs import CameraRig
from dexdash.robot.control import (
    DEFAULT_HEARTBEAT_TIMEOUT_S,
    AgentSettings,
    Refused,
    RobotControl,
    Session,
)
from dexdash.robot.drivers.base import Driver
from dexdash.robot.errors import ProtocolError
from dexdash.robot.protocol import (
    CONTROL_REQUESTS,
    MAX_MESSAGE_BYTES,
    MONITOR_REQUESTS,
    PROTOCOL_VERSION,
    ROLES,
    decode,
    encode,
    error_reply,
    require,
)

__all__ = ["DEFAULT_HEARTBEAT_TIMEOUT_S", "AgentSettings", "RobotAgent", "run_agent"]

HELLO_TIMEOUT_S = 10.0
# WebSocket close codes of the agent's own (4000-4999 are the application's).
CLOSE_HEARTBEAT_LOST = 4001
CLOSE_BUSY = 4002
CLOSE_REFUSED = 4003


def _peer(conn: ServerConnection) -> str:
    try:
        host, port = conn.remote_address[:2]
        return f"{host}:{port}"
    except (TypeError, ValueError, OSError):
        return "unknown peer"


def _stderr(message: str) -> None:
    print(f"dexdash robot-agent: {message}", file=sys.stderr, flush=True)


class RobotAgent:
    """Serves `driver` over the dexdash robot protocol."""

    def __init__(
        self,
        driver: Driver,
        settings: AgentSettings | None = None,
        *,
        cameras: CameraRig | None = None,
        log: Callable[[str], None] = _stderr,
    ) -> None:
        self.settings = settings or AgentSettings()
        self.control = RobotControl(driver, self.settings, cameras=cameras, log=log)
        self._log = log
        self._state_lock = threading.Lock()  # one controller: the check and the claim
        self._server: Server | None = None

    def serve(self, host: str, port: int) -> Server:
        """Start listening (port 0: any free port); `serve_forever()` on the result serves."""
        self._server = serve(
            self._handle,
            host,
            port,
            compression=None,
            max_size=MAX_MESSAGE_BYTES,
            ping_interval=None,  # liveness is the protocol's heartbeat
        )
        return self._server

    @property
    def port(self) -> int:
        assert self._server is not None, "serve() first"
        return int(self._server.socket.getsockname()[1])

    def close(self) -> None:
        """Stop serving, hold the robot and close the driver."""
        if self._server is not None:
            self._server.shutdown()
        self.control.close()

    # -- one connection

    def _handle(self, conn: ServerConnection) -> None:
        peer = _peer(conn)
        try:
            hello = decode(conn.recv(timeout=HELLO_TIMEOUT_S))
            role = self._check_hello(hello)
        except (TimeoutError, ConnectionClosed):
            return
        except Refused as exc:
            self._refuse(conn, error_reply(None, exc.code, str(exc)))
            return
        except ProtocolError as exc:
            self._refuse(conn, error_reply(None, "bad_request", str(exc)))
            return
        rid = hello.get("id")
        session = None
        if role == "control":
            with self._state_lock:
                driving = self.control.session
                if driving is not None:
                    message = f"the robot is driven by {driving.peer}; one controller at a time"
                    self._refuse(conn, error_reply(rid, "busy", message), code=CLOSE_BUSY)
                    return
                try:
                    session, obs_keys = self.control.open_session(peer, hello)
                except Refused as exc:
                    self._refuse(conn, error_reply(rid, exc.code, str(exc)))
                    return
                except (ProtocolError, ValueError, DexdashError) as exc:
                    self._refuse(conn, error_reply(rid, "bad_request", str(exc)))
                    return
                self.control.session = session
            self._log(f"controller {peer} connected")
        else:
            obs_keys = ()
        welcome = {
            "type": "welcome",
            "id": rid,
            "version": PROTOCOL_VERSION,
            "driver": self.control.driver.name,
            "task": self.settings.task,
            "hz": self.settings.hz,
            "deadline_s": self.settings.action_deadline_s,
            "heartbeat_timeout_s": self.settings.heartbeat_timeout_s,
            "obs_keys": list(obs_keys),
            "cameras": list(self.control.cameras.names),
            "model_xml": self.control.driver.model_xml if session is not None else None,
            "estopped": self.control.estopped,
        }
        why = "connection lost"
        try:
            conn.send(encode(welcome))
            why = self._serve(conn, session)
        except ConnectionClosed:
            pass
        finally:
            if session is not None:
                self.control.end_session(session, why)
        if why == "heartbeat lost":
            conn.close(
                CLOSE_HEARTBEAT_LOST,
                f"heartbeat lost: nothing for {self.settings.heartbeat_timeout_s} s; robot holds",
            )

    def _refuse(
        self, conn: ServerConnection, reply: dict[str, Any], *, code: int = CLOSE_REFUSED
    ) -> None:
        try:
            conn.send(encode(reply))
            conn.close(code, reply["code"])
        except ConnectionClosed:
            pass

    def _check_hello(self, hello: dict[str, Any]) -> str:
        if hello["type"] != "hello":
            raise ProtocolError(f"the first message must be 'hello'; got {hello['type']!r}")
        version = require(hello, "version", int)
        if version != PROTOCOL_VERSION:
            raise Refused(
                "version",
                f"this agent speaks protocol version {PROTOCOL_VERSION}; "
                f"the client speaks {version}",
            )
        role = require(hello, "role", str)
        if role not in ROLES:
            raise ProtocolError(f"unknown role {role!r}; valid: {', '.join(ROLES)}")
        return role

    def _serve(self, conn: ServerConnection, session: Session | None) -> str:
        timeout = self.settings.heartbeat_timeout_s if session is not None else None
        allowed = CONTROL_REQUESTS if session is not None else MONITOR_REQUESTS
        while True:
            try:
                data = conn.recv(timeout=timeout)
            except TimeoutError:
                return "heartbeat lost"
            except ConnectionClosed:
                return "connection lost"
            try:
                message = decode(data)
            except ProtocolError as exc:
                conn.send(encode(error_reply(None, "bad_request", str(exc))))
                continue
            kind = message["type"]
            if kind == "heartbeat":
                continue
            if kind not in allowed:
                hint = (
                    "say hello with role 'control' to drive the robot"
                    if session is None
                    else f"requests are {', '.join(allowed)}"
                )
                reply = error_reply(message.get("id"), "not_allowed", f"{kind!r}: {hint}")
            else:
                reply = self.control.handle(session, message)
            conn.send(encode(reply))
            if kind == "bye":
                return "bye"


def run_agent(
    driver: Driver,
    settings: AgentSettings,
    *,
    host: str,
    port: int,
    cameras: CameraRig | None = None,
    log: Callable[[str], None] = _stderr,
) -> None:
    """Serve until SIGINT or SIGTERM, then hold the robot and close the driver and cameras."""
    agent = RobotAgent(driver, settings, cameras=cameras, log=log)
    server = agent.serve(host, port)
    stop = threading.Event()
    previous = {
        sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    thread = threading.Thread(target=server.serve_forever, name="robot-agent", daemon=True)
    thread.start()
    names = agent.control.cameras.names
    log(
        f"listening on {host}:{agent.port} (driver {driver.name}, task {settings.task}, "
        f"{settings.hz:g} Hz, deadline {settings.action_deadline_s * 1000:.0f} ms, "
        f"cameras: {', '.join(names) if names else 'none'})"
    )
    try:
        while not stop.wait(0.2) and thread.is_alive():
            pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        agent.close()
        thread.join(timeout=5.0)
        log("stopped; the robot holds its last pose")
