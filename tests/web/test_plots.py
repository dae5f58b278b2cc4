"""The dashboard's plots (web/plot.js) in real headless Chromium against a real server: a
job's success interval and histograms drawn from its real episodes, the confidence
sequence of an early-stopped job, the compare view's intervals side by side, a sweep's
rate against epoch (or agent) with the best marked, and a task's leaderboard of
Bradley-Terry scores; at desktop and phone width. Screenshots go to `test-artifacts/`."""

from __future__ import annotations

from itertools import pairwise

import pytest
from axe_playwright_python.sync_playwright import Axe

from tests.helpers.server import wait_for_job
from tests.helpers.waiting import wait_for
from tests.helpers.web import screenshot

PHONE = {"viewport": {"width": 390, "height": 844}, "is_mobile": True, "has_touch": True}

# The bars of a histogram, and the marks of an interval plot, as the page drew them.
BARS = """box => [...box.querySelectorAll('.bar')].map(b =>
  [Number(b.dataset.lo), Number(b.dataset.hi), Number(b.dataset.count)])"""
# The text a label shows (its <title>, the whole name on hover, left out).
SHOWN = "[...t.childNodes].filter(n => n.nodeType === 3).map(n => n.data).join('')"
MARKS = """box => [...box.querySelectorAll('.mark')].map(m => ({name: m.dataset.name,
  value: Number(m.dataset.value), lo: Number(m.dataset.lo), hi: Number(m.dataset.hi)}))"""


def _run(api, *, n: int, horizon: int, seed: int = 1) -> dict:
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": n, "horizon": horizon,
            "seed": seed}  # fmt: skip
    job_id = api.post("/api/jobs", json=body).json()["id"]
    return wait_for_job(api, job_id, 120)


def _assert_histogram_of(page, selector: str, values: list[float]) -> list:
    """The histogram in `selector` holds each value in exactly one bar, the bars adjoin."""
    bars = page.eval_on_selector(selector, BARS)
    assert bars and sum(count for *_, count in bars) == len(values)
    for lo, hi, count in bars:
        assert count == sum(lo <= v < hi for v in values), (selector, lo, hi, values)
    assert all(a[1] == b[0] for a, b in pairwise(bars)), bars
    return bars


def _axis_labels(page, selector: str) -> list[str]:
    return page.eval_on_selector_all(f"{selector} .axis-label", "ts => ts.map(t => t.textContent)")


def test_a_timed_jobs_stalled_steps_are_shown(new_page, api):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 3, "horizon": 40, "seed": 2,
            "timing": {"latency_ms": 200, "jitter_ms": 60}}  # fmt: skip
    job_id = api.post("/api/jobs", json=body).json()["id"]
    job = wait_for_job(api, job_id, 120)
    assert job["stats"]["Latency_Model"] == "latency 200 ms + U(0, 60) ms per request"
    episodes = api.get(f"/api/jobs/{job_id}/episodes").json()["data"]
    stalled = [e["stats"]["stalled_steps"] for e in episodes]
    assert job["stats"]["Stalled_Steps"] == pytest.approx(sum(stalled) / 3)
    assert all(s >= 4 for s in stalled)  # 200 ms or more: four steps held per answer at least
    page = new_page(path=f"/?job={job_id}")
    page.locator("#plot-stalled svg .bar").first.wait_for()
    _assert_histogram_of(page, "#plot-stalled", stalled)
    assert _axis_labels(page, "#plot-stalled") == ["episodes", "stalled steps per episode"]
    spec = page.locator("#detail-spec").inner_text()
    assert "timing latency 200 ms + U(0, 60) ms" in spec and "stalled steps per episode" in spec
    row = page.locator("#episodes-table tr[data-index='0'] td").nth(4).inner_text()
    assert row == f"{episodes[0]['stats']['steps']} ({stalled[0]} stalled)"
    page.locator("#job-plots").scroll_into_view_if_needed()
    screenshot(page, "job_plots_timing")


