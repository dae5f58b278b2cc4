"""`RemotePolicy`: a policy served over openpi's websocket protocol (`agent: "ws://HOST:PORT"`).

The client is `openpi-client` itself: its `WebsocketClientPolicy` connects (the handshake,
the api key, the metadata the server sends first) and its packer and `msgpack_numpy` pack
and unpack; a request is its `infer` in two halves, the send and the receive, so that
the rows of a batch send all their requests before waiting for any reply. On connect the
server sends its metadata; each request is one observation dict (mapped by an
`ObsMap`) and each reply a dict whose `actions` is a chunk (H, 46) (or one action (46,)).
A chunk is executed for `action_horizon` steps before the next request, as openpi's
`ActionChunkBroker` does: `--policy_action_horizon`, else the metadata's `action_horizon`,
else H. Each batch row has its own connection, and the rows of a batch send their
requests at once, so a server that batches (`dexdash serve-policy`) answers them with one
forward.

What goes wrong is said, never hidden: a reply of the wrong shape, with NaN or infinity, a
server error (openpi's servers send it as a text frame) or a connection lost mid-episode
is a `PolicyError`, which ends that episode as a rollout exception; a reply slower than
`timeout_s` (`$DEXDASH_POLICY_TIMEOUT_S`, 30 s) too. The next episode of the row connects
again; a server that cannot be reached after `connect_tries` tries, or refuses the token
(`$DEXDASH_POLICY_TOKEN`, sent as openpi's `Authorization: Api-Key`), is a
`PolicyServerUnavailable`, which ends the run.
"""

from __future__ import annotations

import contextlib
import os
import time
import weakref
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dexdash.contract import ACTION_DIM
from dexdash.errors import PolicyError, PolicyServerUnavailable, SpecError
from dexdash.policy.agents.obs_map import SEED_KEY, ObsMap
from dexdash.policy.base import (
    CheckpointInfo,
    Observation,
    check_batch,
    check_row,
    check_rows,
    check_seeds,
)

__all__ = [
    "POLICY_SERVER_ALGO",
    "RemoteOptions",
    "RemotePolicy",
    "check_reply",
    "read_server_info",
    "server_info",
]

POLICY_SERVER_ALGO = "policy_server"  # the algo_name of a served agent's CheckpointInfo
TOKEN_ENV = "DEXDASH_POLICY_TOKEN"
TIMEOUT_ENV = "DEXDASH_POLICY_TIMEOUT_S"
DEFAULT_TIMEOUT_S = 30.0
# openpi-client pins numpy<2, which it does not need: installed without its requirements.
INSTALL_HINT = 'pip install --no-deps openpi-client && pip install "dexdash[serve]"'


def _default_timeout_s() -> float:
    text = os.environ.get(TIMEOUT_ENV)
    if not text:
        return DEFAULT_TIMEOUT_S
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not value > 0:
        raise SpecError(f"${TIMEOUT_ENV} must be seconds > 0; got {text!r}")
    return value


@dataclass(frozen=True)
class RemoteOptions:
    """How a run talks to a policy server: the obs mapping, the steps of each chunk to
    execute (None: the server's `action_horizon`, else the chunk's length), the token, how
    long a reply may take and how often connecting is tried (0.25 s, 0.5 s, ... apart)."""

    obs_map: ObsMap = field(default_factory=ObsMap)
    action_horizon: int | None = None
    token: str | None = field(default_factory=lambda: os.environ.get(TOKEN_ENV) or None)
    timeout_s: float = field(default_factory=_default_timeout_s)
    connect_tries: int = 4

    @classmethod
    def of(cls, run: Any) -> RemoteOptions:
        """The options of an `EvalSpec` or a `RunPlan` (its `policy_obs_map`, a JSON dict
        or None, and `policy_action_horizon`)."""
        return cls(
            obs_map=ObsMap.parse(run.policy_obs_map), action_horizon=run.policy_action_horizon
        )


class _ServerFailed(Exception):
    """A server's error reply (a text frame, openpi's way)."""


