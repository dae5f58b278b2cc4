"""The job form's task picker in real headless Chromium: every task of GET /api/tasks is a
choice, the chosen task's description shows under the picker, and a task with several
object sets offers them, the choice reaching the job's env kwargs."""

from __future__ import annotations

from tests.helpers.web import screenshot


def test_the_task_picker_describes_each_task(new_page, api):
    tasks = api.get("/api/tasks").json()["tasks"]
    page = new_page()
    options = page.eval_on_selector_all(
        "#task-select option", "os => os.map(o => [o.value, o.title])"
    )
    assert options == [["", ""], *([t["name"], t["description"]] for t in tasks)]
    assert page.text_content("#task-hint") == "The task the checkpoint was trained on."
    for task in tasks:
        page.select_option("#task-select", task["name"])
        assert page.text_content("#task-hint") == task["description"]
    page.select_option("#task-select", "handover")
    screenshot(page, "task_picker")


def test_the_form_offers_a_tasks_object_sets_and_sends_the_choice(new_page, api):
    sets = {t["name"]: t["object_sets"] for t in api.get("/api/tasks").json()["tasks"]}
    assert sets["packaging"] == ["train", "unseen"] and sets["lift_box"] == ["train"]
    page = new_page()
    assert page.is_hidden("#objects-row")
    page.select_option("#task-select", "lift_box")
    assert page.is_hidden("#objects-row")
    page.select_option("#agent-select", "expert")
    page.select_option("#task-select", "packaging")
    assert page.is_visible("#objects-row")
    options = page.eval_on_selector_all("#objects-select option", "os => os.map(o => o.value)")
    assert options == ["train", "unseen"]
    page.select_option("#objects-select", "unseen")
    page.fill("input[name=n_rollouts]", "1")
    page.fill("input[name=horizon]", "20")
    page.uncheck("input[name=video]")
    screenshot(page, "object_sets")
    page.click("#submit-job")
    page.wait_for_selector("#detail-status.completed", timeout=120_000)
    job = api.get("/api/jobs", params={"limit": 1}).json()["data"][0]
    assert job["spec"]["env"] == "packaging"
    assert job["spec"]["env_kwargs"] == {"objects": "unseen"}
