"""`dexdash eval --early_stop` on real rollouts: one process, a pool, lockstep batches."""

from __future__ import annotations

import json

import pytest

import dexdash
from dexdash.errors import SpecError
from dexdash.stats.early_stop import log_mixture_ratio


def test_a_decided_run_stops_and_says_so(tmp_path):
    path = tmp_path / "stats.json"
    result = dexdash.evaluate(
        "expert", env="lift_box", n_rollouts=40, seed=0, early_stop={"target": 0.5},
        json_path=path, progress=False,
    )  # fmt: skip
    stats = result.stats
    # The expert succeeds every time: 8 in a row is the first count the rule decides on.
    assert log_mixture_ratio(7, 7, 0.5) < log_mixture_ratio(8, 8, 0.5)
    assert stats["Num_Episode"] == 8 and [e.index for e in result.episodes] == list(range(8))
    early = stats["Early_Stop"]
    assert early["decided"] == "above" and early["decided_at"] == 8
    assert early["stopped_early"] and early["episodes_saved"] == 32
    assert early["interval"][0] > 0.5 and len(early["history"]) == 8
    assert json.loads(path.read_text())["Early_Stop"]["decided"] == "above"


def test_a_pool_stops_handing_out_episodes_and_keeps_those_that_ran():
    result = dexdash.evaluate(
        "expert", env="lift_box", n_rollouts=40, seed=0, workers=2, early_stop=0.5,
        progress=False,
    )  # fmt: skip
    stats = result.stats
    n = stats["Num_Episode"]
    assert 8 <= n < 40
    assert sorted(e.index for e in result.episodes)[:8] == list(range(8))
    assert stats["Early_Stop"]["decided_at"] == 8
    assert stats["Early_Stop"]["episodes_saved"] == 40 - n
    assert stats["Num_Success"] == n  # every episode that ran is in the stats


@pytest.mark.parametrize("sim_threads", ["1", "2"])
def test_lockstep_batches_stop_refilling_their_rows(sim_threads, monkeypatch):
    monkeypatch.setenv("DEXDASH_SIM_THREADS", sim_threads)  # "2": in two lanes of 4 rows
    monkeypatch.setenv("DEXDASH_LANES", "2")
    result = dexdash.evaluate(
        "demo", n_rollouts=64, seed=3, batch_size=4, horizon=120,
        early_stop={"target": 0.2, "level": 0.1}, progress=False,
    )  # fmt: skip
    early = result.stats["Early_Stop"]
    assert early["stopped_early"] and early["decided"] in ("above", "below")
    n = result.stats["Num_Episode"]
    assert n < 64 and early["episodes_saved"] == 64 - n
    assert sorted(e.index for e in result.episodes)[: early["decided_at"]] == list(
        range(early["decided_at"])
    )
    if sim_threads == "1":  # one batch of 4 rows: at most the rows in flight beyond
        assert early["decided_at"] <= n <= early["decided_at"] + 4


def test_without_a_rule_nothing_changes():
    result = dexdash.evaluate("expert", env="lift_box", n_rollouts=3, seed=0, progress=False)
    assert "Early_Stop" not in result.stats and result.stats["Num_Episode"] == 3


def test_a_versus_rule_needs_a_server_and_is_refused_before_anything_runs():
    with pytest.raises(SpecError, match="compares with a job on a server"):
        dexdash.evaluate("expert", env="lift_box", early_stop={"versus": "abc"}, progress=False)
    with pytest.raises(SpecError, match="strictly between 0 and 1"):
        dexdash.evaluate("expert", env="lift_box", early_stop=1.5, progress=False)