def test_the_plot_primitives_in_the_browser(new_page):
    page = new_page()
    got = page.evaluate(
        """async () => {
          const p = await import('/plot.js');
          return {
            ticks: p.niceTicks(0, 1, 5),
            ticks_small: p.niceTicks(0.0003, 0.0021, 4),
            same: p.bins([60, 60, 60], { integer: true }),
            spread: p.bins([0.12, 0.18, 0.35, 0.9]),
            ints: p.bins([1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 200], { integer: true }).length,
            format: p.tickFormat([0, 0.0005, 0.001]).call(null, 0.0005),
            percent: p.percent(0.35),
          };
        }"""
    )
    assert got["ticks"] == [0, 0.2, 0.4, 0.6, 0.8, 1]
    assert got["ticks_small"] == [0.0005, 0.001, 0.0015, 0.002]
    assert got["same"] == [{"lo": 60, "hi": 61, "count": 3}]
    assert got["spread"] == [
        {"lo": 0, "hi": 0.5, "count": 3}, {"lo": 0.5, "hi": 1, "count": 1}
    ]  # fmt: skip
    assert got["ints"] == 5  # 200 wide in about five bins of width 50
    assert got["format"] == "0.0005" and got["percent"] == "35%"


def test_a_jobs_plots_are_drawn_from_its_episodes(new_page, api):
    job = _run(api, n=6, horizon=200)
    episodes = api.get(f"/api/jobs/{job['id']}/episodes").json()["data"]
    done = [e for e in episodes if e["status"] == "completed"]
    assert len(done) == 6
    page = new_page(path=f"/?job={job['id']}")
    page.locator("#plot-latency svg .bar").first.wait_for()

    [mark] = page.eval_on_selector("#plot-success", MARKS)
    assert mark["value"] == pytest.approx(job["success_rate"])
    assert [mark["lo"], mark["hi"]] == pytest.approx(job["success_rate_ci95"])
    assert mark["name"] == f"{job['progress']['successes']}/6"
    ticks = page.eval_on_selector_all("#plot-success .tick", "ts => ts.map(t => t.textContent)")
    assert ticks[0] == "0%" and ticks[-1] == "100%"

    steps = [e["stats"]["steps"] for e in done]
    _assert_histogram_of(page, "#plot-steps", steps)
    _assert_histogram_of(page, "#plot-seconds", [e["stats"]["seconds"] for e in done])
    latency_ms = [1000 * e["stats"]["policy_latency_mean_s"] for e in done]
    bars = _assert_histogram_of(page, "#plot-latency", latency_ms)
    assert bars[0][0] <= min(latency_ms) and bars[-1][1] > max(latency_ms)
    assert _axis_labels(page, "#plot-steps") == ["episodes", "steps per episode"]
    assert _axis_labels(page, "#plot-seconds") == ["episodes", "seconds per episode"]
    latency_axes = ["episodes", "mean policy latency per episode (ms)"]
    assert _axis_labels(page, "#plot-latency") == latency_axes

    # Each chart is an image with a name that says what it shows, the same as its <title>.
    charts = page.eval_on_selector_all(
        "#job-plots svg",
        "ss => ss.map(s => [s.getAttribute('role'), s.getAttribute('aria-label'),"
        " s.querySelector(':scope > title').textContent])",
    )
    assert len(charts) == 4
    for role, label, title in charts:
        assert role == "img" and label == title
    assert f"6 episodes, {min(steps)} to {max(steps)} steps" in charts[1][1]
    assert "the mean of each of 6 episodes" in charts[3][1]
    # As wide as its box.
    widths = page.eval_on_selector_all(
        "#job-plots .plot-box",
        "bs => bs.filter(b => b.firstChild)"
        ".map(b => [b.clientWidth, b.firstChild.width.baseVal.value])",
    )
    assert all(abs(box - drawn) <= 1 for box, drawn in widths), widths
    page.locator("#job-plots").scroll_into_view_if_needed()
    screenshot(page, "job_plots")

    phone = new_page(path=f"/?job={job['id']}", **PHONE)
    phone.locator("#plot-latency svg .bar").first.wait_for()
    phone.wait_for_timeout(300)
    scroll, inner = phone.evaluate("[document.documentElement.scrollWidth, innerWidth]")
    assert scroll <= inner == 390
    drawn = phone.eval_on_selector("#plot-steps svg", "s => s.width.baseVal.value")
    assert drawn <= 390 - 20
    phone.locator("#job-plots").scroll_into_view_if_needed()
    screenshot(phone, "job_plots_390")


