"""Fixtures of the robot tests; helpers in robot_fixtures.py."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

# With --import-mode=importlib pytest leaves sys.path alone; the test modules of this
# directory import their shared helpers from robot_fixtures.py.
sys.path.insert(0, str(Path(__file__).parent))

from robot_fixtures import AgentProcess, write_demos


@pytest.fixture
def start_agent() -> Iterator:
    """Start agents with `start_agent(*args, port=0)`; all are stopped at the end."""
    agents: list[AgentProcess] = []

    def start(*args: str, port: int = 0) -> AgentProcess:
        agent = AgentProcess(*args, port=port)
        agents.append(agent)
        return agent

    yield start
    for agent in agents:
        agent.kill()


@pytest.fixture(scope="module")
def agent() -> Iterator[AgentProcess]:
    """One agent with the default settings, shared by a module's tests."""
    process = AgentProcess()
    yield process
    assert process.stop() == 0, process.log


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    return write_demos(tmp_path_factory.mktemp("robot") / "demos.hdf5", n_demos=3, n_steps=400)
