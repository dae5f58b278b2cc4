"""LeRobot policies as jobs of the real server: a policy folder uploaded as a tar archive
(checked, extracted, validated as a `.pth` upload is, listed, run by a job; archives that
hold no policy, a link, a path outside their folder or an unsupported policy are refused
and nothing is kept), and an `hf://` repository of the server's Hugging Face cache."""

from __future__ import annotations

import io
import json
import tarfile
from pathlib import Path

from dexdash.api import Settings
from tests.api.test_checkpoints import _stored, _upload
from tests.helpers.lerobot import POLICIES, cache_policy
from tests.helpers.server import start_server, wait_for_job


def _archive(folder: Path, *, top: str | None = "pretrained_model", mode: str = "w:gz") -> bytes:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode=mode) as tar:
        for file in sorted(folder.iterdir()):
            tar.add(file, arcname=f"{top}/{file.name}" if top else file.name)
    return buffer.getvalue()


def _with_member(data: bytes, info: tarfile.TarInfo, payload: bytes = b"") -> bytes:
    buffer = io.BytesIO()
    with (
        tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as src,
        tarfile.open(fileobj=buffer, mode="w:gz") as tar,
    ):
        for member in src.getmembers():
            tar.addfile(member, src.extractfile(member))
        tar.addfile(info, io.BytesIO(payload) if payload else None)
    return buffer.getvalue()


def test_an_uploaded_lerobot_policy_archive_is_run_by_a_job(client, server):
    data = _archive(POLICIES / "act")
    response = _upload(client, data, "act_lift.tgz")
    assert response.status_code == 201, response.text
    record = response.json()
    assert record["algo_name"] == "lerobot_act" and record["env_name"] is None
    stored = server.settings.runs_dir / "checkpoints" / record["id"]
    assert (stored / "config.json").is_file() and (stored / "model.safetensors").is_file()
    assert _upload(client, data, "act_lift.tgz").status_code == 200
    flat = _upload(client, _archive(POLICIES / "act", top=None, mode="w"), "act_flat.tar")
    assert flat.status_code == 201 and flat.json()["algo_name"] == "lerobot_act"

    body = {"agent": record["agent"], "env": "lift_box", "n_rollouts": 2, "horizon": 6,
            "seed": 1, "batch_size": 2}  # fmt: skip
    job = client.post("/api/jobs", json=body)
    assert job.status_code == 201, job.text
    done = wait_for_job(client, job.json()["id"], 180)
    assert done["status"] == "completed", done["error"]
    assert done["stats"]["Num_Episode"] == 2 and done["stats"]["Exception_Rate"] == 0.0


def test_archives_without_a_runnable_policy_are_refused_and_nothing_is_kept(
    client, server, tmp_path
):
    good = _archive(POLICIES / "act")
    link = tarfile.TarInfo("pretrained_model/evil")
    link.type, link.linkname = tarfile.SYMTYPE, "/etc/passwd"
    escape = tarfile.TarInfo("../escape.json")
    escape.size = 2
    pi0 = tmp_path / "pi0"
    pi0.mkdir()
    for file in (POLICIES / "act").iterdir():
        (pi0 / file.name).write_bytes(file.read_bytes())
    config = json.loads((pi0 / "config.json").read_text())
    (pi0 / "config.json").write_text(json.dumps({**config, "type": "pi0"}))
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "README.md").write_text("no policy here")
    bomb = tarfile.TarInfo("pretrained_model/model.safetensors")
    bomb.size = 4 << 20  # zeros: a few kilobytes once compressed
    before = _stored(server)
    cases = [
        (_with_member(good, bomb, bytes(bomb.size)), "bomb.tgz", "refused unread"),
        (_with_member(good, link), "link.tgz", "which is not a file or folder"),
        (_with_member(good, escape, b"{}"), "escape.tgz", "outside its folder"),
        (_archive(empty), "empty.tgz", "holds no LeRobot policy folder"),
        (_archive(pi0), "pi0.tgz", "is a LeRobot 'pi0' policy"),
        (b"not a tar archive", "junk.tar.gz", "cannot be read as a tar archive"),
        (good, "policy.zip", "a tar archive ending in .tar.gz, .tgz, .tar"),
    ]
    for data, name, reason in cases:
        response = _upload(client, data, name)
        assert response.status_code == 422, (name, response.text)
        assert reason in response.json()["detail"], (name, response.text)
    assert _stored(server) == before


def test_a_job_runs_an_hf_repository_of_the_servers_cache_and_refuses_an_absent_one(
    tmp_path, monkeypatch
):
    commit = "0123456789abcdef0123456789abcdef01234567"
    cache_policy(tmp_path / "hub", "lab/act_lift", POLICIES / "act", commit=commit, refs=["main"])
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))  # the server's and its workers'
    server = start_server(Settings(runs_dir=tmp_path / "runs", workers=1))
    try:
        with server.client(token=None) as client:
            body = {"agent": "hf://lab/act_lift", "env": "lift_box", "n_rollouts": 1,
                    "horizon": 4, "seed": 1}  # fmt: skip
            job = client.post("/api/jobs", json=body)
            assert job.status_code == 201, job.text
            done = wait_for_job(client, job.json()["id"], 180)
            assert done["status"] == "completed", done["error"]
            absent = client.post("/api/jobs", json={**body, "agent": "hf://lab/other"})
            assert absent.status_code == 422
            assert "not in the local Hugging Face cache" in absent.json()["detail"]
    finally:
        server.stop()