def test_a_job_without_a_completed_episode_shows_no_plots(new_page, api):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 1, "horizon": 20_000,
            "env_kwargs": {"real": True}}  # fmt: skip
    job_id = api.post("/api/jobs", json=body).json()["id"]  # waits for its operator
    page = new_page(path=f"/?job={job_id}")
    page.locator("#operator-panel").wait_for()
    assert page.text_content("#detail-id") == job_id
    assert page.locator("#job-plots").is_hidden()
    assert page.locator("#job-plots svg").count() == 0


def test_compare_plots_the_intervals_side_by_side(new_page, api):
    jobs = [_run(api, n=4, horizon=horizon, seed=2) for horizon in (200, 3)]
    page = new_page()
    for job in jobs:
        page.locator(f"#jobs-table tr[data-job='{job['id']}'] input.compare-box").check()
    page.click("#compare-button")
    page.locator("#compare-plot svg .mark").nth(1).wait_for()
    marks = page.eval_on_selector("#compare-plot", MARKS)
    assert [m["name"] for m in marks] == [f"{j['id']} · expert" for j in jobs]
    for mark, job in zip(marks, jobs, strict=True):
        assert mark["value"] == pytest.approx(job["success_rate"])
        assert [mark["lo"], mark["hi"]] == pytest.approx(job["success_rate_ci95"])
    assert marks[0]["value"] == 1 and marks[1]["value"] == 0  # within 200 steps, never in 3
    label = page.get_attribute("#compare-plot svg", "aria-label")
    assert f"{jobs[0]['id']} 100%" in label and f"{jobs[1]['id']} 0%" in label
    assert _axis_labels(page, "#compare-plot") == ["success rate (Wilson 95% interval)"]
    # One axis for both: the rows' whiskers share the same 0% and 100% positions.
    ticks = page.eval_on_selector_all("#compare-plot .tick", "ts => ts.map(t => t.textContent)")
    assert ticks[0] == "0%" and ticks[-1] == "100%"
    assert page.locator("#compare-table tbody tr").count() == 2
    screenshot(page, "compare_plot")

    # On a small phone the job names go above their rows, whole.
    phone = new_page(**{**PHONE, "viewport": {"width": 360, "height": 800}})
    for job in jobs:
        phone.locator(f"#jobs-table tr[data-job='{job['id']}'] input.compare-box").check()
    phone.click("#compare-button")
    phone.locator("#compare-plot svg .mark").nth(1).wait_for()
    names = phone.eval_on_selector_all(
        "#compare-plot .row-label",
        f"ts => ts.map(t => [{SHOWN}, t.getAttribute('text-anchor')])",
    )
    assert names == [[f"{j['id']} · expert", "start"] for j in jobs]
    phone.wait_for_timeout(300)
    assert phone.evaluate("document.documentElement.scrollWidth") <= 360
    phone.locator("#compare-view").scroll_into_view_if_needed()
    screenshot(phone, "compare_plot_360")


# The band of the confidence sequence: its points, and where its reference and decision are.
BAND = """box => { const s = box.querySelector('svg');
  const y = (sel) => s.querySelector(sel) && Number(s.querySelector(sel).getAttribute('y1'));
  const x = (sel) => s.querySelector(sel) && Number(s.querySelector(sel).getAttribute('x1'));
  return {points: Number(s.querySelector('.band').dataset.points), ref: y('.ref'),
    decision: x('.decision'), notRun: !!s.querySelector('.not-run'),
    label: s.getAttribute('aria-label'), ref_label: s.querySelector('.ref-label').textContent,
    axes: [...s.querySelectorAll('.axis-label')].map(t => t.textContent),
    ticks: [...s.querySelectorAll('.axis-y .tick')]
      .map(t => [t.textContent, Number(t.getAttribute('y')) - 4])}; }"""


def _early_stopped(api, body: dict) -> dict:
    job_id = api.post("/api/jobs", json=body).json()["id"]
    wait_for_job(api, job_id, 240)
    return api.get(f"/api/jobs/{job_id}").json()


def _y_of(ticks: list, value: float) -> float:
    """Where `value` is on the vertical axis, from two of its ticks."""
    (t0, y0), (t1, y1) = [(float(t), y) for t, y in (ticks[0], ticks[-1])]
    return y0 + (value - t0) * (y1 - y0) / (t1 - t0)


