"""Agent resolution: paths, expert, replay, URLs (real loopback server), hf://, env helpers."""

from __future__ import annotations

import http.server
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from dexdash.errors import CheckpointError, DexdashError
from dexdash.policy import (
    EnvBoundPolicy,
    ExpertAgent,
    ExpertPolicy,
    bind_policy,
    env_from_checkpoint,
    load_agent,
    validate_for_env,
)
from dexdash.policy.agents.download import CACHE_ENV, cached_path
from dexdash.policy.algos.diffusion_policy.policy import DiffusionPolicy
from tests.helpers.policies import ENV_ARGS, make_obs, write_dp_checkpoint


class _Server:
    """A real HTTP server on a free loopback port serving `root`, counting GET requests."""

    def __init__(self, root: Path) -> None:
        requests: list[str] = []

        class Handler(http.server.SimpleHTTPRequestHandler):
            def __init__(self, *args, **kwargs):
                super().__init__(*args, directory=str(root), **kwargs)

            def do_GET(self):
                requests.append(self.path)
                if self.path == "/truncated.pth":
                    self.send_response(200)
                    self.send_header("Content-Length", "1000")
                    self.end_headers()
                    self.wfile.write(b"PK\x03\x04 only a little")
                    return
                super().do_GET()

            def log_message(self, *args):
                pass

        self.requests = requests
        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self.thread = threading.Thread(
            target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True
        )
        self.thread.start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=5)


@pytest.fixture
def server(tmp_path):
    root = tmp_path / "served"
    root.mkdir()
    write_dp_checkpoint(root / "dp.pth")
    srv = _Server(root)
    yield srv
    srv.close()


def test_url_is_downloaded_once_then_served_from_the_cache(server, tmp_path):
    cache = tmp_path / "cache"
    url = f"{server.url}/dp.pth"
    policy, info = load_agent(url, device="cpu", cache_dir=cache, progress=False)
    assert isinstance(policy, DiffusionPolicy)
    assert info.source == url and info.path == cached_path(url, cache)
    assert info.path.read_bytes() == (tmp_path / "served" / "dp.pth").read_bytes()
    assert server.requests == ["/dp.pth"]
    load_agent(url, device="cpu", cache_dir=cache, progress=False)
    assert server.requests == ["/dp.pth"]
    assert [p.name for p in (cache / "downloads").iterdir()] == [info.path.name]


def test_cache_dir_comes_from_the_environment(server, tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "env_cache"))
    _, info = load_agent(f"{server.url}/dp.pth", device="cpu", progress=True)
    assert info.path.parent == tmp_path / "env_cache" / "downloads"


def test_download_errors_leave_nothing_in_the_cache(server, tmp_path):
    cache = tmp_path / "cache"
    with pytest.raises(CheckpointError, match="HTTP 404"):
        load_agent(f"{server.url}/missing.pth", cache_dir=cache, progress=False)
    with pytest.raises(CheckpointError, match=r"download (incomplete|interrupted)"):
        load_agent(f"{server.url}/truncated.pth", cache_dir=cache, progress=False)
    assert list((cache / "downloads").iterdir()) == []


def test_downloaded_files_get_the_safe_loader(server, tmp_path):
    evil = tmp_path / "served" / "evil.pth"
    torch.save({"payload": ExpertAgent()}, evil)
    with pytest.raises(CheckpointError, match="unsafe unpickling"):
        load_agent(f"{server.url}/evil.pth", cache_dir=tmp_path / "cache", progress=False)


def test_hf_files_resolve_through_huggingface_hub(tmp_path, monkeypatch):
    constants = pytest.importorskip("huggingface_hub.constants")
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)  # no network here: the local cache
    cache = tmp_path / "cache"
    repo = cache / "hf" / "models--owner--repo"
    commit = "0123456789abcdef0123456789abcdef01234567"
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(commit)
    snapshot = repo / "snapshots" / commit / "ckpts"
    snapshot.mkdir(parents=True)
    write_dp_checkpoint(snapshot / "dp.pth")
    policy, info = load_agent("hf://owner/repo/ckpts/dp.pth", device="cpu", cache_dir=cache)
    assert isinstance(policy, DiffusionPolicy)
    assert info.source == "hf://owner/repo/ckpts/dp.pth"
    with pytest.raises(CheckpointError, match="Hugging Face Hub failed: LocalEntryNotFoundError"):
        load_agent("hf://owner/other@v1/dp.pth", cache_dir=cache)
    with pytest.raises(CheckpointError, match="expected hf://<owner>/<repo>"):
        load_agent("hf://owner", cache_dir=cache)
    # Without a file, hf://<owner>/<repo> is a LeRobot policy of the local Hugging Face cache.
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    with pytest.raises(CheckpointError, match="is not in the local Hugging Face cache"):
        load_agent("hf://owner/repo", cache_dir=cache)


def test_hf_without_huggingface_hub_says_what_to_install(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "huggingface_hub", None)  # as if not installed
    with pytest.raises(CheckpointError, match="pip install huggingface_hub"):
        load_agent("hf://owner/repo/dp.pth", cache_dir=tmp_path)


