"""Helpers of the robot tests: agents as real subprocesses on loopback, `dexdash eval` runs
against them, and replay datasets to drive them with."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from dexdash.io.hdf5 import DatasetWriter, EpisodeData
from dexdash.sim import BimanualEnv

REPO_ROOT = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 60.0
_LISTENING = re.compile(r"listening on ([\d.]+):(\d+)")


def subprocess_env() -> dict[str, str]:
    python_path = [str(REPO_ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(python_path),
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        "OMP_NUM_THREADS": "1",
    }


def dexdash_process(*args: str, stdout: int = subprocess.PIPE) -> subprocess.Popen:
    """`python -m dexdash ARGS` from the repository, stdin closed, stderr piped."""
    return subprocess.Popen(
        [sys.executable, "-m", "dexdash", *args],
        stdin=subprocess.DEVNULL,
        stdout=stdout,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO_ROOT,
        env=subprocess_env(),
    )


class AgentProcess:
    """`python -m dexdash robot-agent --driver sim ARGS`, started and listening."""

    listening = _LISTENING  # the stderr line that says the port (its last group)
    what = "the robot agent"

    def __init__(self, *args: str, port: int = 0) -> None:
        self._start(
            "robot-agent", "--driver", "sim", "--host", "127.0.0.1", "--port", str(port), *args
        )  # fmt: skip

    def _start(self, *command: str) -> None:
        self.proc = dexdash_process(*command, stdout=subprocess.DEVNULL)
        self.lines: list[str] = []
        self._ready = threading.Event()
        self.port = 0
        threading.Thread(target=self._read, daemon=True).start()
        if not self._ready.wait(START_TIMEOUT_S) or not self.port:
            self.kill()
            raise RuntimeError(f"{self.what} did not start:\n{self.log}")

    def _read(self) -> None:
        for line in self.proc.stderr:  # drained to the end, so the pipe never fills
            self.lines.append(line)
            match = self.listening.search(line)
            if match:
                self.port = int(match.group(match.lastindex or 0))
                self._ready.set()
        self._ready.set()

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    @property
    def log(self) -> str:
        return "".join(self.lines)

    def kill(self) -> None:
        """SIGKILL: the agent vanishes without closing anything (a crash, a power cut)."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=20)

    def stop(self) -> int:
        """SIGTERM: the agent holds the robot, closes its driver and exits."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=20)


def write_demos(path: Path, n_demos: int, n_steps: int, *, dx_m: float = 0.002) -> Path:
    """`n_demos` lift_box demos whose right palm moves `dx_m` along +x per step from home."""
    env = BimanualEnv("lift_box")
    env.reset()
    hold = env.hold_action()
    actions = np.repeat(hold[None], n_steps, axis=0)
    actions[:, 0] += dx_m * np.arange(1, n_steps + 1)
    states = np.zeros((n_steps, 1))
    with DatasetWriter(path, env_args=env.serialize()) as writer:
        for i in range(n_demos):
            writer.write_episode(
                i,
                EpisodeData(
                    actions=actions,
                    states=states,
                    rewards=np.zeros(n_steps),
                    dones=np.zeros(n_steps),
                ),
            )
    return path


def run_eval(*args: str, timeout_s: float = 180.0) -> subprocess.CompletedProcess:
    """`dexdash eval ARGS` to the end: its exit code, stdout and stderr."""
    return run_dexdash("eval", "--no_progress", *args, timeout_s=timeout_s)


def run_dexdash(*args: str, timeout_s: float = 180.0) -> subprocess.CompletedProcess:
    """`python -m dexdash ARGS` to the end."""
    process = dexdash_process(*args)
    try:
        out, err = process.communicate(timeout=timeout_s)
    finally:
        if process.poll() is None:
            process.kill()
    return subprocess.CompletedProcess(process.args, process.returncode, out, err)


def start_eval(*args: str) -> subprocess.Popen:
    return dexdash_process("eval", "--no_progress", *args)
