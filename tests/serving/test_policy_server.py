"""ws:// agents through the real openpi-client, against `dexdash serve-policy` (a real
subprocess, or in this process) and a deliberately bad openpi-protocol server."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("openpi_client")

from dexdash.errors import CheckpointError, PolicyServerUnavailable, SpecError
from dexdash.io.hdf5 import DatasetReader
from dexdash.policy.agents.obs_map import SEED_KEY
from dexdash.policy.agents.remote import RemoteOptions, RemotePolicy
from dexdash.rollout.evaluate import evaluate
from dexdash.serving.policy_server import PolicyServer, ServerOptions, load_served_agent
from tests.helpers.policy_server import BadServer, ServePolicyProcess

HORIZON = 40


def _actions(path, n):
    with DatasetReader(path) as reader:
        return [reader.episode(f"demo_{i}", obs_keys=[]).actions for i in range(n)]


def _rows(result):
    return [
        (e["index"], e["seed"], e["success"], e["steps"], e["error"])
        for e in result.stats["episodes"]
    ]


@pytest.fixture(scope="module")
def served_demo():
    policy, info = load_served_agent("demo", device="cpu")
    with PolicyServer(policy, info, ServerOptions(port=0)) as server:
        yield server


def test_eval_through_serve_policy_matches_direct_eval(tmp_path):
    server = ServePolicyProcess("--agent", "demo", "--device", "cpu")
    try:
        common = {"n_rollouts": 3, "seed": 11, "horizon": HORIZON, "batch_size": 1}
        served = evaluate(agent=server.url, dataset_path=tmp_path / "ws.hdf5", **common)
        direct = evaluate(agent="demo", dataset_path=tmp_path / "direct.hdf5", **common)
    finally:
        server.stop()
    assert _rows(served) == _rows(direct)
    for ws_actions, actions in zip(
        _actions(tmp_path / "ws.hdf5", 3), _actions(tmp_path / "direct.hdf5", 3), strict=True
    ):
        np.testing.assert_allclose(ws_actions, actions, atol=1e-5)
    assert served.stats["Exception_Rate"] == 0.0
    # The server's own time per reply (its server_timing) is in the stats, within the
    # round trip; a policy that is not a server's has none.
    server_mean = served.stats["Policy_Server_Time_Mean_s"]
    assert 0 < server_mean < served.stats["Policy_Latency_P95_s"]
    assert served.stats["Policy_Server_Time_P95_s"] >= server_mean
    assert "Policy_Server_Time_Mean_s" not in direct.stats
    assert all(len(e.policy_server_s) == e.horizon for e in served.episodes)


def test_batched_clients_are_served_in_one_forward(served_demo, tmp_path):
    common = {"n_rollouts": 4, "seed": 3, "horizon": HORIZON, "batch_size": 4}
    before = len(served_demo.batcher.batch_sizes)
    served = evaluate(agent=served_demo.url, dataset_path=tmp_path / "ws.hdf5", **common)
    direct = evaluate(agent="demo", dataset_path=tmp_path / "direct.hdf5", **common)
    assert [r[:4] for r in _rows(served)] == [r[:4] for r in _rows(direct)]
    for a, b in zip(
        _actions(tmp_path / "ws.hdf5", 4), _actions(tmp_path / "direct.hdf5", 4), strict=True
    ):
        np.testing.assert_allclose(a, b, atol=1e-4)
    sizes = served_demo.batcher.batch_sizes[before:]
    assert max(sizes) == 4  # the four rows' requests shared a call
    # Each row records its own replies' server times: one a step.
    assert all(len(e.policy_server_s) == e.horizon for e in served.episodes)


def test_metadata_names_the_env_so_no_env_flag_is_needed(served_demo):
    policy = RemotePolicy(served_demo.url)
    try:
        assert policy.metadata["action_horizon"] == 1
        assert policy.metadata["dexdash"]["env_metadata"]["env_name"] == "lift_box"
        assert policy.metadata["dexdash"]["seed_key"] == SEED_KEY
    finally:
        policy.close()


def test_token_is_required_and_accepted(monkeypatch):
    policy, info = load_served_agent("demo", device="cpu")
    with PolicyServer(policy, info, ServerOptions(port=0, token="s3cret")) as server:
        with pytest.raises(PolicyServerUnavailable, match=r"HTTP 401.*DEXDASH_POLICY_TOKEN"):
            RemotePolicy(server.url, RemoteOptions(token=None))
        monkeypatch.setenv("DEXDASH_POLICY_TOKEN", "s3cret")
        result = evaluate(agent=server.url, n_rollouts=1, seed=0, horizon=5, batch_size=1)
    assert result.stats["Exception_Rate"] == 0.0


def test_server_beyond_loopback_needs_a_token():
    with pytest.raises(Exception, match="needs a token"):
        ServerOptions(host="0.0.0.0")
    ServerOptions(host="0.0.0.0", token="t")


def test_a_full_server_says_so():
    policy, info = load_served_agent("demo", device="cpu")
    with PolicyServer(policy, info, ServerOptions(port=0, max_clients=1)) as server:
        first = RemotePolicy(server.url)
        try:
            with pytest.raises(PolicyServerUnavailable, match=r"full \(1 clients\)"):
                RemotePolicy(server.url, RemoteOptions(connect_tries=1))
        finally:
            first.close()


def test_serve_policy_serves_checkpoints_only_and_never_unpickles(tmp_path):
    import torch

    with pytest.raises(CheckpointError, match="serves checkpoints"):
        load_served_agent("expert")
    evil = tmp_path / "evil.pth"
    torch.save({"model": {}, "algo_name": "bc", "payload": ValueError("x")}, evil)
    with pytest.raises(CheckpointError, match="unsafe unpickling"):
        load_served_agent(str(evil))


def test_a_bad_observation_is_an_error_reply_naming_the_key(served_demo):
    from dexdash.errors import PolicyError

    policy = RemotePolicy(served_demo.url, RemoteOptions(connect_tries=1))
    try:
        policy.start_episode(seeds=[0])
        with pytest.raises(PolicyError, match="object_quat"):
            policy({"robot0_eef_pos": np.zeros(6)})
    finally:
        policy.close()


@pytest.mark.parametrize(
    ("mode", "expected"),
    [
        ("shape", r"reply 'actions' has shape \(1, 7\); expected \(H, 46\)"),
        ("nan", "holds NaN at chunk step 0, dim 20"),
        ("error", "failed: Traceback .*the model is on fire"),
        ("disconnect", "connection was lost mid-episode .*1001: going away"),
        ("slow", "no reply within 0.5 s"),
    ],
)
def test_bad_replies_end_the_episode_as_a_rollout_exception(mode, expected, monkeypatch):
    monkeypatch.setenv("DEXDASH_POLICY_TIMEOUT_S", "0.5")
    with BadServer(mode=mode, after=3, slow_s=2.0) as server:
        result = evaluate(
            agent=server.url, env="lift_box", n_rollouts=2, seed=0, horizon=6, batch_size=1
        )
    episodes = result.stats["episodes"]
    assert [e["exception"] for e in episodes] == [True, False]  # the next episode reconnects
    assert episodes[0]["steps"] == 3
    assert pytest.approx(result.stats["Exception_Rate"]) == 0.5
    import re

    assert re.search(expected, episodes[0]["error"], re.S), episodes[0]["error"]
    assert "PolicyError" in episodes[0]["error"]


def test_a_bad_reply_in_a_batch_ends_only_its_row():
    with BadServer(mode="nan", after=2) as server:
        result = evaluate(
            agent=server.url, env="lift_box", n_rollouts=3, seed=0, horizon=4, batch_size=2
        )
    episodes = result.stats["episodes"]
    assert sum(e["exception"] for e in episodes) == 1
    failed = next(e for e in episodes if e["exception"])
    assert "holds NaN" in failed["error"] and failed["steps"] == 2
    assert all(e["steps"] == 4 for e in episodes if not e["exception"])


def test_a_server_that_stays_away_fails_the_run():
    with BadServer(mode="disconnect", after=2) as server:
        url = server.url
        policy = RemotePolicy(url, RemoteOptions(connect_tries=2))
    policy.start_episode(seeds=[0])
    # the server is gone: the episode's first step fails, the next episode cannot connect
    from dexdash.errors import PolicyError

    with pytest.raises(PolicyError, match="connection"):
        policy({"x": np.zeros(1)})
    with pytest.raises(PolicyServerUnavailable, match=r"cannot be reached \(2 tries\)"):
        policy.start_episode(seeds=[1])


def test_obs_map_chunks_and_seed_reach_the_server():
    obs_map = {
        "robot0_eef_pos": "observation/state",
        "agentview_image": {"key": "observation/image", "resize": [32, 48]},
        "task": {"key": "prompt", "const": "lift the box"},
    }
    with BadServer(chunk=5, metadata={"action_horizon": 3}) as server:
        result = evaluate(
            agent=server.url, env="lift_box", n_rollouts=1, seed=4, horizon=7, batch_size=1,
            env_kwargs={"camera_names": ["agentview"], "camera_height": 64, "camera_width": 64},
            policy_obs_map=obs_map,
        )  # fmt: skip
        requests = list(server.requests)
    assert result.stats["episodes"][0]["steps"] == 7
    assert len(requests) == 3  # steps 0, 3, 6: three of each chunk of five, as the metadata says
    first = requests[0]
    assert set(first) == {"observation/state", "observation/image", "prompt", SEED_KEY}
    assert SEED_KEY not in requests[1]
    assert first["observation/image"].shape == (32, 48, 3)
    assert first["observation/image"].dtype == np.uint8
    assert first["prompt"] == "lift the box"
    from dexdash.seeding import derive_seed

    assert int(first[SEED_KEY]) == derive_seed(4, 0)


def test_policy_action_horizon_overrides_the_metadata():
    with BadServer(chunk=5, metadata={"action_horizon": 3}) as server:
        evaluate(
            agent=server.url, env="lift_box", n_rollouts=1, seed=0, horizon=6, batch_size=1,
            policy_action_horizon=2,
        )  # fmt: skip
        assert len(server.requests) == 3


def test_policy_flags_need_a_policy_server_agent():
    with pytest.raises(SpecError, match="only apply to a policy server agent"):
        evaluate(agent="demo", n_rollouts=1, policy_action_horizon=2)
    with pytest.raises(SpecError, match="'resize' must be"):
        evaluate(agent="ws://127.0.0.1:1", policy_obs_map={"a": {"key": "b", "resize": [0, 2]}})
