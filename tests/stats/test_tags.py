"""The failure-tag breakdown on constructed labels."""

from __future__ import annotations

import pytest

from dexdash.jobs.labels import LabelChange, LabelDetails
from dexdash.stats import tag_breakdown


def test_failures_count_each_tag_once_and_successes_apart():
    breakdown = tag_breakdown(
        [
            (False, ["timeout", "collision", "timeout"]),
            (False, ["collision"]),
            (False, []),
            (True, ["unsafe"]),
            (True, []),
        ]
    )
    assert breakdown.n_failures == 3 and breakdown.n_untagged == 1
    assert breakdown.counts == (("collision", 2), ("timeout", 1))
    assert breakdown.as_json()["on_successes"] == {"unsafe": 1}


def test_an_old_history_entry_reads_with_empty_details():
    old = LabelChange.from_json({"label": True, "source": "auto", "by": "w", "at": 1.0})
    assert old.details == LabelDetails() and old.tags == () and old.progress is None
    new = LabelChange(False, "operator", "ana", 2.0, LabelDetails.check(tags=["a"], progress=0))
    assert LabelChange.from_json(new.to_json()) == new


@pytest.mark.parametrize(
    "bad",
    [{"progress": -1}, {"progress": True}, {"tags": "a"}, {"tags": [" "]}, {"note": 3}],
)
def test_bad_details_say_what_is_allowed(bad):
    with pytest.raises(ValueError, match=r"tag|progress|note"):
        LabelDetails.check(**bad)
