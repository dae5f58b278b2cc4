"""What an episode's policy sees, over HTTP on the suite's real server: the vision keys of an
episode, its newest live camera image (from the viewer), and any step's recorded image
(from its HDF5 file), served like its video (no token needed) and with errors that name
what is valid but never a path on the server."""

from __future__ import annotations

import io

import h5py
import numpy as np
from PIL import Image

from tests.helpers.server import wait_for_job

VISION = {
    "camera_names": ["agentview"],
    "pointcloud": True,
    "camera_height": 96,
    "camera_width": 96,
}


def _png(response) -> np.ndarray:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/png"
    return np.asarray(Image.open(io.BytesIO(response.content)))


def test_an_episode_serves_its_live_and_recorded_images(client, server, tmp_path):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 1, "horizon": 40, "seed": 3,
            "dataset_obs": True, "env_kwargs": VISION}  # fmt: skip
    job_id = client.post("/api/jobs", json=body).json()["id"]
    wait_for_job(client, job_id, 120)
    base = f"/api/jobs/{job_id}/episodes/0/observations"
    with server.client(token=None) as anyone:  # like videos: readable without the token
        listing = anyone.get(base).json()
        assert listing["episode_status"] == "completed"
        recorded = {k["key"]: k for k in listing["recorded"]}
        assert recorded["agentview_image"]["shape"] == [96, 96, 3]
        assert recorded["agentview_image"]["camera"] == "agentview"
        assert recorded["pointcloud"] == {
            "key": "pointcloud", "kind": "pointcloud", "camera": None, "shape": [1024, 6],
            "step": None, "url": None,
        }  # fmt: skip
        steps = listing["recorded_steps"]
        assert steps >= 2
        # The viewer received its images while it ran; the newest is kept after its end.
        live = {k["key"]: k for k in listing["live"]}
        assert set(live) == {"agentview_image", "pointcloud"}
        assert 0 <= live["agentview_image"]["step"] <= steps
        latest = anyone.get(live["agentview_image"]["url"])
        assert latest.headers["cache-control"] == "no-store"
        assert _png(latest).shape == (96, 96, 3)
        assert int(latest.headers["x-dexdash-step"]) == live["agentview_image"]["step"]

        hdf5 = client.get(f"/api/jobs/{job_id}/artifacts/episodes/episode_0000.hdf5").content
        (tmp_path / "e.hdf5").write_bytes(hdf5)
        with h5py.File(tmp_path / "e.hdf5") as f:
            stored = f["data/demo_0/obs/agentview_image"][()]
        for step in (0, steps - 1):
            url = recorded["agentview_image"]["url"].replace("{step}", str(step))
            np.testing.assert_array_equal(_png(anyone.get(url)), stored[step])  # PNG: lossless

        missing = anyone.get(f"{base}/agentview_image/steps/{steps}.png")
        assert missing.status_code == 404
        assert f"valid: 0 to {steps - 1}" in missing.json()["detail"]
        unknown = anyone.get(f"{base}/wrist_image/steps/0.png").json()["detail"]
        assert "valid: agentview_image" in unknown
        assert "wrist_image" in anyone.get(f"{base}/wrist_image/latest.png").json()["detail"]
        for detail in (missing.json()["detail"], unknown):
            assert str(server.settings.runs_dir) not in detail  # names, not server paths
        assert anyone.get(f"/api/jobs/{job_id}/episodes/1/observations").status_code == 404
        assert anyone.get("/api/jobs/nosuchjob/episodes/0/observations").status_code == 404
        assert anyone.get(f"{base}/..%2Fx/latest.png").status_code in (404, 422)


def test_a_low_dim_episode_has_no_vision_keys(client):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 1, "horizon": 5, "seed": 0,
            "dataset_obs": True}  # fmt: skip
    job_id = client.post("/api/jobs", json=body).json()["id"]
    wait_for_job(client, job_id, 60)
    listing = client.get(f"/api/jobs/{job_id}/episodes/0/observations").json()
    assert (listing["live"], listing["recorded"], listing["recorded_steps"]) == ([], [], 0)
    response = client.get(f"/api/jobs/{job_id}/episodes/0/observations/agentview_image/latest.png")
    assert response.status_code == 404 and "none (yet)" in response.json()["detail"]
