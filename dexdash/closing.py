"""`Closing`: a resource its owner closes (`close()`), also in a `with` block, which closes
it on the way out however the block ends (a file writer, a socket, a store connection)."""

from __future__ import annotations

from typing import Self

__all__ = ["Closing"]


class Closing:
    """A resource with `close()`; `with resource:` gives the resource and closes it at the
    end of the block."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
