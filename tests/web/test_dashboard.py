"""The dashboard in real headless Chromium against a real server: the job form, results,
video playback, the operator flow of a real-robot stand-in job, two browsers answering one
prompt, a reload with a pending prompt, label corrections, compare, and the token."""

from __future__ import annotations

import h5py

from tests.helpers.server import wait_for_job
from tests.helpers.waiting import wait_for
from tests.helpers.web import screenshot

# Steps of an episode that runs until the operator stops it (about 2 ms each).
LONG_HORIZON = 20_000


def _fill_form(page, *, episodes: int, horizon: int | None = None, seed: int | None = None):
    page.select_option("#agent-select", "expert")
    page.select_option("#task-select", "lift_box")
    page.fill("input[name=n_rollouts]", str(episodes))
    page.fill("input[name=horizon]", "" if horizon is None else str(horizon))
    page.fill("input[name=seed]", "" if seed is None else str(seed))
    page.fill("input[name=camera_size]", "96")


def _job_row(page, job_id: str):
    return page.locator(f"#jobs-table tr[data-job='{job_id}']")


def _newest_job(api) -> dict:
    return api.get("/api/jobs", params={"limit": 1}).json()["data"][0]


def test_a_job_from_the_form_completes_and_its_video_plays(new_page, api):
    page = new_page()
    _fill_form(page, episodes=3, horizon=60, seed=7)
    page.click("#submit-job")
    page.wait_for_selector("#detail-status.completed", timeout=120_000)
    job = _newest_job(api)
    assert job["spec"]["seed"] == 7 and job["n_episodes"] == 3 and job["spec"]["video"] is True
    assert page.text_content("#detail-id") == job["id"]
    assert "3 of 3 finished" in page.text_content("#detail-progress-text")
    rate = page.text_content("#detail-rate")
    assert "95% interval" in rate
    assert page.locator("#episodes-table tbody tr").count() == 3
    assert _job_row(page, job["id"]).locator(".badge").text_content() == "completed"

    page.click("#episodes-table tr[data-index='1'] button:has-text('video')")
    page.wait_for_function(
        "() => { const v = document.querySelector('#video-player');"
        " return v.readyState >= 2 && v.currentTime > 0 && v.videoWidth > 0; }",
        timeout=20_000,
    )
    src = page.get_attribute("#video-player", "src")
    assert src.endswith(f"/api/jobs/{job['id']}/artifacts/videos/episode_0001.mp4")
    assert page.evaluate("document.querySelector('#video-player').videoWidth") == 96
    hrefs = page.eval_on_selector_all("#downloads a", "as => as.map(a => a.getAttribute('href'))")
    assert f"/api/jobs/{job['id']}/artifacts/stats.json" in hrefs
    assert f"/api/jobs/{job['id']}/artifacts/episodes/episode_0002.hdf5" in hrefs
    screenshot(page, "job")


def test_a_validation_error_is_shown_beside_its_field(new_page, api):
    page = new_page()
    before = api.get("/api/jobs", params={"limit": 1}).json()["count"]
    _fill_form(page, episodes=0)
    page.click("#submit-job")
    error = page.locator(".field-error[data-for=n_rollouts]")
    error.wait_for()
    assert "--n_rollouts must be >= 1" in error.text_content()
    assert "invalid" in page.get_attribute("input[name=n_rollouts]", "class")

    _fill_form(page, episodes=2)
    page.fill("input[name=dp_eval_steps]", "5")
    page.click("#submit-job")
    error = page.locator(".field-error[data-for=dp_eval_steps]")
    error.wait_for()
    assert "diffusion_policy" in error.text_content()
    assert page.locator(".field-error[data-for=n_rollouts]").text_content() == ""
    assert api.get("/api/jobs", params={"limit": 1}).json()["count"] == before
    screenshot(page, "validation_error")


def _start_and_stop(page, episode: int) -> None:
    panel = page.locator("#operator-panel")
    panel.locator(f"text=Ready for episode {episode}?").wait_for(timeout=60_000)
    page.keyboard.press(" ")  # space: start
    page.locator("#operator-buttons button:has-text('Stop episode')").wait_for(timeout=60_000)
    page.click("#operator-buttons button:has-text('Stop episode')")
    panel.locator(f"text=Episode {episode} has ended: success?").wait_for(timeout=60_000)


