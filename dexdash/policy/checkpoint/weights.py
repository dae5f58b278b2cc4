"""A checkpoint's weights into the network its config describes (strict: a CheckpointError
names the keys that do not match). torch is imported only when weights are loaded."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from dexdash.errors import CheckpointError
from dexdash.policy.checkpoint.file import Checkpoint

if TYPE_CHECKING:
    import torch
    from torch import nn

__all__ = ["load_weights"]


def load_weights(
    ckpt: Checkpoint, module: nn.Module, state_dict: Any, what: str, *, assign: bool = False
) -> None:
    """`module.load_state_dict(state_dict)`, strict; CheckpointError listing mismatched keys.

    With `assign`, `module` was built on the meta device (no random initialisation for the
    weights to overwrite): its tensors become new contiguous copies of the checkpoint's in
    its own dtypes, the tensors a copy into a module built on the CPU would hold."""
    if not isinstance(state_dict, Mapping):
        raise CheckpointError(ckpt.path, f"{what} is a {type(state_dict).__name__}; expected dict")
    expected = set(module.state_dict())
    got = set(state_dict)
    missing, unexpected = sorted(expected - got), sorted(got - expected)
    if missing or unexpected:

        def listing(names: list[str]) -> str:
            return ", ".join(names[:8]) + (f", ... ({len(names)} in all)" if len(names) > 8 else "")

        parts = [f"missing {listing(missing)}"] if missing else []
        parts += [f"unexpected {listing(unexpected)}"] if unexpected else []
        raise CheckpointError(
            ckpt.path,
            f"{what} does not match the network the config describes: {'; '.join(parts)}",
        )
    weights = dict(state_dict)
    try:
        if assign:
            own = module.state_dict()
            weights = {k: _fresh_copy(v, own[k]) for k, v in weights.items()}
        module.load_state_dict(weights, strict=True, assign=assign)
    except RuntimeError as exc:
        detail = str(exc).strip().splitlines()
        raise CheckpointError(
            ckpt.path,
            f"{what} does not fit the network the config describes: "
            f"{'; '.join(line.strip() for line in detail[1:4]) or detail[0]}",
        ) from None


def _fresh_copy(value: Any, like: torch.Tensor) -> Any:
    import torch

    if not isinstance(value, torch.Tensor) or value.shape != like.shape:
        return value  # as it is: load_state_dict says what is wrong with it
    return value.to(dtype=like.dtype, memory_format=torch.contiguous_format, copy=True)
