"""ws:// agents as server jobs: allowed only by `--allow_policy_servers`, planned from the
server's metadata, with the obs mapping flowing through the plan to the workers."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("openpi_client")

from dexdash.api.access import AccessRefused, ServerAccess
from dexdash.api.limits import JobLimits
from dexdash.api.schemas import JobCreate
from dexdash.api.submit import prepare_job
from dexdash.policy.agents.ref import AgentRef
from dexdash.rollout.plan import RunPlan
from tests.helpers.policy_server import BadServer


def _access(tmp_path: Path, *servers: str) -> ServerAccess:
    return ServerAccess.build(runs_dir=tmp_path, policy_servers=servers)


def test_a_policy_server_must_be_allowed_explicitly(tmp_path):
    ref = AgentRef.parse("ws://127.0.0.1:9000")
    with pytest.raises(AccessRefused, match="--allow_policy_servers"):
        _access(tmp_path).check_agent(ref)
    with pytest.raises(AccessRefused, match="--allow_policy_servers"):
        _access(tmp_path, "127.0.0.1:9001").check_agent(ref)
    _access(tmp_path, "127.0.0.1:9000").check_agent(ref)
    _access(tmp_path, "127.0.0.1:*").check_agent(ref)
    _access(tmp_path, "gpu-box:443").check_agent(AgentRef.parse("wss://GPU-box/policy"))


def test_a_job_is_planned_from_the_servers_metadata(tmp_path):
    meta = {"dexdash": {"env_metadata": {"env_name": "pick_place", "env_kwargs": {}}}}
    obs_map = {"robot0_eef_pos": "state"}
    with BadServer(metadata=meta) as server:
        body = JobCreate(
            agent=server.url, n_rollouts=2, seed=1, policy_obs_map=obs_map, policy_action_horizon=4
        )
        with pytest.raises(AccessRefused):
            prepare_job(body, limits=JobLimits(), access=_access(tmp_path))
        job = prepare_job(
            body, limits=JobLimits(), access=_access(tmp_path, f"127.0.0.1:{server.port}")
        )
    plan = RunPlan.from_json(job.spec)
    assert plan.agent == server.url and plan.algo_name == "policy_server"
    assert plan.task == "pick_place"
    assert plan.policy_obs_map == obs_map and plan.policy_action_horizon == 4


def test_cli_flags_become_the_jobs_body():
    body = JobCreate.body_of(
        {"policy_obs_map": '{"a": "b"}', "policy_action_horizon": 3, "n_rollouts": 2},
        agent="ws://h:1",
    )
    assert body["policy_obs_map"] == {"a": "b"} and body["policy_action_horizon"] == 3
    JobCreate(**body)


def test_a_ws_job_runs_on_a_real_server_as_direct_evaluation_does(tmp_path):
    """`dexdash serve` (a real uvicorn, its worker pool) runs a job whose agent is a real
    `dexdash serve-policy`: the episodes are those of evaluating the demo directly, and the
    server's own times are in the episode stats."""
    import dexdash
    from tests.helpers.policy_server import ServePolicyProcess
    from tests.helpers.server import shared_settings, start_server, wait_for_job

    policy_server = ServePolicyProcess("--agent", "demo", "--device", "cpu")
    allowed = (f"127.0.0.1:{policy_server.port}",)
    settings = shared_settings(tmp_path / "runs").model_copy(
        update={"allow_policy_servers": allowed}
    )
    server = start_server(settings)
    try:
        with server.client() as client:
            body = {"agent": policy_server.url, "n_rollouts": 2, "seed": 5, "horizon": 30}
            created = client.post("/api/jobs", json=body)
            assert created.status_code == 201, created.text
            job = wait_for_job(client, created.json()["id"], timeout_s=120)
            assert job["status"] == "completed", job
            rows = client.get(f"/api/jobs/{job['id']}/episodes").json()["data"]
    finally:
        server.stop()
        policy_server.stop()
    direct = dexdash.evaluate("demo", n_rollouts=2, seed=5, horizon=30, progress=False)
    assert [(r["seed"], r["success"], r["stats"]["steps"]) for r in rows] == [
        (e.seed, e.success, e.horizon) for e in direct.episodes
    ]
    assert all(r["stats"]["policy_server_mean_s"] > 0 for r in rows)