def test_an_early_stopped_job_shows_its_confidence_sequence_and_decision(new_page, api):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 14, "horizon": 200, "seed": 5,
            "early_stop": {"target": 0.5}}  # fmt: skip
    job = _early_stopped(api, body)
    es = job["early_stop"]
    assert es["decided"] == "above" and es["stopped_early"] and es["episodes_saved"] > 0
    page = new_page(path=f"/?job={job['id']}")
    page.locator("#plot-early-stop svg .decision").wait_for(state="attached")
    text = page.text_content("#early-stop-text")
    assert f"Decided: above 0.5 after {es['decided_at']} episodes" in text
    assert f"{es['episodes_saved']} episodes saved" in text
    band = page.eval_on_selector("#plot-early-stop", BAND)
    assert band["points"] == len(es["history"]) == es["n"]
    assert band["ref"] == pytest.approx(_y_of(band["ticks"], 0.5), abs=0.6)
    assert band["ref_label"] == "target 0.5" and band["notRun"]
    assert band["axes"] == ["success rate", "episodes"]
    assert "95% confidence sequence" in band["label"] and text in band["label"]
    # The decision is at its episode on an axis of all the job's episodes.
    ticks_x = page.eval_on_selector_all(
        "#plot-early-stop .axis-x .tick",
        "ts => ts.map(t => [Number(t.textContent), Number(t.getAttribute('x'))])",
    )
    (n0, x0), (n1, x1) = ticks_x[0], ticks_x[-1]
    assert band["decision"] == pytest.approx(
        x0 + (es["decided_at"] - n0) * (x1 - x0) / (n1 - n0), abs=0.6
    )
    assert ticks_x[0][0] == 0 and ticks_x[-1][0] <= job["n_episodes"]
    # Its success plot draws the target too.
    assert page.locator("#plot-success .ref").count() == 1
    page.locator("#job-plots").scroll_into_view_if_needed()
    screenshot(page, "early_stop_target")


def test_an_undecided_job_says_what_its_interval_still_holds(new_page, api):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 3, "horizon": 200, "seed": 5,
            "early_stop": {"target": 0.5}}  # fmt: skip
    job = _early_stopped(api, body)  # three successes do not decide at level 0.05
    es = job["early_stop"]
    assert es["decided"] is None and not es["stopped_early"] and es["n"] == 3
    page = new_page(path=f"/?job={job['id']}")
    page.locator("#plot-early-stop svg .band").wait_for(state="attached")
    lo, hi = es["interval"]
    assert page.text_content("#early-stop-text") == (
        f"Not decided after 3 episodes: the success rate is between {lo:.2f} and {hi:.2f} "
        "(95% confidence sequence), which holds the target 0.5."
    )
    band = page.eval_on_selector("#plot-early-stop", BAND)
    assert band["points"] == 3 and band["decision"] is None and not band["notRun"]


def test_a_job_stopped_against_another_shows_the_pairs_it_won(new_page, api):
    base = {"agent": "expert", "env": "lift_box", "n_rollouts": 12, "seed": 9}
    good = _early_stopped(api, {**base, "horizon": 200})
    bad = _early_stopped(api, {**base, "horizon": 3, "early_stop": {"versus": good["id"]}})
    es = bad["early_stop"]
    assert es["decided"] == "worse" and es["rule"] == "versus"
    page = new_page(path=f"/?job={bad['id']}")
    page.locator("#plot-early-stop svg .decision").wait_for(state="attached")
    text = page.text_content("#early-stop-text")
    assert f"Decided: worse than job {good['id']} after {es['decided_at']} discordant pairs" in text
    band = page.eval_on_selector("#plot-early-stop", BAND)
    assert band["points"] == len(es["history"])
    assert band["ref"] == pytest.approx(_y_of(band["ticks"], 0.5), abs=0.6)
    assert band["ref_label"] == "even (0.5)" and not band["notRun"]
    assert band["axes"] == ["P(this job wins a pair)", f"discordant pairs with job {good['id']}"]
    assert page.locator("#plot-success .ref").count() == 0
    page.locator("#job-plots").scroll_into_view_if_needed()
    screenshot(page, "early_stop_versus")


