"""A Ray cluster of several nodes on this machine, as a real multi-node cluster is run: a
head (`ray start --head`, no CPUs, so no actor lands on it) and worker nodes
(`ray start --address ...`) whose processes all run as another Unix user, `NODE_USER`.

Each node is a `ray start --block` process and its descendants, so a node can be lost at
once (`Node.kill`: SIGKILL of every process of it, as when its machine goes) or stopped
(`Node.stop`: SIGTERM, as `ray stop` does). The cluster has its own auth token, temp
directories and ports; `close()` ends every process it started and nothing else.

`prepare_node_user()` needs root: it creates `NODE_USER` (a system user without a home) if
missing, and lets it traverse (ACL `--x`, and read where others may) the directories on the
way to this Python and to the dexdash source, so that it can import them. `.ci/run` runs it
before the tests (`python -m tests.helpers.ray_cluster`).
"""

from __future__ import annotations

import contextlib
import os
import pwd
import secrets
import shutil
import signal
import socket
import stat
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

import dexdash

NODE_USER = "dexdash-node"
REPO_ROOT = Path(dexdash.__file__).resolve().parents[1]
# `ray` as this Python runs it (the `ray` script may be a shim the node's user cannot run).
RAY = (sys.executable, "-m", "ray.scripts.scripts")
_START_S = 120.0  # a bound on a node's start on a loaded machine (a hang guard)
# Lost nodes are noticed within a few seconds (the defaults take about half a minute).
_HEAD_ENV = {
    "RAY_health_check_initial_delay_ms": "1000",
    "RAY_health_check_period_ms": "1000",
    "RAY_health_check_timeout_ms": "1000",
    "RAY_health_check_failure_threshold": "3",
}


