"""The server's access policy: which files, URLs and robot agents a job may name."""

from __future__ import annotations

import http.server
import os
import socket
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from dexdash.api.access import AccessRefused, ServerAccess
from dexdash.api.settings import Settings
from dexdash.errors import CheckpointError
from dexdash.policy.agents.download import cached_path, download
from dexdash.policy.agents.ref import AgentRef
from tests.helpers.policies import write_bc_checkpoint


def _access(tmp_path: Path, **kwargs) -> ServerAccess:
    return ServerAccess.build(runs_dir=tmp_path / "runs", **kwargs)


def test_files_are_judged_by_their_resolved_path_alone(tmp_path):
    allowed = tmp_path / "ckpts"
    (allowed / "sub").mkdir(parents=True)
    access = _access(tmp_path, checkpoint_dirs=[allowed])
    for inside in (allowed / "m.pth", allowed / "sub" / "m.pth", tmp_path / "runs" / "x.hdf5"):
        access.check_file(str(inside))  # allowed whether or not the file exists
    outside = tmp_path / "secret.pth"
    outside.write_bytes(b"x")
    (allowed / "link.pth").symlink_to(outside)
    messages = set()
    for path in (outside, tmp_path / "missing.pth", allowed / ".." / "secret.pth",
                 allowed / "link.pth", Path("/etc")):  # fmt: skip
        with pytest.raises(AccessRefused, match="--checkpoint_dirs") as refused:
            access.check_file(str(path))
        messages.add(str(refused.value).replace(repr(str(path)), "PATH"))
    assert len(messages) == 1  # the same answer whether the file exists or not


def test_agents_of_every_kind_are_checked(tmp_path):
    access = _access(tmp_path, checkpoint_dirs=[tmp_path / "ckpts"])
    for ok in ("demo", "expert", "upload:abc", f"{tmp_path}/ckpts/m.pth",
               f"replay:{tmp_path}/ckpts/d.hdf5"):  # fmt: skip
        access.check_agent(AgentRef.parse(ok))
    for refused in ("/etc/m.pth", "replay:/etc/d.hdf5", "http://example.org/m.pth",
                    "hf://owner/repo/m.pth"):  # fmt: skip
        with pytest.raises(AccessRefused):
            access.check_agent(AgentRef.parse(refused))


def test_url_hosts_and_addresses(tmp_path):
    access = _access(tmp_path, allow_agent_urls=["models.example.org", "10.1.0.0/16"])
    access.check_url("https://models.example.org/a.pth")
    access.check_url("http://10.1.2.3:8000/a.pth")
    for url in ("https://other.example.org/a.pth", "http://10.2.0.1/a.pth",
                "file:///etc/passwd", "ftp://models.example.org/a.pth"):  # fmt: skip
        with pytest.raises(AccessRefused):
            access.check_url(url)
    # A listed host may be at any address; an address must be in a listed network.
    access.check_peer("models.example.org", "192.168.1.5")
    access.check_peer("10.1.2.3", "10.1.2.3")
    with pytest.raises(AccessRefused, match="listed explicitly"):
        access.check_peer("10.2.0.1", "10.2.0.1")

    public = _access(tmp_path, allow_agent_urls=["*"])
    public.check_url("https://anything.example.com/a.pth")
    public.check_peer("anything.example.com", "93.184.216.34")
    for host, address in (("localhost", "127.0.0.1"), ("evil.example", "169.254.169.254"),
                          ("evil.example", "10.0.0.1"), ("evil.example", "::1")):  # fmt: skip
        with pytest.raises(AccessRefused, match="listed explicitly"):
            public.check_peer(host, address)


def test_robot_agents(tmp_path):
    access = _access(tmp_path, robot_agents=["robot-pc:8765", "127.0.0.1:*", "[::1]:7000"])
    for ok in ("robot-pc:8765", "ROBOT-PC:8765", "127.0.0.1:1", "[::1]:7000"):
        access.check_robot(ok, flag="robot")
    for refused in ("robot-pc:8766", "10.0.0.1:8765", "[::1]:7001"):
        with pytest.raises(AccessRefused, match="--robot_agents"):
            access.check_robot(refused, flag="robot")


