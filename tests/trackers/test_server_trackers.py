"""`dexdash serve --log_to`: every job is logged once it ends; a tracker that is down is
said once, retried, shown in /api/health, and never fails or holds up the job."""

from __future__ import annotations

import logging

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from dexdash.io import faults
from dexdash.jobs.store import Store
from tests.helpers.jobs import running_episode
from tests.helpers.server import shared_settings, start_server, wait_for_group, wait_for_job
from tests.helpers.waiting import wait_for


def test_each_job_is_logged_as_it_ends_and_a_down_tracker_is_retried(tmp_path, caplog):
    caplog.set_level(logging.WARNING, logger="dexdash.trackers")
    blocked = tmp_path / "down"
    blocked.write_text("a file where the tracker's directory should be")
    settings = shared_settings(tmp_path / "runs").model_copy(
        update={
            "viewer": False,
            "workers": 1,
            "log_to": (f"tensorboard:{tmp_path / 'tb'}", f"tensorboard:{blocked}"),
        }
    )
    server = start_server(settings)
    try:
        with server.client() as client:
            body = {"agent": "expert", "env": "lift_box", "n_rollouts": 2, "horizon": 5}
            refused = client.post("/api/jobs", json={**body, "log_to": ["tensorboard:/tmp/x"]})
            assert refused.status_code == 422 and "not taken by the server" in refused.text
            job_id = client.post("/api/jobs", json=body).json()["id"]
            assert wait_for_job(client, job_id, timeout_s=120)["status"] == "completed"

            def states() -> list[dict]:
                return client.get("/api/health").json()["trackers"]

            wait_for(lambda: states()[0]["logged"] == 1 and states()[1]["last_error"], 30)
            up, down = states()
            assert up == {
                "destination": f"tensorboard:{tmp_path / 'tb'}",
                "ok": True,
                "logged": 1,
                "pending": 0,
                "last_error": None,
            }
            assert not down["ok"] and down["pending"] == 1 and down["logged"] == 0
            assert "down" in down["last_error"]
            with server.client(token=None) as anonymous:  # no paths or errors without it
                seen = anonymous.get("/api/health").json()["trackers"]
                assert seen[1]["destination"] == "tensorboard" and seen[1]["last_error"] is None

            blocked.unlink()  # the tracker is back: the job is logged on the next try
            wait_for(lambda: states()[1]["logged"] == 1, 60)
            assert states()[1] == {
                **down,
                "ok": True,
                "logged": 1,
                "pending": 0,
                "last_error": None,
            }
    finally:
        server.stop()
    events = EventAccumulator(str(tmp_path / "tb" / job_id))
    events.Reload()
    assert [s.step for s in events.Scalars("episode/success")] == [0, 1]
    assert events.Scalars("eval/success_rate")[0].value == 0.0  # 5 steps: not lifted
    said = [r.getMessage() for r in caplog.records if r.name == "dexdash.trackers"]
    assert sum("failed" in m for m in said) == 1, said  # once, however many tries
    assert sum("works again" in m for m in said) == 1, said


def test_a_robustness_run_is_logged_as_a_whole_once_its_last_job_ends(tmp_path):
    settings = shared_settings(tmp_path / "runs").model_copy(
        update={"viewer": False, "workers": 1, "log_to": (f"tensorboard:{tmp_path / 'tb'}",)}
    )
    server = start_server(settings)
    try:
        with server.client() as client:
            body = {"agent": "expert", "env": "lift_box", "n_rollouts": 2, "horizon": 5,
                    "seed": 3, "factors": {"distractors": [1, 2]}}  # fmt: skip
            run = client.post("/api/robustness", json=body).json()
            done = wait_for_group(client, f"/api/robustness/{run['id']}")
            # the three jobs, and the run as a whole
            wait_for(lambda: client.get("/api/health").json()["trackers"][0]["logged"] == 4, 60)
    finally:
        server.stop()
    logged = {path.name for path in (tmp_path / "tb").iterdir()}
    jobs = {done["control"]["job_id"], *(r["job_id"] for r in done["rows"])}
    assert logged == {*jobs, run["id"]}
    events = EventAccumulator(str(tmp_path / "tb" / run["id"]))
    events.Reload()
    assert [s.step for s in events.Scalars("episode/success")] == [0, 1]  # the control's
    for row in done["rows"]:
        (rate,) = events.Scalars(f"robustness/distractors/{row['level']}/success_rate")
        assert rate.value == row["success_rate"]
        (p,) = events.Scalars(f"robustness/distractors/{row['level']}/p_value_holm")
        assert p.value == pytest.approx(row["p_value"])