def _sweep_done(api, body: dict | None = None, *, sweep: dict | None = None) -> dict:
    """The sweep of `body` (or the one posted, `sweep`) once completed."""
    if sweep is None:
        reply = api.post("/api/sweeps", json=body)
        assert reply.status_code == 201, reply.text
        sweep = reply.json()
    sweep_id = sweep["id"]
    for job_id in sweep["job_ids"]:
        wait_for_job(api, job_id, 240)
    return wait_for(
        lambda: (s := api.get(f"/api/sweeps/{sweep_id}").json())["status"] == "completed" and s,
        30,
        f"sweep {sweep_id} to complete",
    )


def _serious(page) -> list[str]:
    violations = Axe().run(page).response["violations"]
    return [
        f"{v['impact']} {v['id']}: {[(n['target'], n.get('failureSummary')) for n in v['nodes']]}"
        for v in violations
        if v["impact"] in ("serious", "critical")
    ]


def test_a_sweep_of_agents_without_epochs_plots_them_in_order_the_best_marked(
    new_page, api, hold_dataset
):
    page = new_page()  # open before the sweep exists: it arrives over the event stream
    agents = [f"replay:{hold_dataset}", "expert"]
    body = {"agents": agents, "env": "lift_box", "n_rollouts": 3, "horizon": 200, "seed": 4}
    posted = api.post("/api/sweeps", json=body).json()
    page.locator(f"#sweeps-table tr[data-sweep='{posted['id']}'] button").click()
    page.locator("#sweep-plot svg .mark").nth(1).wait_for()
    sweep = _sweep_done(api, sweep=posted)
    assert sweep["best"]["agent"] == "expert"
    # The view follows the sweep's jobs until it is done.
    page.locator("#sweep-status:text-is('completed')").wait_for(timeout=30_000)
    page.locator("#sweep-table tr.best-row").wait_for()
    marks = page.eval_on_selector("#sweep-plot", MARKS)
    assert [m["name"] for m in marks] == ["replay:hold.hdf5", "expert"]
    for mark, point in zip(marks, sweep["points"], strict=True):
        assert mark["value"] == pytest.approx(point["success_rate"])
        assert [mark["lo"], mark["hi"]] == pytest.approx(point["ci95"])
    # Named in order along the axis, the best ringed and labelled.
    ticks = page.eval_on_selector_all("#sweep-plot .axis-x .tick", f"ts => ts.map(t => {SHOWN})")
    assert ticks == ["replay:hold.hdf5", "expert"]
    best = page.eval_on_selector_all("#sweep-plot .mark.best", "ms => ms.map(m => m.dataset.name)")
    assert best == ["expert"]
    assert page.text_content("#sweep-plot .best-label") == "best"
    assert _axis_labels(page, "#sweep-plot") == ["success rate", "agent"]
    summary = page.text_content("#sweep-summary")
    assert summary.startswith("Best: expert, 100% (3/3")
    assert "exact McNemar p = 0.250 over 3 paired episodes (3 vs 0 discordant)" in summary
    assert "not distinguishable" in summary
    assert page.locator("#sweep-table tbody tr").count() == 2
    assert (
        page.locator("#sweep-table tr.best-row").get_attribute("data-job")
        == sweep["best"]["job_id"]
    )
    assert _serious(page) == []
    screenshot(page, "sweep_named")


