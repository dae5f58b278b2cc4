"""Episodes do what they did: the seeded cases of `tests/helpers/golden.py` (every executor:
`evaluate` with one row and a batch of 16, `collect`, the local and the Ray pool) against
the episodes recorded in `tests/fixtures/golden/episodes.npz`.

On the machine and library versions that recorded them the actions and states must be the
same bit for bit; elsewhere (another CPU's kernels round differently) the outcomes must be
the same and the actions agree to 1e-6.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.helpers.golden import CASES, digest, fingerprint, read_npz, record_case

FIXTURE = Path(__file__).parents[1] / "fixtures" / "golden" / "episodes.npz"


@pytest.fixture(scope="module")
def recorded():
    return read_npz(FIXTURE)


@pytest.mark.parametrize("case", CASES)
def test_seeded_episodes_are_as_recorded(case, recorded, tmp_path):
    if case == "job_ray":
        pytest.importorskip("ray")
    meta, arrays = recorded
    expected = meta["cases"][case]
    episodes = record_case(case, tmp_path)
    assert [(e["demo"], e["seed"], e["success"], len(e["actions"])) for e in episodes] == [
        (x["demo"], x["seed"], x["success"], x["steps"]) for x in expected
    ]
    same_machine = fingerprint() == meta["fingerprint"]
    for i, (episode, want) in enumerate(zip(episodes, expected, strict=True)):
        if same_machine:
            assert digest(episode["actions"]) == want["actions_digest"], f"{case} episode {i}"
            assert digest(episode["states"]) == want["states_digest"], f"{case} episode {i}"
        else:
            np.testing.assert_allclose(
                episode["actions"], arrays[f"{case}/{i}/actions"], rtol=0, atol=1e-6
            )
