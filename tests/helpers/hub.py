"""A stand-in for the Hugging Face Hub and the hosts it redirects to: a real HTTP server on
a loopback address (127.0.0.1 or ::1, never another) answering fixed routes."""

from __future__ import annotations

import http.server
import socket
import threading
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Answer:
    """What a route answers: a status, its headers, its body."""

    status: int = 200
    headers: dict[str, str] = field(default_factory=dict)
    body: bytes = b""


class LoopbackHub:
    """Serves `routes` (path -> Answer) on `address` (loopback only); `requests` records
    (path, headers) of every GET, in order. A context manager."""

    def __init__(self, address: str = "127.0.0.1") -> None:
        if address not in ("127.0.0.1", "::1"):
            raise ValueError(f"loopback addresses only (127.0.0.1, ::1); got {address!r}")
        self.routes: dict[str, Answer] = {}
        self.requests: list[tuple[str, dict[str, str]]] = []
        hub = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                hub.requests.append((self.path, dict(self.headers)))
                answer = hub.routes.get(self.path, Answer(404, body=b"no such route"))
                self.send_response(answer.status)
                for name, value in answer.headers.items():
                    self.send_header(name, value)
                self.send_header("Content-Length", str(len(answer.body)))
                self.end_headers()
                self.wfile.write(answer.body)

            def log_message(self, *args: object) -> None:
                pass

        class Server(http.server.ThreadingHTTPServer):
            address_family = socket.AF_INET6 if ":" in address else socket.AF_INET
            daemon_threads = True

        self._httpd = Server((address, 0), Handler)
        port = self._httpd.server_address[1]
        self.url = f"http://[{address}]:{port}" if ":" in address else f"http://{address}:{port}"
        self._thread = threading.Thread(
            target=self._httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True
        )
        self._thread.start()

    def paths(self) -> list[str]:
        return [path for path, _ in self.requests]

    def close(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5)

    def __enter__(self) -> LoopbackHub:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
