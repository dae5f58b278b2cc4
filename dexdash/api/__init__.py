"""The HTTP job server: `create_app(Settings(...))`, run by `dexdash serve`.

Names are imported on first use, so `dexdash.api.serve` (the CLI's flags) stays light.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__all__ = ["Settings", "create_app"]

_EXPORTS = {"create_app": "dexdash.api.app", "Settings": "dexdash.api.settings"}

if TYPE_CHECKING:
    from dexdash.api.app import create_app
    from dexdash.api.settings import Settings


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'dexdash.api' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
