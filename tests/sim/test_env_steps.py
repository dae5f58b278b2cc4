"""The sim env gives back what it did: the seeded steps of `tests/helpers/env_steps.py`
(every task, perturbed, both hand conventions, a real-robot stand-in) against those recorded
in `tests/fixtures/golden/env_steps.json`.

On the machine and library versions that recorded them every state, observation, action and
`hold_action()` must be the same bit for bit; elsewhere (another CPU's kernels round
differently) the number of steps and which of them were clipped must be the same.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.helpers.env_steps import CASES, record_case
from tests.helpers.golden import fingerprint

FIXTURE = Path(__file__).parents[1] / "fixtures" / "golden" / "env_steps.json"


@pytest.fixture(scope="module")
def recorded():
    return json.loads(FIXTURE.read_text())


@pytest.mark.parametrize("case", CASES)
def test_seeded_env_steps_are_as_recorded(case, recorded):
    expected = recorded["cases"][case]
    steps = record_case(case)
    assert len(steps) == len(expected)
    if fingerprint() != recorded["fingerprint"]:
        assert [s[4:6] for s in steps] == [s[4:6] for s in expected]
        return
    for i, (step, want) in enumerate(zip(steps, expected, strict=True)):
        assert step == want, f"{case}: step {i} differs"
