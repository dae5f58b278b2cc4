"""Serving dexdash's policies to other processes: `dexdash serve-policy` (openpi's
websocket protocol, many clients, their requests batched into one forward)."""

from __future__ import annotations

from dexdash.serving.policy_server import PolicyServer, ServerOptions

__all__ = ["PolicyServer", "ServerOptions"]
