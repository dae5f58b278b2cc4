"""What a job may make the server read, fetch or connect to: the server's access policy.

A job names files (`agent`, `replay:`), URLs (`http(s)://`, `hf://` agents) and robot agents
(`robot`, `env_kwargs.robot`). On a lab network these are the client's say-so, so a server
reads, fetches and connects only where its operator allowed (`dexdash serve` flags,
`DEXDASH_*` variables):

- files: the bundled demo, uploads and the server's own runs directory, plus the
  directories of `--checkpoint_dirs`; a path is judged after resolving it (symlinks, `..`),
  before anything is read, so a refusal says nothing about what exists;
- URLs: the hosts of `--allow_agent_urls` (`*`: any host with a public address); a
  loopback, link-local, private or otherwise non-public address is allowed only when the
  host or the address (or a network holding it, `10.0.0.0/8`) is listed explicitly. The
  check is made on the resolved addresses, the connection goes to an address that passed,
  and every redirect is checked again; no proxy is used. `hf://` files are fetched the same
  way, as their Hub URL (`$HF_ENDPOINT`, `dexdash.policy.agents.download.hf_url`), never through
  huggingface_hub's own client;
- robot agents: the `HOST:PORT` entries of `--robot_agents` (`HOST:*`: any port there);
- policy servers (`ws://`, `wss://` agents): the `HOST:PORT` entries of
  `--allow_policy_servers` (`HOST:*`: any port there).

Everything else is an `AccessRefused` (403) naming the flag to change. `dexdash eval` on a
user's own machine does not use this policy.
"""

from __future__ import annotations

import http.client
import ipaddress
import os
import socket
import urllib.parse
import urllib.request
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dexdash.errors import DexdashError
from dexdash.policy.agents.download import hf_endpoint, hf_url
from dexdash.policy.agents.ref import AgentRef

__all__ = ["AccessRefused", "ServerAccess", "hf_endpoint"]

Network = ipaddress.IPv4Network | ipaddress.IPv6Network
Address = ipaddress.IPv4Address | ipaddress.IPv6Address


class AccessRefused(DexdashError, PermissionError):
    """A job names a file, URL or robot agent this server's policy does not allow."""


def _network(entry: str) -> Network | None:
    try:
        return ipaddress.ip_network(entry.strip("[]"), strict=False)
    except ValueError:
        return None


def _address(text: str) -> Address | None:
    try:
        return ipaddress.ip_address(text.strip("[]").split("%", 1)[0])
    except ValueError:
        return None


