"""Policies, checkpoints and training. Names are imported on first use (torch is heavy).

- `agents/`: agent strings (`AgentRef`) and opening them, one resolver per kind.
- `checkpoint/`: robomimic checkpoint files, configs, forms and normalisation (torch-free).
- `algos/`: one folder per algorithm, chosen by name from `algos.ALGOS`.
- `nn/`: the networks the algorithms share; `train/`: the training loop.

Training is `dexdash.policy.train.train(...)` (not re-exported here: `train` is also the
subpackage's name).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dexdash._lazy import lazy_exports

_EXPORTS = {
    "Policy": "dexdash.policy.base",
    "EnvBoundPolicy": "dexdash.policy.base",
    "CheckpointInfo": "dexdash.policy.base",
    "bind_policy": "dexdash.policy.base",
    "Checkpoint": "dexdash.policy.checkpoint.file",
    "load_checkpoint": "dexdash.policy.checkpoint.file",
    "save_checkpoint": "dexdash.policy.checkpoint.file",
    "validate_for_env": "dexdash.policy.base",
    "SUPPORTED_ALGOS": "dexdash.policy.algos",
    "load_agent": "dexdash.policy.agents.loader",
    "open_agent": "dexdash.policy.agents.loader",
    "read_agent_info": "dexdash.policy.agents.loader",
    "AgentRef": "dexdash.policy.agents.ref",
    "demo_checkpoint_path": "dexdash.policy.agents.files",
    "policy_from_checkpoint": "dexdash.policy.agents.loader",
    "env_from_checkpoint": "dexdash.policy.agents.loader",
    "DiffusionPolicy": "dexdash.policy.algos.diffusion_policy.policy",
    "BCPolicy": "dexdash.policy.algos.bc.policy",
    "ReplayPolicy": "dexdash.policy.agents.replay",
    "ExpertAgent": "dexdash.policy.agents.expert",
    "ExpertPolicy": "dexdash.policy.agents.expert",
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
    from dexdash.policy.agents.expert import ExpertAgent, ExpertPolicy
    from dexdash.policy.agents.files import demo_checkpoint_path
    from dexdash.policy.agents.loader import (
        env_from_checkpoint,
        load_agent,
        open_agent,
        policy_from_checkpoint,
        read_agent_info,
    )
    from dexdash.policy.agents.ref import AgentRef
    from dexdash.policy.agents.replay import ReplayPolicy
    from dexdash.policy.algos import SUPPORTED_ALGOS
    from dexdash.policy.algos.bc.policy import BCPolicy
    from dexdash.policy.algos.diffusion_policy.policy import DiffusionPolicy
    from dexdash.policy.base import (
        CheckpointInfo,
        EnvBoundPolicy,
        Policy,
        bind_policy,
        validate_for_env,
    )
    from dexdash.policy.checkpoint.file import Checkpoint, load_checkpoint, save_checkpoint
    from dexdash.policy.train import TrainResult

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
