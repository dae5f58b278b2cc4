"""`PolicyServer`: any checkpoint dexdash loads, served over openpi's websocket protocol.

The protocol is openpi's (`openpi_client.websocket_client_policy`): on connect the server
sends its metadata, packed with openpi's `msgpack_numpy`; then each binary message is one
observation dict and each reply a dict with `actions`; an error is sent as a text frame
and the connection closed (code 1011), as openpi's own server does.

- Each connection is one episode stream, kept in a row of the policy (its observation
  history, action queue, RNN state, noise generator), so that a served checkpoint acts
  exactly as in-process. Every request is one control step and the reply is that step's
  action, `actions` (1, 46): the metadata's `action_horizon` is 1 (a policy that plans
  chunks still plans them, here). An observation that carries `dexdash/seed` starts a new
  episode in the connection's row with that seed (dexdash's client sends it on an
  episode's first step); a connection's first request without one starts it with a fresh
  seed.
- Requests from different connections that arrive together are answered by one policy
  call (`RowBatcher`: at most `batch_wait_s` of waiting for the sessions that asked in the
  last `ACTIVE_S`, none for a lone client).
- The metadata also says, under `"dexdash"`, the agent, its env (with the cameras and
  cloud its policy observes), horizon and obs keys: `dexdash eval --agent ws://...` needs
  no `--env` then. It also sends what the policy observes (`observes`: its observation
  modalities and their shapes), so that a client renders the cameras of a policy that
  names no env (a LeRobot policy) too.
- Safety: the agent is opened with the safe loader (a checkpoint that needs pickled code
  is refused); messages are msgpack, never pickle; the server binds 127.0.0.1 unless told
  otherwise, refuses to listen beyond loopback without a token unless `insecure`, and
  with a token refuses (HTTP 401) a connection without `Authorization: Api-Key <token>`
  (openpi-client's header) or `Bearer <token>`.
"""

from __future__ import annotations

import asyncio
import hmac
import http
import ipaddress
import secrets
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from dexdash.contract import ACTION_DIM
from dexdash.errors import CheckpointError, DexdashError
from dexdash.policy.agents.obs_map import SEED_KEY
from dexdash.policy.agents.ref import CHECKPOINT_KINDS, AgentRef
from dexdash.policy.base import CheckpointInfo, validate_for_env
from dexdash.serving.batcher import RowBatcher, ServablePolicy

__all__ = ["PolicyServer", "ServerOptions", "load_served_agent"]

MAX_MESSAGE_BYTES = 64 * 1024 * 1024  # an observation with images and a cloud fits
CLOSE_INTERNAL_ERROR = 1011  # openpi's server closes so after sending its error
CLOSE_TRY_AGAIN_LATER = 1013
ACTIVE_S = 0.5  # a session that asked this recently is waited for by a batch


@dataclass(frozen=True)
class ServerOptions:
    """Where and how `dexdash serve-policy` listens."""

    host: str = "127.0.0.1"
    port: int = 8765
    token: str | None = None
    insecure: bool = False
    max_clients: int = 64
    batch_wait_s: float = 0.002

    def __post_init__(self) -> None:
        if self.max_clients < 1:
            raise DexdashError(f"--max_clients must be >= 1; got {self.max_clients}")
        if not 0 <= self.batch_wait_s <= 1:
            raise DexdashError(f"--batch_wait_ms must be in [0, 1000]; got {self.batch_wait_s}")
        if not (self.token or self.insecure or _is_loopback(self.host)):
            raise DexdashError(
                f"--host {self.host}: a policy server beyond loopback needs a token "
                "(--token or $DEXDASH_POLICY_TOKEN), or --insecure"
            )


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def load_served_agent(
    agent: str, *, device: str | None = None, dp_eval_steps: int | None = None
) -> tuple[ServablePolicy, CheckpointInfo]:
    """The agent's policy and info, for serving: checkpoints only (a path, `demo`, a URL,
    `hf://`), opened with the safe loader."""
    from dexdash.policy.agents.loader import open_agent

    ref = AgentRef.parse(agent)
    if ref.kind not in CHECKPOINT_KINDS or ref.kind == "upload":
        raise CheckpointError(
            agent,
            f"serve-policy serves checkpoints (a .pth path, 'demo', an http(s) URL or "
            f"hf://...); {ref.describe()} is run by `dexdash eval` itself",
        )
    opened = open_agent(ref, trust_checkpoint=False)
    policy = opened.policy(device=device, dp_eval_steps=dp_eval_steps)
    if not isinstance(policy, ServablePolicy):
        raise CheckpointError(agent, f"{type(policy).__name__} cannot act for some rows at a time")
    return policy, opened.info


