"""`HOST:PORT` addresses of robot agents."""

from __future__ import annotations

DEFAULT_PORT = 8765


def parse_address(address: str) -> tuple[str, int]:
    """`"HOST:PORT"` (IPv6 as `[::1]:PORT`) as `(host, port)`; ValueError says the form."""
    if not isinstance(address, str):
        raise ValueError(
            f"a robot address is HOST:PORT, e.g. 127.0.0.1:{DEFAULT_PORT}; got {address!r}"
        )
    host, sep, port_text = address.strip().rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ValueError(
            f"a robot address is HOST:PORT with a port in 1..65535, e.g. "
            f"127.0.0.1:{DEFAULT_PORT}; got {address!r}"
        )
    return host, int(port_text)


def websocket_uri(address: str) -> str:
    """The agent's websocket URI for `address`."""
    host, port = parse_address(address)
    return f"ws://[{host}]:{port}" if ":" in host else f"ws://{host}:{port}"
