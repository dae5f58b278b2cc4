"""Fixtures of the robot tests; helpers in tests/helpers/robot.py."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.helpers.robot import AgentProcess, write_demos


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