def _metadata(info: CheckpointInfo, *, max_clients: int) -> dict[str, Any]:
    from dexdash.policy.checkpoint.obs_spec import env_kwargs_for_obs

    env_metadata = None
    if info.env_metadata is not None:
        env_metadata = dict(info.env_metadata)
        needs = env_kwargs_for_obs(info.config, info.shape_metadata, where=info.source)
        env_metadata["env_kwargs"] = {**(env_metadata.get("env_kwargs") or {}), **needs}
    return {
        "server": "dexdash serve-policy",
        "action_horizon": 1,
        "action_dim": ACTION_DIM,
        "dexdash": {
            "agent": info.source,
            "algo_name": info.algo_name,
            "env_metadata": env_metadata,
            "horizon": info.horizon,
            "obs_keys": list(info.obs_keys),
            "observes": _observes(info),
            "seed_key": SEED_KEY,
            "max_clients": max_clients,
        },
    }


def _observes(info: CheckpointInfo) -> dict[str, Any]:
    """The policy's observation modalities (robomimic's `observation.modalities.obs`) and
    their shapes: what `env_kwargs_for_obs` reads to say which cameras and cloud to render."""
    from dexdash.policy.checkpoint import config as cfg

    modalities = cfg.get(info.config, "observation.modalities.obs", None) or {}
    keys = {k for ks in modalities.values() for k in ks or ()}
    shapes = info.shape_metadata.get("all_shapes") or {}
    return {
        "modalities": {m: list(ks or ()) for m, ks in modalities.items()},
        "shapes": {k: [int(d) for d in shapes[k]] for k in sorted(keys) if k in shapes},
    }


def _check_obs(info: CheckpointInfo, obs: Any) -> dict[str, Any]:
    """The observation of a request, or a ValueError saying what is wrong with it."""
    if not isinstance(obs, dict):
        raise ValueError(f"a request is an observation dict; got a {type(obs).__name__}")
    seed = obs.pop(SEED_KEY, None)
    if seed is not None and not (isinstance(seed, int | np.integer) and 0 <= int(seed) < 2**63):
        raise ValueError(f"{SEED_KEY} must be an integer >= 0; got {seed!r}")
    for key in info.obs_keys:
        value = obs.get(key)
        if value is not None and np.asarray(value).dtype.kind not in "biuf":
            raise ValueError(f"observation {key!r} must be numbers; got {np.asarray(value).dtype}")
    validate_for_env(info, {k: np.asarray(v) for k, v in obs.items()})
    return {"obs": obs, "seed": None if seed is None else int(seed)}