def _run(*command: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    if check and result.returncode != 0:
        raise RuntimeError(
            f"{' '.join(command)} exited with {result.returncode}: {result.stderr.strip()}"
        )
    return result


def _import_check(user: str) -> subprocess.CompletedProcess[str]:
    code = "import dexdash.jobs.ray_actor, ray, mujoco; print(dexdash.jobs.ray_actor.__file__)"
    return _run(
        "runuser", "-u", user, "--", "env", f"PYTHONPATH={REPO_ROOT}", sys.executable, "-c", code,
        check=False,
    )  # fmt: skip


def prepare_node_user(user: str = NODE_USER) -> None:
    """Make `user` able to run this Python and import dexdash from `REPO_ROOT` (see the
    module docstring); raises with what is still missing."""
    if os.geteuid() != 0:
        raise PermissionError(f"running nodes as user {user} needs root")
    try:
        pwd.getpwnam(user)
    except KeyError:
        _run("useradd", "--system", "--no-create-home", "--shell", "/usr/sbin/nologin", user)
    needed = {
        Path(sys.executable).resolve(),
        Path(sysconfig.get_paths()["purelib"]),
        Path(sysconfig.get_paths()["platlib"]),
        REPO_ROOT,
    }
    # Parents first: a directory below one the user cannot traverse looks blocked too until
    # that one is opened, and a named ACL entry there would replace the read bit that
    # others have (Python lists the stdlib's directory to import from it).
    directories = sorted({d for path in needed for d in path.parents} | {REPO_ROOT})
    for directory in directories:
        if _run("runuser", "-u", user, "--", "test", "-x", str(directory), check=False).returncode:
            if shutil.which("setfacl") is None:
                raise RuntimeError(
                    f"user {user} cannot traverse {directory}, and setfacl is missing to let it "
                    "(apt-get install acl)"
                )
            others_read = directory.stat().st_mode & stat.S_IROTH
            _run("setfacl", "-m", f"u:{user}:{'rx' if others_read else 'x'}", str(directory))
    result = _import_check(user)
    if result.returncode != 0 or Path(result.stdout.strip()).parents[2] != REPO_ROOT:
        raise RuntimeError(
            f"user {user} cannot import dexdash from {REPO_ROOT} with {sys.executable}: "
            f"{result.stderr.strip() or result.stdout.strip()}"
        )


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _port_flags() -> list[str]:
    """Ports of their own for a node's services (several nodes share this machine)."""
    flags = []
    for flag in (
        "--node-manager-port",
        "--object-manager-port",
        "--dashboard-agent-listen-port",
        "--dashboard-agent-grpc-port",
        "--metrics-export-port",
        "--runtime-env-agent-port",
    ):
        flags += [flag, str(free_port())]
    return flags


class Node:
    """One `ray start --block` process group of the cluster."""

    def __init__(self, name: str, process: subprocess.Popen[bytes], temp_dir: Path) -> None:
        self.name = name
        self.process = process
        self.temp_dir = temp_dir

    def pids(self) -> list[int]:
        """The processes of this node: its `ray start` and every descendant (Ray's workers
        have process groups of their own)."""
        parents: dict[int, int] = {}
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit():
                try:
                    stat = (entry / "stat").read_text()
                except OSError:  # it ended meanwhile
                    continue
                parents[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
        tree = {self.process.pid}
        grew = True
        while grew:
            grew = False
            for pid, parent in parents.items():
                if parent in tree and pid not in tree:
                    tree.add(pid)
                    grew = True
        return sorted(tree)

    @staticmethod
    def _signal(pids: list[int], signum: int) -> None:
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signum)

    def kill(self) -> None:
        """Lose the node at once: SIGKILL to every process of it (raylet, actors, agents)."""
        self._signal(self.pids(), signal.SIGKILL)
        self.process.wait(timeout=30)

    def stop(self, timeout_s: float = 30.0) -> None:
        """Stop the node as `ray stop` would (SIGTERM to its `ray start`), then kill what is
        left of it (found before: an orphan no longer shows whose it was)."""
        tree = self.pids()
        self._signal([self.process.pid], signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(timeout=timeout_s)
        self._signal(sorted(set(tree) | set(self.pids())), signal.SIGKILL)
        if self.process.poll() is None:
            self.process.wait(timeout=30)


class RayCluster:
    """A head on this machine and the worker nodes `add_node` starts (see the module
    docstring); a context manager that ends them all."""

    def __init__(self, *, user: str = NODE_USER) -> None:
        self.user = user
        self.token = secrets.token_hex(32)
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        # Outside any 0700 test directory: the nodes write their logs in theirs.
        self._root = Path(tempfile.mkdtemp(prefix="dexdash-ray-cluster-"))
        self._root.chmod(0o755)
        self.nodes: list[Node] = []
        self._log_files: list[object] = []

    def env(self, **extra: str) -> dict[str, str]:
        return {
            **os.environ,
            "RAY_AUTH_TOKEN": self.token,
            "RAY_USAGE_STATS_ENABLED": "0",
            "PYTHONPATH": str(REPO_ROOT),
            **extra,
        }

    def _start(self, name: str, command: list[str], env: dict[str, str], temp_dir: Path) -> Node:
        log = open(self._root / f"{name}.log", "wb")  # noqa: SIM115 (closed in close())
        self._log_files.append(log)
        process = subprocess.Popen(
            command, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
        node = Node(name, process, temp_dir)
        self.nodes.append(node)
        return node

    def start_head(self) -> Node:
        temp_dir = self._root / "head"
        command = [
            *RAY, "start", "--head", "--block", "--num-cpus", "0",
            "--port", str(self.port), "--temp-dir", str(temp_dir),
            "--include-dashboard", "false", "--disable-usage-stats", *_port_flags(),
        ]  # fmt: skip
        head = self._start("head", command, self.env(**_HEAD_ENV), temp_dir)
        deadline = time.monotonic() + _START_S
        while True:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.port)) == 0:
                    return head
            if head.process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the Ray head did not start: {self.log('head')}")
            time.sleep(0.2)

    def add_node(self, name: str, *, cpus: int = 1, gpus: int = 0) -> Node:
        """Start a worker node of `cpus` CPUs (and `gpus` GPUs, as Ray counts them: none
        need be there) whose processes run as `self.user`; the head sees it a moment
        after."""
        temp_dir = self._root / name
        temp_dir.mkdir()
        uid = pwd.getpwnam(self.user).pw_uid
        os.chown(temp_dir, uid, -1)
        command = [
            "runuser", "-u", self.user, "--", "env", *self._node_env(temp_dir),
            *RAY, "start", "--block", "--address", self.address,
            "--num-cpus", str(cpus), "--num-gpus", str(gpus), "--temp-dir", str(temp_dir),
            "--disable-usage-stats",
            *_port_flags(),
        ]  # fmt: skip
        return self._start(name, command, dict(os.environ), temp_dir)

    def _node_env(self, temp_dir: Path) -> list[str]:
        env = {
            "RAY_AUTH_TOKEN": self.token,
            "RAY_USAGE_STATS_ENABLED": "0",
            "PYTHONPATH": str(REPO_ROOT),
            "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
            "HOME": str(temp_dir),  # the user has no home of its own
        }
        return [f"{k}={v}" for k, v in env.items()]

    def log(self, name: str) -> str:
        path = self._root / f"{name}.log"
        return path.read_text(errors="replace")[-4000:] if path.is_file() else "(no log)"

    def close(self) -> None:
        for node in reversed(self.nodes):
            node.stop(timeout_s=10.0)
        for log in self._log_files:
            log.close()  # type: ignore[attr-defined]
        shutil.rmtree(self._root, ignore_errors=True)

    def __enter__(self) -> RayCluster:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


if __name__ == "__main__":
    prepare_node_user()
    print(f"user {NODE_USER} can import dexdash from {REPO_ROOT}")