def test_the_operator_flow_of_a_real_robot_job(new_page, api, server):
    page = new_page()
    _fill_form(page, episodes=2, horizon=LONG_HORIZON, seed=3)
    page.check("input[name=real]")
    page.uncheck("input[name=video]")
    page.click("#submit-job")
    page.locator("#operator-panel").wait_for()
    screenshot(page, "operator_ready")
    job_id = page.text_content("#detail-id")

    _start_and_stop(page, 0)
    screenshot(page, "operator_label")
    page.keyboard.press("y")
    _start_and_stop(page, 1)
    page.click("#operator-buttons button:has-text('No')")

    page.wait_for_selector("#detail-status.completed", timeout=60_000)
    job = wait_for_job(api, job_id)
    assert job["stats"]["Num_Success"] == 1 and job["stats"]["Num_Episode"] == 2
    episodes = api.get(f"/api/jobs/{job_id}/episodes").json()["data"]
    assert [e["verdict"] for e in episodes] == [True, False]
    assert all(e["label_source"] == "operator" and e["stats"]["stopped_early"] for e in episodes)
    for episode, success in zip(episodes, (True, False), strict=True):
        path = server.settings.runs_dir / job_id / episode["artifacts"]["hdf5"]
        with h5py.File(path, "r") as f:
            attrs = f["data"][f"demo_{episode['index']}"].attrs
            assert bool(attrs["success"]) is success and attrs["label_source"] == "operator"
    rows = page.locator("#episodes-table tbody tr")
    rows.nth(1).locator("text=failure").wait_for()
    assert "success" in rows.nth(0).text_content()
    screenshot(page, "operator_done")


def test_two_browsers_answer_the_same_prompt_and_a_reload_keeps_it(new_page, api):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 1, "horizon": LONG_HORIZON,
            "env_kwargs": {"real": True}}  # fmt: skip
    job_id = api.post("/api/jobs", json=body).json()["id"]
    first, second = new_page(), new_page()
    for page in (first, second):
        _job_row(page, job_id).click()
        page.locator("#operator-panel >> text=Ready for episode 0?").wait_for(timeout=60_000)

    second.reload()
    second.wait_for_selector("#server-status.live")
    second.goto(f"{second.url.split('?')[0]}?job={job_id}")
    second.locator("#operator-panel >> text=Ready for episode 0?").wait_for(timeout=30_000)

    # Both show the same prompt; the first press wins, the second is told what counted.
    first.evaluate("window.__held = [...document.querySelectorAll('#operator-buttons button')]")
    second.click("#operator-buttons button:has-text('Start')")
    wait_for(
        lambda: api.get(f"/api/jobs/{job_id}/prompts").json()[0]["answered_at"] is not None,
        10,
        "the second browser's answer to land",
    )
    first.evaluate("window.__held[0].click()")  # the button it still showed
    note = first.locator("#operator-note")
    wait_for(lambda: "Already answered by" in (note.text_content() or ""), 10, "the 409 note")
    # The answer from the other browser shows here without a reload.
    first.locator("#operator-buttons button:has-text('Stop episode')").wait_for(timeout=30_000)
    first.click("#operator-buttons button:has-text('Stop episode')")
    second.locator("#operator-panel >> text=Episode 0 has ended: success?").wait_for(timeout=30_000)
    second.click("#operator-buttons button:has-text('Yes')")
    job = wait_for_job(api, job_id)
    assert job["status"] == "completed" and job["stats"]["Num_Success"] == 1
    prompts = api.get(f"/api/jobs/{job_id}/prompts").json()
    assert [p["kind"] for p in prompts] == ["ready", "stop", "label"]


def test_a_sim_label_is_corrected_keeping_both_labels(new_page, api):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 2, "horizon": 60, "seed": 9}
    job_id = api.post("/api/jobs", json=body).json()["id"]
    wait_for_job(api, job_id)
    page = new_page()
    _job_row(page, job_id).click()
    row = page.locator("#episodes-table tr[data-index='0']")
    row.locator("text=auto").wait_for()
    auto = api.get(f"/api/jobs/{job_id}/episodes").json()["data"][0]["success"]
    row.locator("button:has-text('mark')").click()
    row.locator("text=operator").wait_for()
    text = row.text_content()
    assert f"(auto: {'✓' if auto else '✗'})" in text
    episode = api.get(f"/api/jobs/{job_id}/episodes").json()["data"][0]
    assert episode["success"] is auto and episode["verdict"] is (not auto)
    assert [c["source"] for c in episode["label_history"]] == ["auto", "operator"]