def test_what_was_logged_and_what_waits_survive_a_restart(tmp_path):
    """A job logged before the restart is not logged again; a job that ended while its
    tracker was down is logged after the restart."""
    blocked = tmp_path / "down"
    blocked.write_text("a file where the tracker's directory should be")
    up, down = f"tensorboard:{tmp_path / 'tb'}", f"tensorboard:{blocked}"
    settings = shared_settings(tmp_path / "runs").model_copy(
        update={"viewer": False, "workers": 1, "log_to": (up, down)}
    )

    def states(client) -> list[dict]:
        return client.get("/api/health").json()["trackers"]

    server = start_server(settings)
    try:
        with server.client() as client:
            body = {"agent": "expert", "env": "lift_box", "n_rollouts": 1, "horizon": 5}
            job_id = client.post("/api/jobs", json=body).json()["id"]
            assert wait_for_job(client, job_id, timeout_s=120)["status"] == "completed"
            wait_for(lambda: states(client)[0]["logged"] == 1 and states(client)[1]["last_error"])
    finally:
        server.stop()
    blocked.unlink()  # the tracker is back, and the server restarts

    server = start_server(settings)
    try:
        with server.client() as client:
            wait_for(lambda: states(client)[1]["logged"] == 1, 60)
            first, second = states(client)
            assert first["logged"] == 0 and first["pending"] == 0  # logged before, not again
            assert second["pending"] == 0 and second["last_error"] is None
    finally:
        server.stop()
    assert len(list((tmp_path / "tb" / job_id).glob("events.out.tfevents.*"))) == 1
    events = EventAccumulator(str(blocked / job_id))
    events.Reload()
    assert [s.step for s in events.Scalars("episode/success")] == [0]


def test_a_job_that_ends_while_the_pool_closes_is_logged_once(tmp_path, hold_dataset):
    """At shutdown the pool closes first (its running episode ends within the grace), and
    the trackers after it: the job is logged as the pool closes, or taken for the next start."""
    settings = shared_settings(tmp_path / "runs").model_copy(
        update={
            "viewer": False,
            "workers": 1,
            "shutdown_grace_s": 300.0,
            "log_to": (f"tensorboard:{tmp_path / 'tb'}",),
        }
    )
    server = start_server(settings)
    store = Store(settings.store_path, read_only=True)
    try:
        with server.client() as client:
            body = {"agent": f"replay:{hold_dataset}", "env": "lift_box", "n_rollouts": 1,
                    "horizon": 2000}  # fmt: skip
            job_id = client.post("/api/jobs", json=body).json()["id"]
            wait_for(lambda: running_episode(store, job_id), 60, "the episode to run")
    finally:
        server.stop()
    assert store.get_job(job_id).status == "completed"  # it ended as the pool closed
    store.close()

    server = start_server(settings)  # the job is logged by now, or waits for this start
    try:
        with server.client() as client:

            def logged() -> bool:
                (state,) = client.get("/api/health").json()["trackers"]
                return state["pending"] == 0 and (tmp_path / "tb" / job_id).is_dir()

            wait_for(logged, 60, "the job to be logged")
    finally:
        server.stop()
    assert len(list((tmp_path / "tb" / job_id).glob("events.out.tfevents.*"))) == 1
    events = EventAccumulator(str(tmp_path / "tb" / job_id))
    events.Reload()
    assert [s.step for s in events.Scalars("episode/success")] == [0]


def test_a_server_that_starts_read_only_logs_its_jobs_once_it_can_write(tmp_path):
    runs_dir = tmp_path / "runs"
    runs_dir.mkdir()
    Store(runs_dir / "dexdash.sqlite").close()
    destination = f"tensorboard:{tmp_path / 'tb'}"
    settings = shared_settings(runs_dir).model_copy(
        update={"viewer": False, "workers": 1, "log_to": (destination,)}
    )
    with faults.injected("store", under=runs_dir):  # the store's commits fail: read-only
        server = start_server(settings)
        try:
            with server.client() as client:
                assert client.get("/api/health").json()["status"] == "read_only"
        except BaseException:
            server.stop()
            raise
    try:  # the fault is gone: space is back
        with server.client() as client:
            wait_for(lambda: client.get("/api/health").json()["status"] == "ok", 30)
            body = {"agent": "expert", "env": "lift_box", "n_rollouts": 1, "horizon": 5}
            job_id = client.post("/api/jobs", json=body).json()["id"]
            assert wait_for_job(client, job_id, timeout_s=120)["status"] == "completed"
            # The trackers write what they logged into the store the server now writes.
            wait_for(lambda: client.get("/api/health").json()["trackers"][0]["logged"] == 1, 60)
    finally:
        server.stop()
    with Store(runs_dir / "dexdash.sqlite") as store:
        assert store.tracked.pending(destination) == []
        assert store.tracked.take(destination, [job_id]) == []  # recorded as logged
