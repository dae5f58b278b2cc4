"""From an agent string (`AgentRef`) to its policy, or to what it is without loading it.

- `open_agent(agent)` opens the agent once (a checkpoint file, the demo, the expert, a
  replay dataset, a policy server): `.info` says what it is, `.policy(dp_eval_steps=...,
  device=...)` builds its policy. `load_agent(agent)` is both at once.
- `read_agent_info(agent)` says what the agent is and checks that dexdash can run it,
  without torch and without building a network (the checkpoint's metadata and config are
  read, its weights are not): what the server does before it queues a job.
- `policy_from_checkpoint` / `env_from_checkpoint` are robomimic's FileUtils helpers.

Each agent kind has its `Resolver` (`RESOLVERS`); a checkpoint's algorithm is looked up in
`dexdash.policy.algos.ALGOS`. torch is imported only to build a checkpoint's policy, so an
expert or replay run, and the HTTP server, never import it.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from dexdash.errors import CheckpointError
from dexdash.policy.agents.files import fetch_checkpoint
from dexdash.policy.agents.ref import CHECKPOINT_KINDS, AgentRef
from dexdash.policy.algos import algo, no_eval_steps
from dexdash.policy.base import CheckpointInfo, Policy
from dexdash.policy.checkpoint.file import Checkpoint, load_checkpoint, read_checkpoint

if TYPE_CHECKING:
    import torch

    from dexdash.env import Env
    from dexdash.policy.agents.remote import RemoteOptions
    from dexdash.policy.lerobot.files import LeRobotPolicyDir

__all__ = [
    "RESOLVERS",
    "OpenedAgent",
    "Resolver",
    "env_from_checkpoint",
    "load_agent",
    "open_agent",
    "policy_from_checkpoint",
    "read_agent_info",
]


@dataclass(frozen=True, eq=False)
class OpenedAgent:
    """An agent opened once: what it is (`info`) and how to build its policy."""

    ref: AgentRef
    info: CheckpointInfo
    _build: Callable[[str | torch.device | None, int | None], Policy]

    def policy(
        self, *, device: str | torch.device | None = None, dp_eval_steps: int | None = None
    ) -> Policy:
        """The agent's policy (a checkpoint's network is built here, on `device`)."""
        return self._build(device, dp_eval_steps)


@dataclass(frozen=True)
class OpenOptions:
    """How agents are opened: pickled code allowed, the download cache and its progress
    bar, a policy server's connection options."""

    trust_checkpoint: bool = False
    cache_dir: str | os.PathLike | None = None
    progress: bool = True
    remote: RemoteOptions | None = None


@dataclass(frozen=True)
class Resolver:
    """How one kind of agent is opened (`open`), and what it is without building its
    policy (`read_info`: torch-free, `dp_eval_steps` checked)."""

    open: Callable[[AgentRef, OpenOptions], OpenedAgent]
    read_info: Callable[[AgentRef, OpenOptions, int | None], CheckpointInfo]


def _fixed(ref: AgentRef, policy: Policy, info: CheckpointInfo) -> OpenedAgent:
    """An agent whose policy is made when it is opened and takes no build options."""

    def build(device: Any, dp_eval_steps: int | None) -> Policy:
        if dp_eval_steps is not None:
            raise no_eval_steps(ref.text, info.algo_name)
        return policy

    return OpenedAgent(ref, info, build)


def _opened_info(ref: AgentRef, options: OpenOptions, dp_eval_steps: int | None) -> CheckpointInfo:
    info = RESOLVERS[ref.kind].open(ref, options).info
    if dp_eval_steps is not None:
        raise no_eval_steps(ref.text, info.algo_name)
    return info


def _open_expert(ref: AgentRef, options: OpenOptions) -> OpenedAgent:
    from dexdash.policy.agents.expert import ExpertAgent

    expert = ExpertAgent()
    return _fixed(ref, cast(Policy, expert), expert.info())  # bound to its env later


def _open_replay(ref: AgentRef, options: OpenOptions) -> OpenedAgent:
    from dexdash.policy.agents.replay import ReplayPolicy

    replay = ReplayPolicy(ref.target)
    return _fixed(ref, cast(Policy, replay), replay.info())


def _open_server(ref: AgentRef, options: OpenOptions) -> OpenedAgent:
    from dexdash.policy.agents.remote import RemotePolicy, server_info

    served = RemotePolicy(ref.target, options.remote)
    return _fixed(ref, served, server_info(ref.target, served.metadata))


def _server_info(ref: AgentRef, options: OpenOptions, dp_eval_steps: int | None) -> CheckpointInfo:
    """Its metadata, from one connection."""
    from dexdash.errors import PolicyServerUnavailable
    from dexdash.policy.agents.remote import read_server_info

    try:
        info = read_server_info(ref.target)
    except PolicyServerUnavailable as exc:
        raise CheckpointError(ref.text, str(exc)) from None
    if dp_eval_steps is not None:
        raise no_eval_steps(ref.text, info.algo_name)
    return info


