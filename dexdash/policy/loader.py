"""Resolve an `--agent` string to a policy, and robomimic's FileUtils-style helpers.

Agent strings:

- a `.pth` path: a robomimic `diffusion_policy` or `bc` checkpoint, opened safely;
- `demo`: the diffusion policy bundled with dexdash (trained on `lift_box`; README);
- `expert`: the scripted demonstrator, an `EnvBoundPolicy` (`bind_policy(policy, env)`);
- `replay:<dataset.hdf5>`: replays demo `i`'s actions in episode `i`;
- `http://...` / `https://...`: downloaded once into the cache, then opened like a path;
- `hf://<owner>/<repo>[@<revision>]/<file>`: fetched with huggingface_hub, then the same.
"""

from __future__ import annotations

import copy
import importlib.resources
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from dexdash.errors import CheckpointError
from dexdash.policy import config as cfg
from dexdash.policy.base import CheckpointInfo, Policy
from dexdash.policy.checkpoint import Checkpoint, load_checkpoint
from dexdash.policy.download import HF_PREFIX, URL_PREFIXES, download, hf_download
from dexdash.policy.expert import EXPERT, ExpertAgent
from dexdash.policy.replay import REPLAY_PREFIX, ReplayPolicy

DEMO = "demo"
DEMO_CHECKPOINT = "demo_lift_box.pth"

AGENT_FORMS = (
    "a .pth checkpoint path",
    "'demo'",
    "'expert'",
    "'replay:<dataset.hdf5>'",
    "an http(s):// URL",
    "'hf://<owner>/<repo>/<file>'",
)


def _no_eval_steps(source: str, algo_name: str) -> CheckpointError:
    return CheckpointError(
        source,
        f"dp_eval_steps only applies to diffusion_policy agents; this agent is {algo_name}",
    )


def build_policy(
    ckpt: Checkpoint,
    *,
    device: str | torch.device | None = None,
    dp_eval_steps: int | None = None,
) -> Policy:
    """The rollout policy of a loaded checkpoint."""
    if ckpt.algo_name == cfg.DIFFUSION_POLICY:
        from dexdash.policy.diffusion import DiffusionPolicy

        return DiffusionPolicy.from_checkpoint(ckpt, device=device, dp_eval_steps=dp_eval_steps)
    if dp_eval_steps is not None:
        raise _no_eval_steps(str(ckpt.path), ckpt.algo_name)
    from dexdash.policy.bc import BCPolicy

    return BCPolicy.from_checkpoint(ckpt, device=device)


def demo_checkpoint_path() -> Path:
    """The bundled demo checkpoint inside the installed package."""
    path = Path(str(importlib.resources.files("dexdash") / "assets" / DEMO_CHECKPOINT))
    if not path.is_file():
        raise CheckpointError(path, "the bundled demo checkpoint is missing from this install")
    return path


def policy_from_checkpoint(
    path: str | os.PathLike,
    device: str | torch.device | None = None,
    *,
    dp_eval_steps: int | None = None,
    trust_checkpoint: bool = False,
) -> tuple[Policy, CheckpointInfo]:
    """Load a local checkpoint safely and build its policy (robomimic's FileUtils analogue)."""
    ckpt = load_checkpoint(path, trust_checkpoint=trust_checkpoint)
    policy = build_policy(ckpt, device=device, dp_eval_steps=dp_eval_steps)
    return policy, ckpt.info()


def load_agent(
    agent: str | os.PathLike,
    *,
    device: str | torch.device | None = None,
    dp_eval_steps: int | None = None,
    trust_checkpoint: bool = False,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
) -> tuple[Policy, CheckpointInfo]:
    """Resolve an agent string (see the module docstring) to a policy and its info."""
    source = os.fspath(agent)
    if source == EXPERT:
        if dp_eval_steps is not None:
            raise _no_eval_steps(source, EXPERT)
        expert = ExpertAgent()
        return expert, expert.info()
    if source.startswith(REPLAY_PREFIX):
        if dp_eval_steps is not None:
            raise _no_eval_steps(source, "replay")
        dataset = source[len(REPLAY_PREFIX) :]
        if not dataset:
            raise CheckpointError(source, "expected replay:<dataset.hdf5>")
        replay = ReplayPolicy(dataset)
        return replay, replay.info()
    if source == DEMO:
        path = demo_checkpoint_path()
    elif source.startswith(URL_PREFIXES):
        path = download(source, cache_dir=cache_dir, progress=progress)
    elif source.startswith(HF_PREFIX):
        path = hf_download(source, cache_dir=cache_dir)
    else:
        path = Path(source)
        if not path.exists():
            raise CheckpointError(
                source, f"no such file; an agent is one of: {', '.join(AGENT_FORMS)}"
            )
    ckpt = load_checkpoint(path, trust_checkpoint=trust_checkpoint)
    policy = build_policy(ckpt, device=device, dp_eval_steps=dp_eval_steps)
    return policy, ckpt.info(source)


def env_from_checkpoint(
    ckpt_dict: Mapping[str, Any] | Checkpoint | None = None,
    ckpt_path: str | os.PathLike | None = None,
    env_name: str | None = None,
    **env_kwargs: Any,
) -> tuple[Any, dict[str, Any]]:
    """Build the env a checkpoint was trained in; returns (env, checkpoint dict).

    `env_name` replaces the checkpoint's task; `env_kwargs` update its `env_kwargs`. The env
    comes from `dexdash.sim.make_env_from_args(env_metadata)`.
    """
    if ckpt_dict is None:
        if ckpt_path is None:
            raise ValueError("env_from_checkpoint needs ckpt_dict or ckpt_path")
        ckpt_dict = load_checkpoint(ckpt_path)
    raw = ckpt_dict.raw if isinstance(ckpt_dict, Checkpoint) else dict(ckpt_dict)
    if isinstance(ckpt_dict, Checkpoint):
        where: object = ckpt_dict.path
    else:
        where = ckpt_path if ckpt_path is not None else "checkpoint dict"
    meta = raw.get("env_metadata")
    if not isinstance(meta, Mapping):
        raise CheckpointError(where, "has no env_metadata dict; cannot rebuild its env")
    env_args = copy.deepcopy(dict(meta))
    if env_name is not None:
        env_args["env_name"] = env_name
    env_args["env_kwargs"] = {**(env_args.get("env_kwargs") or {}), **env_kwargs}
    from dexdash.env import make_env_from_args

    return make_env_from_args(env_args), raw
