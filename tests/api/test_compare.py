"""`/api/compare`: exact tests, paired (McNemar) when two jobs ran the same seeds."""

from __future__ import annotations

import pytest

from tests.helpers.server import wait_for_job


def _job(client, *, horizon: int, seed: int, n: int = 6) -> str:
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": n, "horizon": horizon, "seed": seed}
    job_id = client.post("/api/jobs", json=body).json()["id"]
    assert wait_for_job(client, job_id, 180)["status"] == "completed"
    return job_id


@pytest.fixture(scope="module")
def three_jobs(server):
    with server.client() as client:
        # The expert lifts the box within 200 steps and never within 3.
        return (
            _job(client, horizon=200, seed=1),
            _job(client, horizon=3, seed=1),
            _job(client, horizon=3, seed=2),
        )


def test_jobs_on_the_same_seeds_are_compared_pair_by_pair(client, three_jobs):
    good, bad_same_seeds, _ = three_jobs
    data = client.get("/api/compare", params={"job": [good, bad_same_seeds]}).json()
    (pair,) = data["pairs"]
    assert pair["test"] == "mcnemar_exact"
    assert pair["n_pairs"] == 6 and pair["discordant"] == [6, 0]
    # Six discordant pairs all one way: 2 / 2**6, exactly.
    assert pair["p_value"] == pytest.approx(2 / 64, rel=1e-12)
    assert pair["significant"] is True and data["alpha_bonferroni"] == 0.05


def test_jobs_on_other_seeds_get_fishers_exact_test(client, three_jobs):
    good, bad_same_seeds, bad_other_seeds = three_jobs
    data = client.get("/api/compare", params={"job": [good, bad_same_seeds, bad_other_seeds]})
    pairs = {(p["a"], p["b"]): p for p in data.json()["pairs"]}
    unpaired = pairs[(good, bad_other_seeds)]
    assert unpaired["test"] == "fisher_exact" and unpaired["n_pairs"] is None
    # 6/6 against 0/6: the observed table is the most extreme of two: 2 / comb(12, 6).
    assert unpaired["p_value"] == pytest.approx(2 / 924, rel=1e-12)
    assert pairs[(good, bad_same_seeds)]["test"] == "mcnemar_exact"
    # Both failed every episode: nothing discordant, nothing to decide.
    tie = pairs[(bad_same_seeds, bad_other_seeds)]
    assert tie["test"] == "fisher_exact" and tie["p_value"] == 1.0 and not tie["significant"]
    assert data.json()["alpha_bonferroni"] == pytest.approx(0.05 / 3)
