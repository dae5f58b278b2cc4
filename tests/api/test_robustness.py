"""`/api/robustness` on a real server: the control and each level a job on the same seeds,
the table of the levels against the control (exact McNemar, Holm); listed, cancelled; all
or nothing when a factor or level is bad."""

from __future__ import annotations

from tests.helpers.server import wait_for_group, wait_for_job


def test_a_robustness_run_tables_each_level_against_the_control(client):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 3, "horizon": 60, "seed": 5,
            "factors": {"friction_scale": [0.2], "distractors": [1, 2]}}  # fmt: skip
    response = client.post("/api/robustness", json=body)
    assert response.status_code == 201, response.text
    run = response.json()
    assert [(r["factor"], r["level"]) for r in run["rows"]] == [
        ("friction_scale", 0.2), ("distractors", 1), ("distractors", 2),
    ]  # fmt: skip
    assert run["test"]["name"] == "mcnemar_exact" and run["test"]["correction"] == "holm"
    done = wait_for_group(client, f"/api/robustness/{run['id']}")
    assert done["status"] == "completed" and done["seed"] == 5
    jobs = [done["control"]["job_id"], *(r["job_id"] for r in done["rows"])]
    seeds = []
    for job_id in jobs:
        job = wait_for_job(client, job_id, 60)
        episodes = client.get(f"/api/jobs/{job_id}/episodes").json()["data"]
        seeds.append([e["seed"] for e in episodes])
        assert job["spec"]["seed"] == 5
    assert all(s == seeds[0] for s in seeds)  # every run on the control's seeds
    control = client.get(f"/api/jobs/{jobs[0]}").json()
    assert control["spec"]["perturb"] == {}
    level = client.get(f"/api/jobs/{jobs[1]}").json()
    assert level["spec"]["perturb"] == {"friction_scale": 0.2}
    assert done["control"]["n"] == 3
    for row in done["rows"]:
        assert row["n"] == 3 and row["n_pairs"] == 3
        assert 0.0 <= row["p_value_unadjusted"] <= row["p_value"] <= 1.0
        assert row["delta"] == (row["successes"] - done["control"]["successes"]) / 3
    listed = client.get("/api/robustness").json()
    assert done["id"] in [r["id"] for r in listed["data"]] and listed["count"] >= 1


def test_a_bad_factor_or_level_stores_nothing(client):
    before = client.get("/api/robustness").json()["count"]
    for factors, says in (
        ({"gravity": [2]}, "unknown factor 'gravity'"),
        ({"light_scale": [0.5, 9]}, "light_scale must be a number in [0, 4]"),
        ({"light_scale": []}, "give one level or more"),
    ):
        response = client.post(
            "/api/robustness", json={"agent": "expert", "env": "lift_box", "factors": factors}
        )
        assert response.status_code == 422, response.text
        assert says in response.text
    refused = client.post(
        "/api/robustness",
        json={"agent": "expert", "env": "lift_box", "factors": {"light_scale": [2]},
              "perturb": {"distractors": 1}},
    )  # fmt: skip
    assert refused.status_code == 422 and "drop perturb" in refused.text
    assert client.get("/api/robustness").json()["count"] == before
    assert client.get("/api/robustness/nope").status_code == 404


def test_the_default_grid_and_cancel(client):
    response = client.post(
        "/api/robustness",
        json={"agent": "expert", "env": "lift_box", "n_rollouts": 2, "horizon": 20_000,
              "factors": "default"},
    )  # fmt: skip
    assert response.status_code == 201, response.text
    run = response.json()
    factors = {r["factor"] for r in run["rows"]}
    assert {"object_mass_scale", "light_scale", "action_delay_steps"} <= factors
    cancelled = client.delete(f"/api/robustness/{run['id']}").json()
    assert cancelled["status"] == "cancelled"
    assert all(r["status"] == "cancelled" for r in cancelled["rows"])