def test_unknown_agent_lists_the_forms(tmp_path):
    with pytest.raises(CheckpointError) as err:
        load_agent(tmp_path / "nope.pth")
    assert "no such file" in str(err.value) and "'replay:<dataset.hdf5>'" in str(err.value)


def test_dp_eval_steps_only_for_diffusion(bc_path, dataset):
    for agent in (bc_path, "expert", f"replay:{dataset}"):
        with pytest.raises(CheckpointError, match="dp_eval_steps only applies to diffusion"):
            load_agent(agent, dp_eval_steps=5)


def test_expert_must_be_bound_to_an_env():
    from dexdash.env import make_env

    agent, info = load_agent("expert")
    assert isinstance(agent, EnvBoundPolicy) and info.algo_name == "expert" and info.path is None
    with pytest.raises(DexdashError, match="bind it to the env"):
        agent.start_episode()
    env = make_env("lift_box")
    policy = bind_policy(agent, env)
    assert isinstance(policy, ExpertPolicy)
    obs = env.reset()
    policy.start_episode()
    action = policy(obs)
    assert action.shape == (46,) and np.all(np.isfinite(action))
    validate_for_env(info, obs)

    envs = [make_env("lift_box"), make_env("pick_place")]
    batch = agent.bind(envs)
    observations = [e.reset() for e in envs]
    batch.start_episode(2)
    assert batch.act_batch(observations).shape == (2, 46)


def test_bind_policy_returns_other_policies_unchanged(dp_path):
    policy, _ = load_agent(dp_path, device="cpu")
    assert bind_policy(policy, object()) is policy


def test_env_from_checkpoint_rebuilds_the_training_env(dp_path):
    env, raw = env_from_checkpoint(ckpt_path=dp_path)
    assert env.task.name == ENV_ARGS["env_name"]
    assert raw["env_metadata"] == ENV_ARGS
    policy, info = load_agent(dp_path, device="cpu")
    obs = env.reset()
    validate_for_env(info, obs)
    policy.start_episode()
    assert policy(obs).shape == (46,)
    other, _ = env_from_checkpoint(raw, env_name="pick_place", hand_convention="radians")
    assert other.task.name == "pick_place" and other.hand_convention == "radians"
    with pytest.raises(ValueError, match="needs ckpt_dict or ckpt_path"):
        env_from_checkpoint()


def test_observation_from_a_real_env_feeds_the_policy(dp_path):
    env, _ = env_from_checkpoint(ckpt_path=dp_path)
    policy, _ = load_agent(dp_path, device="cpu", dp_eval_steps=2)
    policy.start_episode()
    obs = env.reset()
    for _ in range(3):
        obs = env.step(policy(obs))[0]
    assert set(make_obs()) <= set(obs)


def test_importing_dexdash_policy_is_light():
    code = (
        "import sys, dexdash, dexdash.policy; "
        "heavy = [m for m in ('torch', 'diffusers', 'h5py') if m in sys.modules]; "
        "assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).parents[2])


def test_cached_name_separates_urls(tmp_path):
    a = cached_path("http://a.example/x/dp.pth", tmp_path)
    b = cached_path("http://b.example/x/dp.pth", tmp_path)
    assert a != b and a.name.endswith("-dp.pth") and b.name.endswith("-dp.pth")


@pytest.mark.parametrize("demo", ["demo", "demo_vision"])
def test_a_diffusion_policy_takes_its_weights_without_initialising_its_network(demo):
    """Built on the meta device, its network holds what a network built on the CPU holds
    once the checkpoint's weights are copied in (the same values, dtypes and strides), and
    no random initialisation was drawn: torch's global generator is untouched."""
    from dexdash.policy.agents.files import demo_checkpoint_path
    from dexdash.policy.algos.diffusion_policy.config import checked_network
    from dexdash.policy.algos.diffusion_policy.policy import build_nets
    from dexdash.policy.checkpoint.file import load_checkpoint
    from dexdash.policy.checkpoint.obs_spec import obs_spec
    from dexdash.policy.checkpoint.weights import load_weights
    from dexdash.policy.nn.obs_encoder import vision_encoder

    ckpt = load_checkpoint(demo_checkpoint_path(demo))
    torch.manual_seed(0)
    drawn_before = torch.get_rng_state()
    built = DiffusionPolicy.from_checkpoint(ckpt).nets.state_dict()
    assert torch.equal(torch.get_rng_state(), drawn_before)
    spec = obs_spec(ckpt)
    net = checked_network(ckpt, obs_dim=spec.obs_dim)
    on_cpu = build_nets(net.sizes, obs_dim=spec.obs_dim, encoder=vision_encoder(spec))
    load_weights(ckpt, on_cpu, net.weights, net.weights_name)
    copied = on_cpu.state_dict()
    assert list(built) == list(copied)
    for name, tensor in built.items():
        assert tensor.device.type == "cpu" and tensor.dtype == copied[name].dtype, name
        assert tensor.stride() == copied[name].stride() and torch.equal(tensor, copied[name])
