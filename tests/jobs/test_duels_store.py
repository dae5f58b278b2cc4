"""Duels in the store: two jobs and the duel in one transaction, each pair's order kept,
the first preference for a pair wins."""

from __future__ import annotations

from pathlib import Path

import pytest

from dexdash.jobs import StateError, Store, UnknownDuelError
from dexdash.jobs.records import new_job

SPEC = {"agent": "demo", "algo_name": "bc", "env_args": {"env_name": "lift_box"},
        "horizon": 10, "seed": 1, "n_rollouts": 2}  # fmt: skip


def _jobs(seeds_b=(5, 6)):
    return [
        (new_job(SPEC, n_episodes=2, seeds=[5, 6]), "a.pth"),
        (new_job(SPEC, n_episodes=2, seeds=list(seeds_b)), "b.pth"),
    ]


def test_a_duel_keeps_its_jobs_orders_and_first_answers(tmp_path: Path):
    with Store(tmp_path / "s.db") as store:
        duel = store.duels.create(_jobs(), ["ba", "ab"])
        assert duel.agents == ("a.pth", "b.pth") and duel.orders == ("ba", "ab")
        assert [store.get_job(j).n_episodes for j in duel.job_ids] == [2, 2]
        answered = store.duels.answer(duel.id, 1, "2", by="ana")
        assert answered.answers[1].preference == "2" and answered.answers[1].by == "ana"
        with pytest.raises(StateError, match="first answer wins"):
            store.duels.answer(duel.id, 1, "1", by="bo")
        with pytest.raises(ValueError, match="pair"):
            store.duels.answer(duel.id, 2, "1", by="bo")
        with pytest.raises(Exception, match="preference"):
            store.duels.answer(duel.id, 0, "A", by="bo")
        assert store.duels.get(duel.id).answers.keys() == {1}
        assert store.duels.count() == 1 and store.duels.list()[0].id == duel.id
        with pytest.raises(UnknownDuelError):
            store.duels.get("nosuch")


def test_a_bad_duel_stores_nothing(tmp_path: Path):
    with Store(tmp_path / "s.db") as store:
        with pytest.raises(ValueError, match="same seeds"):
            store.duels.create(_jobs(seeds_b=(5, 7)), ["ab", "ab"])
        with pytest.raises(ValueError, match="orders"):
            store.duels.create(_jobs(), ["ab"])
        with pytest.raises(Exception, match="order"):
            store.duels.create(_jobs(), ["ab", "xy"])
        assert store.duels.count() == 0 and store.count_jobs() == 0