def test_compare_two_jobs(new_page, api):
    ids = []
    for horizon in (200, 3):  # the expert succeeds within 200 steps, never in 3
        body = {"agent": "expert", "env": "lift_box", "n_rollouts": 6, "horizon": horizon,
                "seed": 1}  # fmt: skip
        ids.append(api.post("/api/jobs", json=body).json()["id"])
    for job_id in ids:
        wait_for_job(api, job_id, 120)
    page = new_page()
    for job_id in ids:
        _job_row(page, job_id).locator("input.compare-box").check()
    page.click("#compare-button")
    page.locator("#compare-view").wait_for()
    rows = page.locator("#compare-table tbody tr")
    assert rows.count() == 2
    assert "6/6" in rows.nth(0).text_content() and "100%" in rows.nth(0).text_content()
    assert "0/6" in rows.nth(1).text_content()
    pair = page.locator("#pairs-table tbody tr").first.text_content()
    assert f"{ids[0]} vs {ids[1]}" in pair and "significant" in pair
    assert "not significant" not in pair
    # The same seeds and task: the episodes are compared pair by pair.
    assert "paired (McNemar)" in pair and "6 pairs, 6 vs 0 discordant" in pair
    screenshot(page, "compare")


def test_the_page_asks_for_the_token_once_and_sends_it(new_page, api):
    page = new_page(token=None)
    _fill_form(page, episodes=1, horizon=5)
    page.click("#submit-job")
    page.locator("#token-dialog").wait_for()
    page.fill("#token-input", "s3cret-token")
    page.click("#token-ok")
    page.wait_for_selector("#detail-status.completed", timeout=60_000)
    assert page.evaluate("localStorage.getItem('dexdash-token')") == "s3cret-token"
    # Asked once: the next change goes through without the dialog.
    _fill_form(page, episodes=1, horizon=5)
    page.click("#submit-job")
    wait_for(lambda: api.get("/api/jobs", params={"limit": 1}).json()["data"][0]["n_episodes"] == 1)
    assert not page.locator("#token-dialog").is_visible()


def test_the_embedded_viewer_follows_the_selected_job_and_replays(new_page, api):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 1, "horizon": LONG_HORIZON,
            "env_kwargs": {"real": True}}  # fmt: skip
    job_id = api.post("/api/jobs", json=body).json()["id"]
    api.post(f"/api/jobs/{job_id}/operator", json={"action": "ready"})  # may be early: retried
    page = new_page()
    _job_row(page, job_id).click()
    page.locator("#operator-panel").wait_for()
    if page.locator("#operator-buttons button:has-text('Start')").count():
        page.click("#operator-buttons button:has-text('Start')")
    page.locator("#operator-buttons button:has-text('Stop episode')").wait_for(timeout=60_000)
    viewer = api.get("/api/viewer").json()
    frame = page.locator("#viewer-frame")
    assert frame.get_attribute("src") == f"http://127.0.0.1:{viewer['port']}/"
    # Selecting the job made the viewer follow its running episode.
    wait_for(
        lambda: (api.get("/api/viewer").json()["showing"] or {}).get("job_id") == job_id,
        30,
        "the viewer to show the selected job",
    )
    page.locator("#viewer-showing >> text=live · episode 0").wait_for()
    page.wait_for_timeout(3000)  # let the scene load in the frame for the screenshot
    screenshot(page, "viewer_live")
    page.click("#operator-buttons button:has-text('Stop episode')")
    page.locator("#operator-panel >> text=success?").wait_for(timeout=30_000)
    page.click("#operator-buttons button:has-text('No')")  # keys go to the viewer if it has focus
    wait_for_job(api, job_id)
    row = page.locator("#episodes-table tr[data-index='0']")
    row.locator("text=failure").wait_for()
    row.locator("button:has-text('replay')").click()
    page.locator("#viewer-showing >> text=replay · episode 0").wait_for(timeout=30_000)
    assert api.get("/api/viewer").json()["showing"] == {
        "kind": "replay", "job_id": job_id, "episode_index": 0,
    }  # fmt: skip
    api.post("/api/viewer/follow")


