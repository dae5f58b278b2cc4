"""Policy servers for the ws:// tests: `dexdash serve-policy` as a real subprocess, and a
deliberately bad server that speaks openpi's protocol (openpi-client's msgpack_numpy) but
answers wrong in one chosen way."""

from __future__ import annotations

import asyncio
import re
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from openpi_client import msgpack_numpy

from dexdash.sim import BimanualEnv
from tests.helpers.robot import AgentProcess

_SERVING = re.compile(r"at ws://127\.0\.0\.1:(\d+)")


class ServePolicyProcess(AgentProcess):
    """`python -m dexdash serve-policy ARGS --port 0`, started and listening."""

    listening = _SERVING
    what = "dexdash serve-policy"

    def __init__(self, *args: str) -> None:
        self._start("serve-policy", "--port", "0", *args)

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"


@dataclass
class BadServer:
    """An openpi-protocol server that holds the env's present pose (a chunk of `chunk`
    hold actions) and misbehaves as `mode` says in `faults` replies, from a connection's
    request `after` on:

    - "ok": never; "shape": `actions` of shape (chunk, 7); "nan": a NaN in the chunk;
    - "error": openpi's error reply (a text frame, then close 1011);
    - "slow": no reply for `slow_s`; "disconnect": the connection closed (1001).

    Every reply that is sent takes `delay_s` first.

    `requests` keeps every observation received; `metadata` is what it sends on connect."""

    mode: str = "ok"
    after: int = 0
    chunk: int = 1
    slow_s: float = 5.0
    faults: int = 1  # how many replies go wrong
    delay_s: float = 0.0  # how long every reply takes (a slow policy)
    metadata: dict[str, Any] = field(default_factory=dict)
    requests: list[dict[str, Any]] = field(default_factory=list)
    port: int = 0
    _hold: np.ndarray = field(default_factory=lambda: BimanualEnv("lift_box").hold_action())

    def _reply(self, n: int) -> bytes | str | None:
        actions = np.repeat(self._hold[None], self.chunk, axis=0)
        mode = self.mode if n >= self.after and self.faults > 0 else "ok"
        if mode != "ok":
            self.faults -= 1
        if mode == "shape":
            actions = actions[:, :7]
        elif mode == "nan":
            actions[-1, 20] = np.nan
        elif mode == "error":
            return "Traceback (most recent call last):\nValueError: the model is on fire"
        elif mode in ("slow", "disconnect"):
            return None
        return msgpack_numpy.packb({"actions": actions, "server_timing": {"infer_ms": 1.5}})

    async def _session(self, ws: Any) -> None:
        await ws.send(msgpack_numpy.packb(self.metadata))
        n = 0
        async for message in ws:
            self.requests.append(msgpack_numpy.unpackb(message))
            reply = self._reply(n)
            n += 1
            if isinstance(reply, str):
                await ws.send(reply)
                await ws.close(1011, "Internal server error")
                return
            if reply is None:
                if self.mode == "slow":
                    await asyncio.sleep(self.slow_s)
                await ws.close(1001, "going away")
                return
            if self.delay_s:
                await asyncio.sleep(self.delay_s)
            await ws.send(reply)

    async def _serve(self, ready: threading.Event) -> None:
        from websockets.asyncio.server import serve

        self._stop = asyncio.get_running_loop().create_future()
        self._loop = asyncio.get_running_loop()
        async with serve(self._session, "127.0.0.1", self.port, compression=None) as server:
            self.port = next(iter(server.sockets)).getsockname()[1]
            ready.set()
            await self._stop

    def __enter__(self) -> BadServer:
        ready = threading.Event()
        self._thread = threading.Thread(target=asyncio.run, args=(self._serve(ready),))
        self._thread.start()
        assert ready.wait(10)
        return self

    def __exit__(self, *exc: object) -> None:
        self._loop.call_soon_threadsafe(self._stop.set_result, None)
        self._thread.join(timeout=10)
        time.sleep(0.05)

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"