class PolicyServer:
    """Serves `policy` (see the module docstring): `start()` serves in a thread of its own
    until `close()`."""

    def __init__(
        self, policy: ServablePolicy, info: CheckpointInfo, options: ServerOptions
    ) -> None:
        self.info = info
        self.options = options
        self.metadata = _metadata(info, max_clients=options.max_clients)
        policy.start_episode(options.max_clients, seeds=[0] * options.max_clients)
        self._free_rows = list(range(options.max_clients - 1, -1, -1))
        self._last_request: dict[int, float] = {}  # row -> when its session last asked
        self.batcher = RowBatcher(policy, wait_s=options.batch_wait_s, sessions=self._active)
        self.port = options.port
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Future[None] | None = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host = self.options.host
        return f"ws://{f'[{host}]' if ':' in host else host}:{self.port}"

    # -- running

    async def serve(self, ready: threading.Event | None = None) -> None:
        """Serve until `close()` (or the task is cancelled)."""
        from openpi_client import msgpack_numpy
        from websockets.asyncio.server import serve

        self._loop = asyncio.get_running_loop()
        self._stop = self._loop.create_future()
        self._packed_metadata = msgpack_numpy.packb(self.metadata)
        async with serve(
            self._session,
            self.options.host,
            self.options.port,
            compression=None,
            max_size=MAX_MESSAGE_BYTES,
            process_request=self._authorize,
        ) as server:
            self.port = int(next(iter(server.sockets)).getsockname()[1])
            if ready is not None:
                ready.set()
            await self._stop

    def start(self) -> PolicyServer:
        """Serve in a background thread; returns once listening (`self.port` is known)."""
        ready = threading.Event()
        errors: list[BaseException] = []

        def run() -> None:
            try:
                asyncio.run(self.serve(ready))
            except BaseException as exc:  # told to start(), or printed by the thread
                errors.append(exc)
                ready.set()
                raise

        self._thread = threading.Thread(target=run, name="dexdash-policy-server", daemon=True)
        self._thread.start()
        ready.wait(30)
        if errors:
            raise errors[0]
        return self

    def close(self) -> None:
        """Stop listening, close every connection and stop the batcher."""
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and not loop.is_closed():

            def finish() -> None:
                if not stop.done():
                    stop.set_result(None)

            loop.call_soon_threadsafe(finish)
        if self._thread is not None:
            self._thread.join(timeout=10)
        self.batcher.close()

    def __enter__(self) -> PolicyServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- connections

    def _active(self) -> int:
        """The sessions that asked within `ACTIVE_S`: those a batch may wait for (an idle
        connection, between episodes or forgotten, is not waited for)."""
        since = time.monotonic() - ACTIVE_S
        return sum(1 for t in list(self._last_request.values()) if t >= since)

    def _authorize(self, connection: Any, request: Any) -> Any:
        token = self.options.token
        if not token:
            return None
        given = request.headers.get("Authorization", "")
        scheme, _, value = given.partition(" ")
        if scheme in ("Api-Key", "Bearer") and hmac.compare_digest(value.strip(), token):
            return None
        return connection.respond(
            http.HTTPStatus.UNAUTHORIZED,
            "this policy server needs its token: Authorization: Api-Key <token> "
            "(openpi-client's api_key; dexdash reads $DEXDASH_POLICY_TOKEN)\n",
        )

    async def _session(self, ws: Any) -> None:
        from openpi_client import msgpack_numpy
        from websockets.exceptions import ConnectionClosed

        if not self._free_rows:
            await ws.close(
                CLOSE_TRY_AGAIN_LATER, f"the server is full ({self.options.max_clients} clients)"
            )
            return
        row = self._free_rows.pop()
        started = False
        try:
            await ws.send(self._packed_metadata)
            async for message in ws:
                t0 = time.perf_counter()
                self._last_request[row] = time.monotonic()
                try:
                    if isinstance(message, str):
                        raise ValueError("requests are binary msgpack messages, not text")
                    request = _check_obs(self.info, msgpack_numpy.unpackb(message))
                    seed = request["seed"]
                    if seed is None and not started:
                        seed = secrets.randbits(31)
                    started = True
                    future = self.batcher.submit(row, request["obs"], seed=seed)
                    acted = await asyncio.wrap_future(future)
                except Exception as exc:  # sent to the client, as openpi's server does
                    await ws.send(f"dexdash serve-policy: {type(exc).__name__}: {exc}")
                    await ws.close(CLOSE_INTERNAL_ERROR, "Internal server error")
                    return
                reply = {
                    "actions": acted.action[None],
                    "server_timing": {
                        "infer_ms": acted.infer_s * 1000.0,
                        "batch_size": acted.batch_size,
                        "total_ms": (time.perf_counter() - t0) * 1000.0,
                    },
                }
                await ws.send(msgpack_numpy.packb(reply))
        except ConnectionClosed:
            pass
        finally:
            self._last_request.pop(row, None)
            self._free_rows.append(row)


def describe(server: PolicyServer) -> str:
    """The line `dexdash serve-policy` prints once it listens."""
    info = server.info
    auth = "token required" if server.options.token else "no token"
    return f"dexdash serve-policy: {info.source} ({info.algo_name}) at {server.url} ({auth})"
