"""The HTTP job server: `create_app(Settings(...))`, run by `dexdash serve`.

Names are imported on first use, so `dexdash.api.serve` (the CLI's flags) stays light.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dexdash._lazy import lazy_exports

__all__ = ["Settings", "create_app"]

_EXPORTS = {"create_app": "dexdash.api.app", "Settings": "dexdash.api.settings"}

if TYPE_CHECKING:
    from dexdash.api.app import create_app
    from dexdash.api.settings import Settings

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