def _lerobot_dir(ref: AgentRef, path: Path, dp_eval_steps: int | None) -> LeRobotPolicyDir:
    """A LeRobot pretrained policy folder, checked (`dexdash.policy.lerobot`)."""
    from dexdash.policy.lerobot.files import read_policy_dir

    policy_dir = read_policy_dir(path)
    if dp_eval_steps is not None:
        raise no_eval_steps(ref.text, policy_dir.algo_name)
    return policy_dir


def _open_lerobot(ref: AgentRef, path: Path) -> OpenedAgent:
    policy_dir = _lerobot_dir(ref, path, None)

    def build(device: Any, dp_eval_steps: int | None) -> Policy:
        from dexdash.policy.lerobot.policy import LeRobotPolicy

        _lerobot_dir(ref, path, dp_eval_steps)
        return LeRobotPolicy(policy_dir, device=device)

    return OpenedAgent(ref, policy_dir.info(ref.text), build)


def _open_checkpoint(ref: AgentRef, options: OpenOptions) -> OpenedAgent:
    path = fetch_checkpoint(ref, cache_dir=options.cache_dir, progress=options.progress)
    if path.is_dir():  # a LeRobot policy folder, not a robomimic file
        return _open_lerobot(ref, path)
    ckpt = load_checkpoint(path, trust_checkpoint=options.trust_checkpoint)

    def build(device: Any, dp_eval_steps: int | None) -> Policy:
        return algo(ckpt.algo_name).build_policy(ckpt, device=device, dp_eval_steps=dp_eval_steps)

    return OpenedAgent(ref, ckpt.info(ref.text), build)


def _checkpoint_info(
    ref: AgentRef, options: OpenOptions, dp_eval_steps: int | None
) -> CheckpointInfo:
    """The checkpoint's metadata and config, checked; its weights as shapes only."""
    path = fetch_checkpoint(ref, cache_dir=options.cache_dir, progress=options.progress)
    if path.is_dir():  # a LeRobot policy folder
        return _lerobot_dir(ref, path, dp_eval_steps).info(ref.text)
    ckpt = read_checkpoint(path)
    check_policy(ckpt, dp_eval_steps=dp_eval_steps)
    return ckpt.info(ref.text)


RESOLVERS: dict[str, Resolver] = {
    "expert": Resolver(_open_expert, _opened_info),
    "replay": Resolver(_open_replay, _opened_info),
    "policy_server": Resolver(_open_server, _server_info),
    **{kind: Resolver(_open_checkpoint, _checkpoint_info) for kind in CHECKPOINT_KINDS},
}


def check_policy(ckpt: Checkpoint, *, dp_eval_steps: int | None = None) -> None:
    """Raise CheckpointError unless dexdash can build `ckpt`'s policy (with `dp_eval_steps`),
    judged from its config and metadata alone (no torch; the weights load in a worker)."""
    from dexdash.policy.checkpoint.obs_spec import obs_spec

    spec = obs_spec(ckpt)  # obs keys, sizes and normalisation stats
    algo(ckpt.algo_name).check_checkpoint(ckpt, obs_dim=spec.obs_dim, dp_eval_steps=dp_eval_steps)


def _ref(agent: str | os.PathLike | AgentRef) -> AgentRef:
    return agent if isinstance(agent, AgentRef) else AgentRef.parse(agent)


def open_agent(
    agent: str | os.PathLike | AgentRef,
    *,
    trust_checkpoint: bool = False,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    remote: RemoteOptions | None = None,
) -> OpenedAgent:
    """Open the agent (see `AgentRef`): its file is read once, its policy built on demand.
    A policy server (`ws://`) is connected to here, with `remote`'s options."""
    ref = _ref(agent)
    options = OpenOptions(trust_checkpoint, cache_dir, progress, remote)
    return RESOLVERS[ref.kind].open(ref, options)


def load_agent(
    agent: str | os.PathLike | AgentRef,
    *,
    device: str | torch.device | None = None,
    dp_eval_steps: int | None = None,
    trust_checkpoint: bool = False,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
) -> tuple[Policy, CheckpointInfo]:
    """Resolve an agent string (see `AgentRef`) to a policy and its info."""
    opened = open_agent(
        agent, trust_checkpoint=trust_checkpoint, cache_dir=cache_dir, progress=progress
    )
    return opened.policy(device=device, dp_eval_steps=dp_eval_steps), opened.info


