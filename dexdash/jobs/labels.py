"""What an operator's label says beyond success: failure tags, a progress score, a note.

Every entry of an episode's label history is a `LabelChange`: the verdict, where it came
from, who gave it and when, and the label's `LabelDetails` (empty for the env's own
judgement). The history is kept as JSON in the store and in the episode's HDF5 file, so an
old history (verdicts only) reads with empty details. `LabelDetails.check` is the one
check of what an operator may send: tags are short texts (a task's `failure_tags`, or
free ones), the progress a whole number 0-100 (how far the episode got, whatever its
verdict), the note a line or a few.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["MAX_NOTE", "MAX_TAG", "MAX_TAGS", "LabelChange", "LabelDetails"]

MAX_TAGS = 16
MAX_TAG = 64  # characters of one tag
MAX_NOTE = 2000  # characters of a note


@dataclass(frozen=True)
class LabelDetails:
    """A label's failure tags (in the order given, without repeats), progress (0-100, None
    when not given) and note (None when not given)."""

    tags: tuple[str, ...] = ()
    progress: int | None = None
    note: str | None = None

    @classmethod
    def check(
        cls,
        *,
        tags: Iterable[str] | None = None,
        progress: int | None = None,
        note: str | None = None,
    ) -> LabelDetails:
        """Checked details: ValueError names the field at fault and what it allows."""
        if isinstance(tags, str):
            raise ValueError(f"tags must be a list of texts; got the text {tags!r}")
        kept: list[str] = []
        for tag in tags or ():
            if not isinstance(tag, str) or not tag.strip() or len(tag.strip()) > MAX_TAG:
                raise ValueError(f"a tag must be a text of 1 to {MAX_TAG} characters; got {tag!r}")
            if tag.strip() not in kept:
                kept.append(tag.strip())
        if len(kept) > MAX_TAGS:
            raise ValueError(f"a label takes at most {MAX_TAGS} tags; got {len(kept)}")
        if progress is not None and (
            isinstance(progress, bool) or not isinstance(progress, int) or not 0 <= progress <= 100
        ):
            raise ValueError(f"progress must be a whole number 0-100; got {progress!r}")
        if note is not None:
            if not isinstance(note, str) or len(note) > MAX_NOTE:
                raise ValueError(f"note must be a text of at most {MAX_NOTE} characters")
            note = note.strip() or None
        return cls(tags=tuple(kept), progress=progress, note=note)

    def to_json(self) -> dict[str, Any]:
        return {"tags": list(self.tags), "progress": self.progress, "note": self.note}


@dataclass(frozen=True)
class LabelChange:
    """One entry of an episode's label history: who said what, when (epoch seconds), and
    what else the label said (`details`)."""

    label: bool
    source: str
    by: str
    at: float
    details: LabelDetails = field(default_factory=LabelDetails)

    @property
    def tags(self) -> tuple[str, ...]:
        return self.details.tags

    @property
    def progress(self) -> int | None:
        return self.details.progress

    @property
    def note(self) -> str | None:
        return self.details.note

    def to_json(self) -> dict[str, Any]:
        """The entry as the history stores it (flat: the details beside the verdict)."""
        return {
            "label": self.label,
            "source": self.source,
            "by": self.by,
            "at": self.at,
            **self.details.to_json(),
        }

    @classmethod
    def from_json(cls, entry: Mapping[str, Any]) -> LabelChange:
        return cls(
            label=bool(entry["label"]),
            source=str(entry["source"]),
            by=str(entry["by"]),
            at=float(entry["at"]),
            details=LabelDetails(
                tags=tuple(entry.get("tags") or ()),
                progress=entry.get("progress"),
                note=entry.get("note"),
            ),
        )
