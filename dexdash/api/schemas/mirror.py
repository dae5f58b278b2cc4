"""`mirrors`: a response model whose fields are those of the frozen dataclass it publishes.

A record the store or its change feed returns (`dexdash.jobs.records.JobProgress`,
`dexdash.jobs.feed.EpisodeChange`) is declared once, as its dataclass. The model the API
returns it as reads the same names from its attributes (`from_attributes`), each typed as
the dataclass declares it (a property by its return annotation), so the record and its
public form cannot drift apart.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

from pydantic import BaseModel, create_model

__all__ = ["mirrors"]

Model = TypeVar("Model", bound=BaseModel)


def _type_of(record: type, name: str) -> Any:
    """The type of `record`'s field `name`, or the return type of its property `name`."""
    field_names = [f.name for f in dataclasses.fields(record)]
    if name in field_names:
        return typing.get_type_hints(record)[name]
    found = getattr(record, name, None)
    if isinstance(found, property) and found.fget is not None:
        return typing.get_type_hints(found.fget)["return"]
    raise TypeError(
        f"{record.__name__} has no field or property {name!r}; its fields: {', '.join(field_names)}"
    )


def mirrors(
    record: type,
    *,
    names: Sequence[str] | None = None,
    also: Sequence[str] = (),
    types: Mapping[str, Any] | None = None,
) -> Callable[[type[Model]], type[Model]]:
    """Give the decorated model (its name, docstring and config kept) a required field for
    each of `names` of `record` (by default its fields, in their order), then of `also`
    (its properties, e.g. a derived count). `types` overrides a name's type: a nested
    record's own public model. The model should read attributes (`from_attributes=True`)."""
    shown = [f.name for f in dataclasses.fields(record)] if names is None else list(names)
    shown += also
    overrides = types or {}

    def model_of(declared: type[Model]) -> type[Model]:
        fields: dict[str, Any] = {
            name: (overrides[name] if name in overrides else _type_of(record, name), ...)
            for name in shown
        }
        return create_model(
            declared.__name__,
            __base__=declared,
            __module__=declared.__module__,
            __doc__=declared.__doc__,
            **fields,
        )

    return model_of