def read_agent_info(
    agent: str | os.PathLike | AgentRef,
    *,
    dp_eval_steps: int | None = None,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = False,
) -> CheckpointInfo:
    """What the agent is, checked as far as its metadata allows, without torch: a bad or
    unsafe checkpoint, or a `dp_eval_steps` it cannot take, is a CheckpointError."""
    ref = _ref(agent)
    options = OpenOptions(cache_dir=cache_dir, progress=progress)
    try:
        return RESOLVERS[ref.kind].read_info(ref, options, dp_eval_steps)
    except OSError as exc:  # a name too long, a permission, an I/O error: said, not raised
        reason = exc.strerror or type(exc).__name__
        raise CheckpointError(ref.text, f"cannot be read: {reason}") from None
    except UnicodeError:
        raise CheckpointError(ref.text, "is not a path this system can encode") from None


def policy_from_checkpoint(
    path: str | os.PathLike,
    device: str | torch.device | None = None,
    *,
    dp_eval_steps: int | None = None,
    trust_checkpoint: bool = False,
) -> tuple[Policy, CheckpointInfo]:
    """Load a local checkpoint safely and build its policy (robomimic's FileUtils analogue).

    The file is opened with `torch.load(..., weights_only=True)`: a checkpoint that would
    need pickled code is refused, and nothing in it runs. robomimic's `bc` (MLP, Gaussian,
    GMM, BC-RNN) and `diffusion_policy` checkpoints (0.3 to 0.5), image and point-cloud
    ones, DexCap's and `dexdash train`'s are built as robomimic (or DexCap) builds them. A
    LeRobot pretrained policy folder (`config.json`, `model.safetensors` and its processors'
    files; type `act`) is built as LeRobot runs it (`dexdash.policy.lerobot`).

    Args:
        path: The `.pth` file or LeRobot policy folder (for URLs, `hf://`, `demo` and the
            other agent strings, use `dexdash.policy.load_agent`).
        device: The torch device (`"cpu"`, `"cuda"`, `"cuda:N"`, a `torch.device`); None:
            a GPU when there is one.
        dp_eval_steps: A diffusion policy's inference (denoising) steps, replacing the
            enabled scheduler's.
        trust_checkpoint: Allow pickled code in the file (it runs: only for files you made).

    Returns:
        The policy (call `policy.start_episode(...)`, then `policy(obs)` for each step, or
        hand it to `run_episode`) and its `CheckpointInfo` (algo, observation keys, env
        metadata, horizon).

    Raises:
        CheckpointError: The file cannot be read safely or is not a checkpoint dexdash runs;
            the message names the file and says what is wrong (missing keys, unsupported
            `algo_name`, an action size other than 46, `dp_eval_steps` for another algo).

    Example:
        ```python
        import dexdash

        policy, info = dexdash.policy_from_checkpoint("model.pth", device="cpu")
        print(info.algo_name, info.obs_keys)
        ```
    """
    if Path(path).is_dir():  # a LeRobot pretrained policy folder
        opened = _open_lerobot(AgentRef.parse(path), Path(path))
        return opened.policy(device=device, dp_eval_steps=dp_eval_steps), opened.info
    ckpt = load_checkpoint(path, trust_checkpoint=trust_checkpoint)
    policy = algo(ckpt.algo_name).build_policy(ckpt, device=device, dp_eval_steps=dp_eval_steps)
    return policy, ckpt.info()


def env_from_checkpoint(
    ckpt_dict: Mapping[str, Any] | Checkpoint | None = None,
    ckpt_path: str | os.PathLike | None = None,
    env_name: str | None = None,
    **env_kwargs: Any,
) -> tuple[Env, dict[str, Any]]:
    """Build the env a checkpoint was trained in; returns (env, checkpoint dict).

    `env_name` replaces the checkpoint's task; `env_kwargs` update its `env_kwargs`. The env
    comes from `dexdash.env.make_env_from_args(env_metadata)`.

    Args:
        ckpt_dict: The checkpoint, as a dict or a loaded `Checkpoint`; None: read
            `ckpt_path`.
        ckpt_path: The `.pth` file, opened with the safe loader when `ckpt_dict` is None.
        env_name: The task to build instead of the checkpoint's (`"lift_box"`,
            `"pick_place"`); needed for a DexCap checkpoint, which names no env.
        **env_kwargs: Updates to the checkpoint's env kwargs (`camera_names`,
            `hand_convention`, `pointcloud`, `real`, ...).

    Returns:
        The env and the checkpoint's raw dict.

    Raises:
        ValueError: Neither `ckpt_dict` nor `ckpt_path` is given, or the env metadata is not
            a dexdash env (the message lists the tasks).
        TypeError: An env kwarg that the env does not take.
        CheckpointError: The file cannot be loaded safely, or the checkpoint has no
            `env_metadata` dict.

    Example:
        ```python
        import dexdash

        env, ckpt = dexdash.env_from_checkpoint(ckpt_path="model.pth")
        obs = env.reset()
        ```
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
