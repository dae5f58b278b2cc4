"""A URL agent on a local worker runs from the copy the server fetched with its access
checks; a worker never fetches one itself (real `Worker`, real store, a real HTTP host)."""

from __future__ import annotations

import shutil

from dexdash.jobs.store import Store
from dexdash.jobs.worker import Worker
from dexdash.policy.agents.download import cached_path
from dexdash.policy.agents.files import demo_checkpoint_path
from tests.helpers.hub import Answer, LoopbackHub
from tests.helpers.jobs import add_job


def test_a_url_agent_whose_checked_copy_is_gone_is_refused_not_fetched(tmp_path, monkeypatch):
    monkeypatch.setenv("DEXDASH_CACHE", str(tmp_path / "cache"))
    with LoopbackHub() as host, Store(tmp_path / "store.sqlite") as store:
        host.routes["/demo.pth"] = Answer(body=demo_checkpoint_path().read_bytes())
        url = f"{host.url}/demo.pth"
        job_id = add_job(store, url, 2, horizon=5)
        copy = cached_path(url)
        copy.parent.mkdir(parents=True)
        shutil.copyfile(demo_checkpoint_path(), copy)  # what the server fetched at submit
        worker = Worker(store, tmp_path / "runs", "w0")
        first = store.claim_next_episode("w0")
        worker.run_claimed(first)
        assert store.get_episode(job_id, 0).status == "completed"
        worker.close()
        copy.unlink()  # the cache was cleared while the job ran
        second = store.claim_next_episode("w0")
        Worker(store, tmp_path / "runs", "w0").run_claimed(second)
        episode = store.get_episode(job_id, 1)
        assert episode.status == "failed"
        assert "gone from its download cache" in episode.error
        assert "submit the job again" in store.get_job(job_id).error
        assert host.paths() == []  # never fetched by the worker
        assert not copy.exists()