def test_settings_take_comma_separated_lists(monkeypatch, tmp_path):
    monkeypatch.setenv("DEXDASH_CHECKPOINT_DIRS", f"{tmp_path}/a, {tmp_path}/b")
    monkeypatch.setenv("DEXDASH_ALLOW_AGENT_URLS", "models.example.org,10.0.0.0/8")
    monkeypatch.setenv("DEXDASH_ROBOT_AGENTS", "robot:8765")
    settings = Settings()
    assert settings.checkpoint_dirs == (tmp_path / "a", tmp_path / "b")
    assert settings.allow_agent_urls == ("models.example.org", "10.0.0.0/8")
    assert settings.robot_agents == ("robot:8765",)
    with pytest.raises(ValueError, match="HOST:PORT"):
        Settings(robot_agents=("nohost",))
    assert Settings().listens_beyond_loopback is False
    assert Settings(host="0.0.0.0").listens_beyond_loopback is True


class _Files(http.server.SimpleHTTPRequestHandler):
    hits: list[str]

    def log_message(self, *args: object) -> None:
        pass

    def do_GET(self) -> None:
        self.hits.append(self.path)
        if self.path.startswith("/redirect"):
            self.send_response(302)
            self.send_header("Location", "http://127.0.0.2:9/m.pth")
            self.end_headers()
            return
        super().do_GET()


@pytest.fixture
def files(tmp_path) -> Iterator[tuple[str, list[str], Path]]:
    """An HTTP server of tmp_path/served on loopback: (base URL, the paths asked, root)."""
    root = tmp_path / "served"
    root.mkdir()
    hits: list[str] = []
    handler = type("Files", (_Files,), {"hits": hits})
    httpd = http.server.ThreadingHTTPServer(
        ("127.0.0.1", 0), lambda *a: handler(*a, directory=str(root))
    )
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}", hits, root
    httpd.shutdown()
    httpd.server_close()


def test_the_guarded_opener_connects_only_where_allowed(files, tmp_path):
    base, hits, root = files
    write_bc_checkpoint(root / "m.pth")
    cache = tmp_path / "cache"
    public_only = _access(tmp_path, allow_agent_urls=["*"])
    with pytest.raises(AccessRefused, match="listed explicitly"):
        download(f"{base}/m.pth", cache_dir=cache, progress=False, opener=public_only.opener())
    assert hits == []  # refused before connecting
    listed = _access(tmp_path, allow_agent_urls=["127.0.0.1"])
    path = download(f"{base}/m.pth", cache_dir=cache, progress=False, opener=listed.opener())
    assert path.read_bytes() == (root / "m.pth").read_bytes() and hits == ["/m.pth"]
    # A redirect to a host that is not listed is refused, and never followed.
    with pytest.raises(AccessRefused, match="a redirect"):
        download(f"{base}/redirect", cache_dir=cache, progress=False, opener=listed.opener())
    assert not cached_path(f"{base}/redirect", cache).exists()


def test_downloads_are_bounded_and_validated_before_caching(files, tmp_path):
    base, _, root = files
    (root / "big.pth").write_bytes(os.urandom(5000))
    cache = tmp_path / "cache"
    with pytest.raises(CheckpointError, match="5000 bytes is more than the 1000"):
        download(f"{base}/big.pth", cache_dir=cache, progress=False, max_bytes=1000)

    def refuse(path: Path) -> None:
        raise CheckpointError("x", "not a checkpoint")

    with pytest.raises(CheckpointError, match="not a checkpoint"):
        download(f"{base}/big.pth", cache_dir=cache, progress=False, validate=refuse)
    downloads = cache / "downloads"
    assert not downloads.exists() or list(downloads.iterdir()) == []  # nothing kept


def test_a_closed_port_and_an_open_one_are_refused_alike(tmp_path):
    access = _access(tmp_path)  # no URL allowed at all
    with socket.socket() as listening:
        listening.bind(("127.0.0.1", 0))
        listening.listen()
        open_port = listening.getsockname()[1]
        answers = set()
        for port in (open_port, 1):
            with pytest.raises(AccessRefused) as refused:
                access.check_url(f"http://127.0.0.1:{port}/m.pth")
            answers.add(str(refused.value))
    assert len(answers) == 1
