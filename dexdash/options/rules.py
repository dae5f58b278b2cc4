"""The rules of a run's options that no one option holds: those between options, and the
output paths' (checked before any rollout). `EvalSpec` runs them."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from dexdash.errors import SpecError

if TYPE_CHECKING:
    from dexdash.spec import EvalSpec

__all__ = ["check_outputs", "check_together"]


def check_together(spec: EvalSpec) -> None:
    """Raise SpecError where options that are each valid cannot go together."""
    # Imported here: the trackers' option declarations build on dexdash.options.
    from dexdash.trackers.destination import check_tracker_options

    check_tracker_options(spec)
    served = [
        f"--{n}"
        for n in ("policy_obs_map", "policy_action_horizon")
        if getattr(spec, n) is not None
    ]
    if served and not spec.agent.startswith(("ws://", "wss://")):
        raise SpecError(
            f"{' and '.join(served)} only apply to a policy server agent (ws://HOST:PORT, "
            f"wss://...); --agent is {spec.agent!r}"
        )
    if spec.render and spec.video_path is not None:
        raise SpecError(
            "--render and --video_path are mutually exclusive (as in run_trained_agent.py): "
            "--render shows the rollouts live, --video_path writes them to a file; "
            "pick one"
        )
    if spec.real_requested and (spec.batch_size or 1) > 1:
        raise SpecError(
            f"--batch_size {spec.batch_size}: a real robot runs one episode at a time; "
            "drop --batch_size (or give 1)"
        )
    if spec.real_requested and spec.timing is not None:
        raise SpecError("--timing: a real robot's latency is real; drop the timing model")
    if spec.robot is not None and not spec.env_kwargs.get("real", True):
        raise SpecError(
            f'--robot {spec.robot} drives a real robot; drop "real": false from --env_kwargs'
        )
    if spec.writes_video:
        odd = [
            f"--{n} {getattr(spec, n)}"
            for n in ("camera_height", "camera_width")
            if getattr(spec, n) % 2
        ]
        if odd:
            raise SpecError(f"video frames need even sizes (H.264, yuv420p); got {', '.join(odd)}")
    if spec.hz is not None:
        unused = [
            f"--{n}"
            for n in ("video_path", "per_episode_video", "dataset_path")
            if getattr(spec, n)
        ]
        if unused:
            raise SpecError(
                f"--hz measures the action rate without stepping the env, so nothing would "
                f"be written to {', '.join(unused)}; drop them (--json_path still gets the "
                "measured rate)"
            )


def check_outputs(spec: EvalSpec) -> None:
    """Raise SpecError for output paths that cannot be written."""
    for name in ("video_path", "dataset_path", "json_path", "error_path"):
        path = getattr(spec, name)
        if path is None:
            continue
        if path.is_dir():
            raise SpecError(f"--{name} {path} is a directory; expected a file path")
        if not path.parent.is_dir():
            raise SpecError(f"--{name} {path}: parent directory {path.parent} does not exist")
    from dexdash.policy.agents.ref import AgentRef

    ref = AgentRef.parse(spec.agent)
    if (
        ref.kind == "replay"
        and spec.dataset_path is not None
        and Path(ref.target).resolve() == spec.dataset_path.resolve()
    ):
        raise SpecError(
            f"--dataset_path {spec.dataset_path} is the dataset the agent replays; "
            "the rollout file replaces it, so write the rollouts elsewhere"
        )
    video_dir = spec.per_episode_video
    if video_dir is not None and video_dir.exists() and not video_dir.is_dir():
        raise SpecError(
            f"--per_episode_video {video_dir} is a file; expected a directory "
            "(it is created if missing)"
        )