def test_the_estop_button_holds_a_robot_agent(new_page, api, tmp_path):
    from tests.helpers.robot import AgentProcess, write_demos

    # 100 s of actions at the agent's 20 Hz: the e-stop, not the replay's end, ends the
    # episode even when a loaded machine is slow to show the page's buttons.
    demos = write_demos(tmp_path / "demos.hdf5", n_demos=1, n_steps=2_000, dx_m=0.0004)
    agent = AgentProcess()
    try:
        body = {"agent": f"replay:{demos}", "robot": agent.address, "n_rollouts": 1, "seed": 0}
        job_id = api.post("/api/jobs", json=body).json()["id"]
        page = new_page()
        _job_row(page, job_id).click()
        page.locator("#operator-panel >> text=Ready for episode 0?").wait_for(timeout=60_000)
        assert page.locator("#estop-button").is_visible()
        page.click("#operator-buttons button:has-text('Start')")
        page.locator("#operator-buttons button:has-text('Stop episode')").wait_for(timeout=60_000)
        page.click("#estop-button")
        page.locator("#estop-state >> text=e-stop latched").wait_for(timeout=20_000)
        assert api.get(f"/api/jobs/{job_id}/robot").json()["estopped"] is True
        page.locator("#operator-panel >> text=Episode 0 has ended: success?").wait_for(
            timeout=30_000
        )
        screenshot(page, "estop")
        page.click("#operator-buttons button:has-text('No')")
        episode = wait_for_job(api, job_id)
        row = api.get(f"/api/jobs/{job_id}/episodes").json()["data"][0]
        assert episode["status"] == "completed" and row["stats"]["robot"]["estopped"]
    finally:
        agent.kill()


def test_a_sweep_is_queued_from_the_form_with_several_agents(new_page, api):
    page = new_page()
    _fill_form(page, episodes=2, horizon=40, seed=11)
    page.check("#sweep-mode")
    assert page.text_content("#submit-job") == "Queue sweep"
    assert page.locator("#sweep-hint").is_visible()
    assert page.eval_on_selector(
        "#agent-select option[value='__upload__']", "o => o.hidden && o.disabled"
    )
    # One agent is not a sweep: said beside the field, nothing is stored.
    before = api.get("/api/sweeps").json()["count"]
    page.select_option("#agent-select", ["expert"])
    page.click("#submit-job")
    error = page.locator(".field-error[data-for=agent]")
    error.wait_for()
    assert error.text_content() == "a sweep runs two or more agents; 1 chosen"
    assert api.get("/api/sweeps").json()["count"] == before

    page.select_option("#agent-select", ["demo", "expert"])
    page.click("#submit-job")
    page.locator("#sweep-view").wait_for()
    sweep = api.get("/api/sweeps", params={"limit": 1}).json()["data"][0]
    assert page.text_content("#sweep-id") == sweep["id"]
    jobs = [api.get(f"/api/jobs/{job_id}").json() for job_id in sweep["job_ids"]]
    assert sorted(job["spec"]["agent"] for job in jobs) == ["demo", "expert"]
    # The form's fields are every job's: the same episodes, on the same seeds.
    for job in jobs:
        assert (job["spec"]["seed"], job["n_episodes"], job["spec"]["horizon"]) == (11, 2, 40)
        assert job["spec"]["env"] == "lift_box"
    for job_id in sweep["job_ids"]:
        wait_for_job(api, job_id, 240)
    page.locator("#sweep-status:text-is('completed')").wait_for(timeout=30_000)
    assert page.locator("#sweep-table tbody tr").count() == 2
    screenshot(page, "sweep_from_form")

    # Back to one agent: a job again, the upload offered again.
    page.uncheck("#sweep-mode")
    assert page.text_content("#submit-job") == "Queue job"
    assert not page.eval_on_selector("#agent-select", "s => s.multiple")
    assert not page.eval_on_selector("#agent-select option[value='__upload__']", "o => o.hidden")


def test_the_forms_bounds_come_from_the_servers_job_schema(new_page, api):
    page = new_page()
    page.wait_for_function("document.querySelector('input[name=n_rollouts]').max !== ''")
    fields = api.get("/openapi.json").json()["components"]["schemas"]["JobCreate"]["properties"]
    for name in ("n_rollouts", "horizon", "dp_eval_steps"):
        assert float(page.get_attribute(f"input[name={name}]", "min")) == fields[name]["minimum"]
        assert float(page.get_attribute(f"input[name={name}]", "max")) == fields[name]["maximum"]
    assert page.get_attribute("input[name=seed]", "min") == "0"
    assert page.get_attribute("input[name=camera_size]", "min") == "16"  # the form's own floor
