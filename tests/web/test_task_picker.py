"""The job form's task picker in real headless Chromium: every task of GET /api/tasks is a
choice, and the chosen task's description shows under the picker."""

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
