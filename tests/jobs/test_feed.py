"""`Store.changes()`: the change feed the event stream reads, typed; the one verdict rule in
SQL (progress counts) and in Python (rows and changes) agrees."""

from __future__ import annotations

from dexdash.jobs import Store
from dexdash.jobs.feed import EpisodeChange, JobChange, PromptChange
from dexdash.jobs.records import new_job

# A job's spec is its plan: the expert on lift_box.
EXPERT_PLAN = {
    "agent": "expert",
    "algo_name": "expert",
    "env_args": {"env_name": "lift_box"},
    "horizon": 10,
    "seed": 0,
    "n_rollouts": 4,
}


def _job(store: Store, n: int) -> str:
    return store.create_job(new_job(EXPERT_PLAN, n_episodes=n, seeds=list(range(n)))).id


def _complete(store: Store, job_id: str, index: int, success: bool) -> None:
    claimed = store.claim_next_episode("w", job_id=job_id)
    assert claimed is not None and claimed.index == index
    store.complete_episode(job_id, index, worker="w", stats={}, success=success,
                           label_source="auto")  # fmt: skip


def test_the_feed_reports_what_changed_since_the_last_poll(tmp_path):
    with Store(tmp_path / "store.sqlite") as store:
        before = _job(store, 1)
        feed = store.changes()
        assert feed.poll() == []  # the present state is the baseline
        job_id = _job(store, 2)
        (created,) = feed.poll()
        assert isinstance(created, JobChange) and created.id == job_id
        assert created.status == "queued" and created.progress.queued == 2
        assert before != job_id
        _complete(store, job_id, 0, True)
        changes = feed.poll()
        episode = next(c for c in changes if isinstance(c, EpisodeChange))
        assert (episode.index, episode.status, episode.verdict) == (0, "completed", True)
        job = next(c for c in changes if isinstance(c, JobChange))
        assert job.status == "running" and job.progress.successes == 1
        prompt = store.prompts.open(job_id, "confirm")
        (asked,) = [c for c in feed.poll() if isinstance(c, PromptChange)]
        assert (asked.id, asked.status) == (prompt.id, "pending")
        store.prompts.answer(prompt.id, {"proceed": True}, by="op")
        answered = [c for c in feed.poll() if isinstance(c, PromptChange)]
        assert [(c.status, c.answer, c.answered_by) for c in answered] == [
            ("answered", {"proceed": True}, "op")
        ]
        assert feed.poll() == []
        feed.close()


def test_the_verdict_is_the_latest_label_else_the_episode_success(tmp_path):
    with Store(tmp_path / "store.sqlite") as store:
        job_id = _job(store, 4)  # one episode stays queued: the feed follows the job
        for index, success in enumerate((True, False, True)):
            _complete(store, job_id, index, success)
        store.set_label(job_id, 1, True, by="op")  # a failure relabelled a success
        store.set_label(job_id, 2, False, by="op")  # a success relabelled a failure
        rows = store.episodes(job_id)
        assert [e.verdict for e in rows] == [True, True, False, None]
        assert store.job_progress(job_id).successes == 2  # the SQL form of the rule
        feed = store.changes()
        store.set_label(job_id, 0, False, by="op")
        changes = feed.poll()
        (episode,) = [c for c in changes if isinstance(c, EpisodeChange)]
        assert episode.verdict is False and episode.label is False and episode.success is True
        assert store.job_progress(job_id).successes == 1
        feed.close()
