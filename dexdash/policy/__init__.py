"""Policies, checkpoints and training. Names are imported on first use (torch is heavy).

Training is `dexdash.policy.train.train(...)` (not re-exported here: `train` is also the
submodule's name).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_EXPORTS = {
    "Policy": "dexdash.policy.base",
    "EnvBoundPolicy": "dexdash.policy.base",
    "CheckpointInfo": "dexdash.policy.base",
    "bind_policy": "dexdash.policy.base",
    "Checkpoint": "dexdash.policy.checkpoint",
    "load_checkpoint": "dexdash.policy.checkpoint",
    "save_checkpoint": "dexdash.policy.checkpoint",
    "validate_for_env": "dexdash.policy.base",
    "SUPPORTED_ALGOS": "dexdash.policy.checkpoint",
    "load_agent": "dexdash.policy.loader",
    "open_agent": "dexdash.policy.loader",
    "read_agent_info": "dexdash.policy.loader",
    "AgentRef": "dexdash.policy.agent_ref",
    "demo_checkpoint_path": "dexdash.policy.loader",
    "policy_from_checkpoint": "dexdash.policy.loader",
    "env_from_checkpoint": "dexdash.policy.loader",
    "DiffusionPolicy": "dexdash.policy.diffusion",
    "BCPolicy": "dexdash.policy.bc",
    "ReplayPolicy": "dexdash.policy.replay",
    "ExpertAgent": "dexdash.policy.expert",
    "ExpertPolicy": "dexdash.policy.expert",
    "TrainResult": "dexdash.policy.train",
}

__all__ = [
    "SUPPORTED_ALGOS",
    "AgentRef",
    "BCPolicy",
    "Checkpoint",
    "CheckpointInfo",
    "DiffusionPolicy",
    "EnvBoundPolicy",
    "ExpertAgent",
    "ExpertPolicy",
    "Policy",
    "ReplayPolicy",
    "TrainResult",
    "bind_policy",
    "demo_checkpoint_path",
    "env_from_checkpoint",
    "load_agent",
    "load_checkpoint",
    "open_agent",
    "policy_from_checkpoint",
    "read_agent_info",
    "save_checkpoint",
    "validate_for_env",
]

if TYPE_CHECKING:
    from dexdash.policy.agent_ref import AgentRef
    from dexdash.policy.base import (
        CheckpointInfo,
        EnvBoundPolicy,
        Policy,
        bind_policy,
        validate_for_env,
    )
    from dexdash.policy.bc import BCPolicy
    from dexdash.policy.checkpoint import (
        SUPPORTED_ALGOS,
        Checkpoint,
        load_checkpoint,
        save_checkpoint,
    )
    from dexdash.policy.diffusion import DiffusionPolicy
    from dexdash.policy.expert import ExpertAgent, ExpertPolicy
    from dexdash.policy.loader import (
        demo_checkpoint_path,
        env_from_checkpoint,
        load_agent,
        open_agent,
        policy_from_checkpoint,
        read_agent_info,
    )
    from dexdash.policy.replay import ReplayPolicy
    from dexdash.policy.train import TrainResult


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'dexdash.policy' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