def _unpack_error(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _connect(url: str, options: RemoteOptions) -> Any:
    """An openpi `WebsocketClientPolicy` connected to `url` (its metadata read)."""
    import websockets

    try:
        from openpi_client.websocket_client_policy import WebsocketClientPolicy
    except ImportError:
        raise PolicyServerUnavailable(
            f"policy server {url}: ws:// agents need the openpi-client package: {INSTALL_HINT}"
        ) from None

    last = ""
    delay_s = 0.25
    for attempt in range(options.connect_tries):
        if attempt:
            time.sleep(delay_s)
            delay_s *= 2
        try:
            return WebsocketClientPolicy(url, api_key=options.token)
        except websockets.InvalidStatus as exc:
            status = exc.response.status_code
            hint = f" (a wrong or missing token? set ${TOKEN_ENV})" if status in (401, 403) else ""
            raise PolicyServerUnavailable(
                f"policy server {url} refused the connection: HTTP {status}{hint}"
            ) from None
        except websockets.ConnectionClosed as exc:
            reason = exc.rcvd.reason if exc.rcvd is not None else "no close frame"
            last = f"it closed the connection before its metadata ({reason})"
        except (OSError, TimeoutError, websockets.InvalidHandshake, ValueError) as exc:
            last = _unpack_error(exc)
    raise PolicyServerUnavailable(
        f"policy server {url} cannot be reached ({options.connect_tries} tries): {last}"
    )


def check_reply(url: str, reply: Any) -> np.ndarray:
    """The action chunk (H, 46) float64 of a reply, or a PolicyError saying what is wrong."""
    if not isinstance(reply, Mapping) or "actions" not in reply:
        keys = ", ".join(map(str, reply)) if isinstance(reply, Mapping) else type(reply).__name__
        raise PolicyError(f"policy server {url}: the reply has no 'actions' (it has: {keys})")
    actions = np.asarray(reply["actions"])
    if actions.dtype.kind not in "fiu":
        raise PolicyError(
            f"policy server {url}: reply 'actions' is {actions.dtype}; expected numbers"
        )
    if actions.ndim == 1:
        actions = actions[None]
    if actions.ndim != 2 or actions.shape[0] == 0 or actions.shape[1] != ACTION_DIM:
        raise PolicyError(
            f"policy server {url}: reply 'actions' has shape {tuple(np.shape(reply['actions']))}"
            f"; expected (H, {ACTION_DIM}) or ({ACTION_DIM},)"
        )
    actions = actions.astype(np.float64)
    bad = ~np.isfinite(actions)
    if bad.any():
        step, dim = (int(i) for i in np.argwhere(bad)[0])
        what = "NaN" if np.isnan(actions[step, dim]) else "infinity"
        raise PolicyError(
            f"policy server {url}: reply 'actions' holds {what} at chunk step {step}, "
            f"dim {dim} ({int(bad.sum())} value(s) in all)"
        )
    return actions


class _Connection:
    """One batch row's connection and the chunk it executes."""

    def __init__(self, url: str, options: RemoteOptions) -> None:
        self.url, self.options = url, options
        self.client: Any = None
        self.metadata: dict[str, Any] = {}
        self.alive = False
        self._open()
        self.chunk: np.ndarray | None = None
        self.step = 0
        self.seed: int | None = None  # sent with the episode's first request
        self.server_s: list[float] = []  # the replies' server_timing.infer_ms, in seconds
        self.server_taken = 0  # how many of them `take_server_seconds` has handed out

    def _open(self) -> None:
        self.client = _connect(self.url, self.options)
        metadata = self.client.get_server_metadata()
        self.metadata = dict(metadata) if isinstance(metadata, Mapping) else {}
        self.alive = True

    @property
    def horizon(self) -> int | None:
        meta = self.metadata.get("action_horizon")
        horizon = self.options.action_horizon
        if horizon is None and isinstance(meta, int) and not isinstance(meta, bool) and meta > 0:
            horizon = meta
        return horizon

    def queued(self) -> int:
        if self.chunk is None:
            return 0
        horizon = self.horizon or len(self.chunk)
        return max(0, min(horizon, len(self.chunk)) - self.step)

    def take(self) -> list[np.ndarray]:
        """The chunk's actions still to execute, taken: the next step asks the server."""
        queued = self.queued()
        assert self.chunk is not None or queued == 0
        taken = [] if self.chunk is None else list(self.chunk[self.step : self.step + queued])
        self.step += queued
        return taken

    def begin(self, seed: int) -> None:
        if not self.alive:
            self.close()
            self._open()
        self.chunk, self.step, self.seed = None, 0, seed

    def send(self, obs: Observation) -> None:
        """Send the request of `obs` (this row's chunk is used up); `receive` its reply."""
        if not self.alive:
            raise PolicyError(f"policy server {self.url}: the connection was lost earlier")
        try:
            request = self.options.obs_map.apply(obs)
        except ValueError as exc:
            raise PolicyError(str(exc)) from None
        if self.seed is not None:
            request[SEED_KEY] = np.int64(self.seed)
        with self._failures():
            self.client._ws.send(self.client._packer.pack(request))

    def receive(self) -> None:
        """The reply of the request sent: the next chunk (or a PolicyError)."""
        from openpi_client import msgpack_numpy

        with self._failures():
            response = self.client._ws.recv(timeout=self.options.timeout_s)
            if isinstance(response, str):  # openpi's servers send their error as text
                raise _ServerFailed(response)
            reply = msgpack_numpy.unpackb(response)
        self.seed = None
        timing = reply.get("server_timing") if isinstance(reply, Mapping) else None
        if isinstance(timing, Mapping) and isinstance(timing.get("infer_ms"), int | float):
            self.server_s.append(float(timing["infer_ms"]) / 1000.0)
        try:
            self.chunk, self.step = check_reply(self.url, reply), 0
        except PolicyError:
            self.close()  # the next episode starts on a fresh connection (and server session)
            raise

    def next_action(self) -> np.ndarray:
        assert self.chunk is not None
        action = self.chunk[self.step]
        self.step += 1
        return action

    @contextlib.contextmanager
    def _failures(self) -> Iterator[None]:
        """What goes wrong on the wire, as the PolicyError saying so (the connection is
        given up: the next episode connects again)."""
        import msgpack
        import websockets

        try:
            yield
        except PolicyError:
            raise
        except Exception as exc:
            self.close()
            if isinstance(exc, TimeoutError):
                message = f"no reply within {self.options.timeout_s:g} s (${TIMEOUT_ENV})"
            elif isinstance(exc, websockets.ConnectionClosed):
                code = exc.rcvd.code if exc.rcvd is not None else "none"
                reason = (exc.rcvd.reason if exc.rcvd is not None else "") or "no reason given"
                message = f"the connection was lost mid-episode (close code {code}: {reason})"
            elif isinstance(exc, _ServerFailed):
                message = f"the server failed: {str(exc).strip()}"
            elif isinstance(exc, ValueError | TypeError | msgpack.UnpackException):
                message = f"the reply is not msgpack: {_unpack_error(exc)}"
            elif isinstance(exc, OSError):
                message = f"the connection failed: {_unpack_error(exc)}"
            else:
                raise
            raise PolicyError(f"policy server {self.url}: {message}") from None

    def close(self) -> None:
        self.alive = False
        with contextlib.suppress(Exception):  # already closed or broken: nothing to release
            self.client._ws.close()


class RemotePolicy:
    """A `Policy` (and `RowRestartPolicy`, `ChunkedPolicy`) served at `url`; see the
    module docstring. The first connection is opened here, so that a server that is not
    there fails the run before any episode."""

    def __init__(self, url: str, options: RemoteOptions | None = None) -> None:
        self.url = url
        self.options = options or RemoteOptions()
        self._rows: list[_Connection] = [_Connection(url, self.options)]
        self.metadata = self._rows[0].metadata
        # The connections close when the policy is forgotten (a run does not close it).
        weakref.finalize(self, _close_all, self._rows)

    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        """Start `n` episodes, one connection each (kept from the last batch when alive);
        episode `i`'s first request carries `seeds[i]`."""
        seeds = check_seeds(n, seeds)
        for extra in self._rows[n:]:
            extra.close()
        del self._rows[n:]
        while len(self._rows) < n:
            self._rows.append(_Connection(self.url, self.options))
        for i, row in enumerate(self._rows):
            row.begin(seeds[i] if seeds is not None else int.from_bytes(os.urandom(4)) >> 1)

    def restart_row(self, row: int, *, index: int, seed: int) -> None:
        """Start a new episode in `row` (connecting again if its connection was lost)."""
        self._rows[check_row("RemotePolicy", len(self._rows), row)].begin(seed)

    def queued_actions(self, row: int) -> int:
        """The actions of `row`'s chunk still to execute (0: its next step asks the server)."""
        return self._rows[check_row("RemotePolicy", len(self._rows), row)].queued()

    def take_queued(self, row: int) -> list[np.ndarray]:
        """The actions of `row`'s chunk still to execute, taken (see `ChunkedPolicy`)."""
        return self._rows[check_row("RemotePolicy", len(self._rows), row)].take()

    def __call__(self, obs: Observation) -> np.ndarray:
        return self.act_batch([obs])[0]

    def act_batch(self, obs_list: Sequence[Observation]) -> np.ndarray:
        """One action per row (`act_rows` of every row)."""
        check_batch("RemotePolicy", len(self._rows), obs_list)
        return self.act_rows(range(len(self._rows)), obs_list)

    def act_rows(self, rows: Sequence[int], obs_list: Sequence[Observation]) -> np.ndarray:
        """One action for each of `rows`. The rows whose chunk is used up send their
        requests first and then wait for the replies, so that a batching server answers
        them in one forward. A row whose request fails is a `PolicyError` whose
        `row_errors` name it (the other rows' actions in `actions`, in the order of
        `rows`)."""
        rows = check_rows("RemotePolicy", len(self._rows), rows, obs_list)
        actions = np.zeros((len(rows), ACTION_DIM))
        errors: dict[int, str] = {}
        asking = [
            (i, obs) for i, obs in zip(rows, obs_list, strict=True) if not self._rows[i].queued()
        ]
        for step in ("send", "receive"):
            for i, obs in asking:
                if i in errors:
                    continue
                try:
                    row = self._rows[i]
                    row.send(obs) if step == "send" else row.receive()
                except PolicyError as exc:
                    errors[i] = str(exc)
        for k, i in enumerate(rows):
            if i not in errors:
                actions[k] = self._rows[i].next_action()
        if errors:
            message = "; ".join(f"row {i}: {m}" for i, m in sorted(errors.items()))
            if len(self._rows) == 1:
                message = errors[0]
            raise PolicyError(message, row_errors=errors, actions=actions)
        return actions

    def server_seconds(self, row: int = 0) -> tuple[float, ...]:
        """The server times (`server_timing.infer_ms`) of `row`'s replies so far."""
        return tuple(self._rows[check_row("RemotePolicy", len(self._rows), row)].server_s)

    def take_server_seconds(self, row: int = 0) -> tuple[float, ...]:
        """The server times of `row`'s replies since the last call (what the episode loop
        records into the episode's stats; see `dexdash.rollout.runner.server_times`)."""
        conn = self._rows[check_row("RemotePolicy", len(self._rows), row)]
        taken, conn.server_taken = conn.server_taken, len(conn.server_s)
        return tuple(conn.server_s[taken:])

    def close(self) -> None:
        """Close every connection."""
        _close_all(self._rows)


def _close_all(rows: list[_Connection]) -> None:
    for row in rows:
        row.close()


def server_info(url: str, metadata: Mapping[str, Any]) -> CheckpointInfo:
    """What a policy server is, from its metadata: `dexdash serve-policy` says its env
    (with what the policy observes), horizon and obs keys under `"dexdash"`; any other
    server says none of them (give `--env`)."""
    ours = metadata.get("dexdash")
    ours = ours if isinstance(ours, Mapping) else {}
    env_metadata = ours.get("env_metadata")
    if not (isinstance(env_metadata, Mapping) and isinstance(env_metadata.get("env_name"), str)):
        env_metadata = None
    horizon = ours.get("horizon")
    horizon = horizon if isinstance(horizon, int) and not isinstance(horizon, bool) else None
    # What the served policy observes, as a checkpoint's config says it: the env renders
    # its cameras (and cloud) even when the server names no env.
    observes = ours.get("observes")
    config: dict[str, Any] = {}
    shape_metadata: dict[str, Any] = {}
    if isinstance(observes, Mapping) and isinstance(observes.get("modalities"), Mapping):
        config = {"observation": {"modalities": {"obs": dict(observes["modalities"])}}}
        shapes = observes.get("shapes")
        shape_metadata = {"all_shapes": dict(shapes) if isinstance(shapes, Mapping) else {}}
    return CheckpointInfo(
        source=url,
        path=None,
        algo_name=POLICY_SERVER_ALGO,
        env_metadata=None if env_metadata is None else dict(env_metadata),
        obs_keys=(),
        horizon=horizon if horizon and horizon > 0 else None,
        config=config,
        shape_metadata=shape_metadata,
    )


def read_server_info(url: str, options: RemoteOptions | None = None) -> CheckpointInfo:
    """`server_info` of the server at `url` (one connection, closed again)."""
    connection = _Connection(url, options or RemoteOptions())
    try:
        return server_info(url, connection.metadata)
    finally:
        connection.close()
