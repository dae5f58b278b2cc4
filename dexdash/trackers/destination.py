"""Where a run is logged: `--log_to KIND:TARGET` (`tensorboard:DIR`, `mlflow:TRACKING_URI`,
`wandb:PROJECT`), checked when the run's options are built, so that a destination whose
library is missing is refused before anything runs."""

from __future__ import annotations

import importlib.util
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from dexdash.errors import SpecError
from dexdash.options.option import option

__all__ = [
    "EXTRA",
    "KINDS",
    "TRACKER_OPTIONS",
    "Destination",
    "check_destinations",
    "check_tracker_options",
    "destinations_option",
    "optional_text",
    "tracker_option",
]

EXTRA = "pip install 'dexdash[trackers]'"
# Why a server job takes no tracker option (the server's own are `dexdash serve --log_to`).
SERVER_REFUSAL = (
    "trackers are set by whoever runs the server (`dexdash serve --log_to`): a job must not "
    "make the server connect somewhere"
)


@dataclass(frozen=True)
class Kind:
    """A kind of destination: what its target is and the library that writes to it."""

    target: str  # what comes after "KIND:", for the messages
    module: str  # the library, as imported


KINDS = {
    "tensorboard": Kind("DIR", "tensorboard"),
    "mlflow": Kind("TRACKING_URI", "mlflow"),
    "wandb": Kind("PROJECT", "wandb"),
}
# The options of one kind of destination (`EvalSpec`'s fields), by name.
TRACKER_OPTIONS = {
    "mlflow_experiment": "mlflow",
    "mlflow_run_id": "mlflow",
    "wandb_run_path": "wandb",
}
_FORMS = ", ".join(f"{name}:{kind.target}" for name, kind in KINDS.items())


@dataclass(frozen=True)
class Destination:
    """One `--log_to` value: the tracker's kind and its target (a directory, a tracking
    URI, a project)."""

    kind: str
    target: str

    @classmethod
    def parse(cls, text: str, *, flag: str = "--log_to") -> Destination:
        """`KIND:TARGET`; SpecError naming the forms for any other text."""
        kind, sep, target = str(text).partition(":")
        if kind not in KINDS or not sep or not target:
            raise SpecError(f"{flag} {text!r}: expected one of {_FORMS}")
        return cls(kind, target)

    def __str__(self) -> str:
        return f"{self.kind}:{self.target}"

    @property
    def installed(self) -> bool:
        return importlib.util.find_spec(KINDS[self.kind].module) is not None


def check_destinations(flag: str, value: Any) -> tuple[str, ...]:
    """The `--log_to` values, parsed and with their libraries installed (the option's
    check): SpecError for a bad form or a library that is missing, naming the extra."""
    if isinstance(value, str) or not isinstance(value, Iterable):
        raise SpecError(f"{flag} must be a list of destinations ({_FORMS}); got {value!r}")
    out = []
    for text in value:
        destination = Destination.parse(text, flag=flag)
        if not destination.installed:
            module = KINDS[destination.kind].module
            raise SpecError(
                f"{flag} {destination}: the {module} library is not installed; it comes "
                f"with dexdash's trackers extra: {EXTRA}"
            )
        out.append(str(destination))
    return tuple(out)


def check_tracker_options(spec: Any) -> None:
    """SpecError for a tracker's option (`--mlflow_run_id`) without its kind of destination."""
    kinds = {Destination.parse(text).kind for text in spec.log_to}
    for name, kind in TRACKER_OPTIONS.items():
        if getattr(spec, name) is not None and kind not in kinds:
            raise SpecError(f"--{name} applies to --log_to {kind}:{KINDS[kind].target}; none given")


def destinations_option() -> Any:
    """The `--log_to` field: destinations, the flag repeatable."""
    return option(
        (),
        help=f"also log the run to an experiment tracker: {_FORMS} (repeatable; needs "
        "dexdash[trackers])",
        check=check_destinations,
        server=SERVER_REFUSAL,
        metavar="DEST",
        nargs="+",
        action="extend",
    )


def tracker_option(help: str) -> Any:
    """A field of one tracker's settings (`mlflow_experiment`): text, or None."""
    return option(None, help=help, check=optional_text, server=SERVER_REFUSAL)


def optional_text(flag: str, value: Any) -> str | None:
    """A non-empty string, or None."""
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise SpecError(f"{flag} must be a non-empty string; got {value!r}")
    return value