def test_a_sweep_over_epochs_plots_the_rate_against_the_epoch(new_page, api, tmp_path):
    import torch

    from dexdash.policy.agents.files import demo_checkpoint_path

    raw = torch.load(demo_checkpoint_path(), weights_only=True)
    agents = []
    for epoch in (30, 10, 20):
        raw["variable_state"] = {"epoch": epoch}
        torch.save(raw, tmp_path / f"model_{epoch}.pth")
        agents.append(str(tmp_path / f"model_{epoch}.pth"))
    body = {"agents": agents, "env": "lift_box", "n_rollouts": 2, "horizon": 4, "seed": 3}
    sweep = _sweep_done(api, body)
    assert [p["epoch"] for p in sweep["points"]] == [10, 20, 30]
    page = new_page(path=f"/?sweep={sweep['id']}")
    page.locator("#sweep-plot svg .mark").nth(2).wait_for()
    xs = page.eval_on_selector_all(
        "#sweep-plot .mark circle", "cs => cs.map(c => Number(c.getAttribute('cx')))"
    )
    # On a linear epoch axis: 10, 20 and 30 evenly spaced, left to right.
    assert xs[0] < xs[1] < xs[2] and xs[2] - xs[1] == pytest.approx(xs[1] - xs[0])
    ticks = page.eval_on_selector_all(
        "#sweep-plot .axis-x .tick", "ts => ts.map(t => t.textContent)"
    )
    assert {"10", "20", "30"} <= set(ticks)
    assert _axis_labels(page, "#sweep-plot") == ["success rate", "training epoch"]
    # Four steps lift nothing: all at 0, the tie to the earliest epoch.
    assert page.eval_on_selector("#sweep-plot .mark.best", "m => m.dataset.name") == "10"
    assert page.text_content("#sweep-summary").startswith(
        "Tied on success rate; first by the tie-break (the higher interval bound, then the "
        "earlier epoch): epoch 10 (model_10.pth), 0%"
    )
    label = page.get_attribute("#sweep-plot svg", "aria-label")
    assert "against training epoch" in label and "3 points" in label
    cells = page.eval_on_selector_all(
        "#sweep-table tbody tr", "rs => rs.map(r => r.cells[0].textContent)"
    )
    assert cells == ["10", "20", "30"]
    screenshot(page, "sweep_epochs")
    phone = new_page(path=f"/?sweep={sweep['id']}", **PHONE)
    phone.locator("#sweep-plot svg .mark").nth(2).wait_for()
    phone.wait_for_timeout(300)
    assert phone.evaluate("document.documentElement.scrollWidth") <= 390
    screenshot(phone, "sweep_epochs_390")


def test_the_leaderboard_plots_the_bradley_terry_scores_of_a_task(new_page, api, hold_dataset):
    for body in (
        {"agent": "expert", "horizon": 200},
        {"agent": "expert", "horizon": 3},
        {"agent": f"replay:{hold_dataset}", "horizon": 200},
    ):
        wait_for_job(api, api.post("/api/jobs", json={
            "env": "lift_box", "n_rollouts": 3, "seed": 21, **body}).json()["id"], 120)  # fmt: skip
    board = api.get("/api/leaderboard", params={"task": "lift_box"}).json()
    ranked = [a for a in board["agents"] if a["bt"]]
    assert len(ranked) >= 2
    page = new_page()
    page.click("#leaderboard-button")
    page.locator("#leaderboard-plot svg .mark").nth(len(ranked) - 1).wait_for()
    assert page.input_value("#leaderboard-task") == "lift_box"
    options = page.eval_on_selector_all("#leaderboard-task option", "os => os.map(o => o.value)")
    assert options == board["tasks"]
    marks = page.eval_on_selector("#leaderboard-plot", MARKS)
    assert len(marks) == len(ranked)
    for mark, agent in zip(marks, ranked, strict=True):
        assert mark["name"].startswith(f"{agent['bt']['rank']}. ")
        assert mark["value"] == pytest.approx(agent["bt"]["score"])
        assert [mark["lo"], mark["hi"]] == pytest.approx(agent["bt"]["ci95"])
    # The scores have mean zero: the dashed line at 0 is the average agent.
    assert page.locator("#leaderboard-plot .ref").count() == 1
    rows = page.locator("#leaderboard-table tbody tr")
    assert rows.count() == len(board["agents"])
    top = board["agents"][0]
    assert rows.first.get_attribute("data-agent") == top["agent"]
    assert f"{top['best']['successes']}/{top['best']['n']}" in rows.first.text_content()
    assert _axis_labels(page, "#leaderboard-plot") == ["Bradley-Terry log-strength (95% interval)"]
    assert f"the {board['n_pairs']} pairs of episodes" in page.text_content("#leaderboard-note")
    assert _serious(page) == []
    screenshot(page, "leaderboard")
    phone = new_page(path="/?leaderboard=lift_box", **PHONE)
    phone.locator("#leaderboard-plot svg .mark").first.wait_for()
    phone.wait_for_timeout(300)
    assert phone.evaluate("document.documentElement.scrollWidth") <= 390
    phone.locator("#leaderboard-view").scroll_into_view_if_needed()
    screenshot(phone, "leaderboard_390")
