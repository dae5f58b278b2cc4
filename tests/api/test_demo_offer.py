"""A first start offers the bundled demo policy as one ready job."""

from __future__ import annotations

from dexdash.api import Settings
from tests.helpers.server import start_server


def test_an_empty_store_offers_the_demo_job_until_a_job_exists(tmp_path):
    server = start_server(Settings(runs_dir=tmp_path / "runs", workers=1, viewer=False))
    try:
        with server.client(token=None) as client:
            offer = client.get("/api/demo").json()
            assert offer["offer"] is True
            assert offer["job"]["agent"] == "demo" and offer["job"]["video"] is True
            response = client.post("/api/jobs", json=offer["job"])
            assert response.status_code == 201, response.text
            job = response.json()
            assert job["spec"]["algo_name"] == "diffusion_policy"
            assert job["spec"]["env_args"]["env_name"] == "lift_box"
            assert client.get("/api/demo").json()["offer"] is False
            assert client.delete(f"/api/jobs/{job['id']}").status_code == 200
            assert client.get("/api/demo").json()["offer"] is False
            # This server runs without the viewer: it says so, and cannot be asked to show.
            assert client.get("/api/viewer").json() == {
                "enabled": False, "loopback_only": False, "url": None, "port": None,
                "clients": 0, "running": [],
                "showing": None, "frames_received": 0,
            }  # fmt: skip
            response = client.post(
                "/api/viewer/show", json={"job_id": job["id"], "episode_index": 0}
            )
            assert response.status_code == 409 and "--no_viewer" in response.json()["detail"]
    finally:
        server.stop()
