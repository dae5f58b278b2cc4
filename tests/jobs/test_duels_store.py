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


def _real_jobs():
    return [
        (new_job(SPEC, n_episodes=2, seeds=[5, 6], real=True), "a.pth"),
        (new_job(SPEC, n_episodes=2, seeds=[5, 6], real=True), "b.pth"),
    ]


def _run(store: Store, episode) -> None:
    store.complete_episode(
        episode.job_id, episode.index, worker="w", stats={"steps": 3}, success=True,
        label_source="operator", labelled_by="ana",
    )  # fmt: skip


def test_a_duel_at_a_robot_runs_one_episode_at_a_time_pair_by_pair(tmp_path: Path):
    with Store(tmp_path / "s.db") as store:
        duel = store.duels.create(_real_jobs(), ["ba", "ab"], real=True)
        a, b = duel.job_ids
        other = store.create_job(new_job(SPEC, n_episodes=1, seeds=[9], real=True))
        assert store.duels.blind().keys() == {a, b}
        assert duel.policy_of(b, 0) == 1 and duel.policy_of(a, 0) == 2
        assert duel.policy_of(a, 1) == 1

        ran = []
        for expected in ((b, 0), (a, 0), None, (a, 1), (b, 1)):
            episode = store.claim_next_episode("w")
            if expected is None:  # pair 0 waits for its preference; the duel holds the robot
                assert episode is None
                store.duels.answer(duel.id, 0, "tie", by="ana")
                continue
            assert (episode.job_id, episode.index) == expected
            assert store.claim_next_episode("w") is None  # one at a time
            assert store.claim_next_episode("w", job_id=a if expected[0] == b else b) is None
            ran.append(expected)
            _run(store, episode)
        assert ran == [(b, 0), (a, 0), (a, 1), (b, 1)]
        assert store.claim_next_episode("w").job_id == other.id  # the duel let the robot go
        assert store.duels.blind().keys() == {a, b}  # until its last pair has a preference
        store.duels.answer(duel.id, 1, "2", by="ana")
        assert store.duels.blind() == {}


def test_a_cancelled_duel_at_a_robot_waits_for_no_preference(tmp_path: Path):
    with Store(tmp_path / "s.db") as store:
        duel = store.duels.create(_real_jobs(), ["ab", "ab"], real=True)
        for _ in range(4):
            episode = store.claim_next_episode("w")
            _run(store, episode)
            if episode.job_id == duel.job_ids[1]:
                store.duels.answer(
                    duel.id, episode.index, "1", by="ana"
                ) if not episode.index else None
        # Both jobs have completed; pair 1 still waits for its preference: still blind.
        assert all(store.get_job(j).status == "completed" for j in duel.job_ids)
        assert store.duels.blind().keys() == set(duel.job_ids)
        cancelled = store.duels.cancel(duel.id)
        assert cancelled.cancelled_at is not None and store.duels.blind() == {}
        with pytest.raises(StateError, match="cancelled"):
            store.duels.answer(duel.id, 1, "2", by="ana")
