"""Domain errors. Each says what was wrong and what is allowed."""

from __future__ import annotations

from collections.abc import Iterable, Mapping


class DexdashError(Exception):
    """Base of every error dexdash raises on purpose."""


class UnknownNameError(DexdashError, ValueError):
    """A name (task, camera, convention, ...) that is not one of the valid choices."""

    def __init__(self, kind: str, name: object, valid: Iterable[str]) -> None:
        self.kind = kind
        self.name = name
        self.valid = tuple(valid)
        super().__init__(f"unknown {kind} {name!r}; valid: {', '.join(self.valid)}")


class ActionError(DexdashError, ValueError):
    """An action that has the wrong shape or holds NaN or infinity."""


class DatasetError(DexdashError, ValueError):
    """An HDF5 dataset that is missing, unreadable or not in the robomimic layout."""


class CheckpointError(DexdashError, ValueError):
    """A checkpoint that cannot be loaded safely or does not fit the environment."""

    def __init__(self, path: object, message: str) -> None:
        self.path = path
        self.message = message
        super().__init__(f"{path}: {message}")


class SpecError(DexdashError, ValueError):
    """An evaluation spec with invalid or conflicting options."""


class TrainingError(DexdashError, ValueError):
    """Training arguments or a training config that dexdash cannot train with."""


class SimulationError(DexdashError, RuntimeError):
    """The physics became unstable (NaN state, diverging accelerations) during a rollout."""


class PolicyError(DexdashError, RuntimeError):
    """A policy could not act in an episode: a policy server's reply of the wrong shape or
    holding NaN, its error, a lost connection. The runner ends the episode as a rollout
    exception with this message. In a batch, `row_errors` maps the rows it concerns to their
    own message (None: every row) and `actions` (B, 46) holds the other rows' actions, which
    they go on with."""

    def __init__(
        self,
        message: str,
        *,
        row_errors: Mapping[int, str] | None = None,
        actions: object = None,
    ) -> None:
        self.row_errors = None if row_errors is None else dict(row_errors)
        self.actions = actions
        super().__init__(message)


class PolicyServerUnavailable(DexdashError, RuntimeError):
    """A policy server that cannot be reached (after retries) or refuses the connection:
    the run (or job) fails, as its episodes could not run."""