@dataclass(frozen=True)
class ServerAccess:
    """The access policy of one server (see the module docstring)."""

    roots: tuple[Path, ...]
    url_hosts: frozenset[str]
    url_networks: tuple[Network, ...]
    any_public_host: bool
    robot_agents: frozenset[str]
    policy_servers: frozenset[str] = frozenset()

    @classmethod
    def build(
        cls,
        *,
        runs_dir: Path,
        checkpoint_dirs: Iterable[Path] = (),
        allow_agent_urls: Iterable[str] = (),
        robot_agents: Iterable[str] = (),
        policy_servers: Iterable[str] = (),
    ) -> ServerAccess:
        hosts, networks, any_host = set(), [], False
        for entry in (e.strip().lower() for e in allow_agent_urls):
            if entry == "*":
                any_host = True
            elif (network := _network(entry)) is not None:
                networks.append(network)
            elif entry:
                hosts.add(entry)
        roots = tuple(Path(os.path.realpath(d)) for d in (runs_dir, *checkpoint_dirs))
        return cls(
            roots=roots,
            url_hosts=frozenset(hosts),
            url_networks=tuple(networks),
            any_public_host=any_host,
            robot_agents=frozenset(_robot_key(a) for a in robot_agents),
            policy_servers=frozenset(_robot_key(a) for a in policy_servers),
        )

    # -- files

    def check_file(self, text: str, *, flag: str = "--agent") -> None:
        """Refuse a server path outside the runs directory and `--checkpoint_dirs`. Judged
        on the resolved path and nothing else, so the answer is the same whether or not
        the file exists."""
        try:
            resolved = Path(os.path.realpath(text))
        except (OSError, ValueError):
            resolved = None
        if resolved is not None and any(resolved.is_relative_to(r) for r in self.roots):
            return
        raise AccessRefused(
            f"{flag} {text!r}: this server reads checkpoints and datasets only from its "
            "runs directory, uploads (POST /api/checkpoints) and the directories of "
            "`dexdash serve --checkpoint_dirs` (DEXDASH_CHECKPOINT_DIRS)"
        )

    def check_agent(self, ref: AgentRef) -> None:
        """Refuse an agent that names a file, URL or Hub file this server does not allow."""
        if ref.kind in ("checkpoint", "replay"):
            self.check_file(ref.target)
        elif ref.kind == "url":
            self.check_url(ref.target)
        elif ref.kind == "hf":
            self.check_url(hf_url(ref.target), flag="--agent (hf://, via the Hub's host)")
        elif ref.kind == "policy_server":
            self.check_policy_server(ref.target)

    # -- URLs

    def _listed(self, host: str) -> bool:
        if host in self.url_hosts:
            return True
        address = _address(host)
        return address is not None and any(address in n for n in self.url_networks)

    def check_url(self, url: str, *, flag: str = "--agent") -> None:
        """Refuse a URL whose host this server does not fetch from (before any lookup)."""
        parsed = urllib.parse.urlsplit(url)
        host = (parsed.hostname or "").lower()
        if parsed.scheme not in ("http", "https") or not host:
            raise AccessRefused(f"{flag} {url!r}: only http(s) URLs with a host are fetched")
        if not (self.any_public_host or self._listed(host)):
            raise AccessRefused(
                f"{flag}: this server does not fetch agents from {host!r}; the hosts it "
                "fetches from are set with `dexdash serve --allow_agent_urls` "
                "(DEXDASH_ALLOW_AGENT_URLS)"
            )

    def check_peer(self, host: str, address: str) -> None:
        """Refuse connecting to `address` (a resolved address of `host`) when it is not
        public and neither the host nor the address is listed explicitly."""
        ip = _address(address)
        host = host.lower()
        if ip is not None and ip.is_global and (self.any_public_host or self._listed(host)):
            return
        if host in self.url_hosts or (ip is not None and any(ip in n for n in self.url_networks)):
            return
        raise AccessRefused(
            f"--agent: {host!r} is not at an address this server fetches from; a loopback, "
            "link-local or private address must be listed explicitly in "
            "`dexdash serve --allow_agent_urls` (the host or the address)"
        )

    def resolve(self, host: str, port: int) -> list[tuple[Any, ...]]:
        """The addresses of `host` this server may connect to (all of them must pass)."""
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        except OSError:
            raise AccessRefused(f"--agent: the host {host!r} does not resolve") from None
        for info in infos:
            self.check_peer(host, str(info[4][0]))
        return infos

    def opener(self) -> urllib.request.OpenerDirector:
        """A urllib opener that connects only to allowed addresses, re-checks redirects
        and ignores proxy settings."""
        access = self

        def create_connection(
            address: tuple[str, int],
            timeout: Any = socket._GLOBAL_DEFAULT_TIMEOUT,  # type: ignore[attr-defined]
            source_address: Any = None,
        ) -> socket.socket:
            host, port = address
            error: OSError | None = None
            for family, kind, proto, _, sockaddr in access.resolve(host, port):
                sock = socket.socket(family, kind, proto)
                try:
                    if timeout is not socket._GLOBAL_DEFAULT_TIMEOUT:  # type: ignore[attr-defined]
                        sock.settimeout(timeout)
                    sock.connect(sockaddr)
                    return sock
                except OSError as exc:
                    sock.close()
                    error = exc
            raise error or OSError(f"no address of {host!r} to connect to")

        # http.client sets `_create_connection` per connection; the guarded one replaces it.
        class Http(http.client.HTTPConnection):
            def __init__(self, *args: Any, **kwargs: Any) -> None:
                super().__init__(*args, **kwargs)
                self._create_connection = create_connection

        class Https(http.client.HTTPSConnection):
            def __init__(self, *args: Any, **kwargs: Any) -> None:
                super().__init__(*args, **kwargs)
                self._create_connection = create_connection

        class HttpHandler(urllib.request.HTTPHandler):
            def http_open(self, req: urllib.request.Request) -> http.client.HTTPResponse:
                return self.do_open(Http, req)

        class HttpsHandler(urllib.request.HTTPSHandler):
            def https_open(self, req: urllib.request.Request) -> http.client.HTTPResponse:
                return self.do_open(Https, req)

        class Redirects(urllib.request.HTTPRedirectHandler):
            def redirect_request(
                self, req: Any, fp: Any, code: int, msg: str, headers: Any, newurl: str
            ) -> urllib.request.Request | None:
                access.check_url(newurl, flag="--agent (a redirect)")
                new = super().redirect_request(req, fp, code, msg, headers, newurl)
                if new is not None and new.host != req.host:  # a token stays with its host
                    new.remove_header("Authorization")
                return new

        return urllib.request.build_opener(
            urllib.request.ProxyHandler({}), HttpHandler, HttpsHandler, Redirects
        )

    # -- robot agents

    def check_robot(self, address: str, *, flag: str) -> None:
        """Refuse a robot agent address that is not in `--robot_agents`."""
        key = _robot_key(address)
        host = key.rpartition(":")[0]
        if key in self.robot_agents or f"{host}:*" in self.robot_agents:
            return
        raise AccessRefused(
            f"{flag} {address!r}: this server connects only to the robot agents of "
            "`dexdash serve --robot_agents HOST:PORT[,...]` (DEXDASH_ROBOT_AGENTS)"
        )

    # -- policy servers

    def check_policy_server(self, url: str) -> None:
        """Refuse a `ws://` / `wss://` agent whose HOST:PORT is not in
        `--allow_policy_servers`."""
        try:
            parsed = urllib.parse.urlsplit(url)
            port = parsed.port or (443 if parsed.scheme == "wss" else 80)
        except ValueError:
            parsed, port = None, 0
        host = "" if parsed is None else (parsed.hostname or "").lower()
        if host and (f"{host}:{port}" in self.policy_servers or f"{host}:*" in self.policy_servers):
            return
        raise AccessRefused(
            f"--agent {url!r}: this server evaluates only the policy servers of "
            "`dexdash serve --allow_policy_servers HOST:PORT[,...]` (DEXDASH_ALLOW_POLICY_SERVERS)"
        )


def _robot_key(address: str) -> str:
    """`HOST:PORT` (or `HOST:*`) with the host lower-cased and IPv6 brackets dropped."""
    host, _, port = address.strip().rpartition(":")
    return f"{host.strip('[]').lower()}:{port}"
