"""A job's `perturb` on a real server: recorded in its spec, its stats and its episode files;
an unknown factor or a value out of range is a 422 that lists the factors and ranges."""

from __future__ import annotations

import io

import h5py

from tests.helpers.server import wait_for_job


def test_a_perturbed_job_records_its_factors(client):
    perturb = {"friction_scale": 0.5, "action_delay_steps": 1}
    response = client.post(
        "/api/jobs",
        json={"agent": "expert", "env": "lift_box", "n_rollouts": 2, "seed": 4, "horizon": 5,
              "perturb": perturb},
    )  # fmt: skip
    assert response.status_code == 201, response.text
    job = response.json()
    assert job["spec"]["perturb"] == perturb
    assert job["spec"]["env_args"]["env_kwargs"]["perturb"] == perturb
    assert job["spec"]["transforms"] == [{"kind": "action_delay", "steps": 1}]
    done = wait_for_job(client, job["id"], 120)
    assert done["status"] == "completed"
    stats = client.get(f"/api/jobs/{job['id']}/artifacts/stats.json").json()
    assert stats["Perturb"] == perturb
    data = client.get(f"/api/jobs/{job['id']}/artifacts/episodes/episode_0000.hdf5").content
    with h5py.File(io.BytesIO(data)) as f:
        assert '"perturb": {"friction_scale": 0.5' in f["data"].attrs["env_args"]


def test_a_bad_factor_is_a_422_listing_the_factors(client):
    for perturb, says in (
        ({"gravity": 2}, "unknown factor 'gravity'"),
        ({"light_scale": 7}, "light_scale must be a number in [0, 4]"),
    ):
        response = client.post(
            "/api/jobs", json={"agent": "expert", "env": "lift_box", "perturb": perturb}
        )
        assert response.status_code == 422, response.text
        detail = response.json()["detail"]
        assert says in detail and "object_mass_scale: a number in [0.1, 5]" in detail
