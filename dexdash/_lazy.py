"""Names a package re-exports but imports on first use, so importing the package stays light.

`__getattr__, __dir__ = lazy_exports(__name__, {"Name": "home.module", ...})` in a package's
`__init__`: `package.Name` imports `home.module` when first read and keeps the value in the
package's namespace. (Type checkers see the names through the package's `TYPE_CHECKING`
imports.)
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(
    module_name: str, homes: Mapping[str, str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The module-level `__getattr__` and `__dir__` of `module_name`, whose names in `homes`
    (name -> the module that defines it) are imported when first read."""

    def __getattr__(name: str) -> Any:
        home = homes.get(name)
        if home is None:
            raise AttributeError(f"module {module_name!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(home), name)
        setattr(sys.modules[module_name], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[module_name])) | set(homes))

    return __getattr__, __dir__
