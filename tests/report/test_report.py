"""`dexdash report` and the report / CSV routes: one self-contained page, opened in
Chromium with every request blocked and counted (none is made), screenshotted; the CSV
tables parsed."""

from __future__ import annotations

import csv
import io
import json
import re

import pytest

from dexdash.cli import main
from dexdash.report.svg import bins
from tests.helpers.server import TOKEN, wait_for_group, wait_for_job
from tests.helpers.web import screenshot
from tests.trackers.conftest import small_eval


def _open_offline(browser, html: str, name: str) -> list[str]:
    """Show `html` with every request refused; the URLs it tried, and a screenshot."""
    page = browser.new_page(viewport={"width": 1100, "height": 900})
    tried: list[str] = []

    def refuse(route):
        tried.append(route.request.url)
        route.abort()

    page.route("**/*", refuse)
    page.on("request", lambda request: tried.append(request.url))
    page.set_content(html, wait_until="load")
    page.wait_for_timeout(300)
    screenshot(page, name)
    assert page.locator("svg[role=img]").count() >= 3  # the rate and the histograms
    page.close()
    return [url for url in tried if not url.startswith("data:")]


def test_bins_are_round_as_the_dashboards():
    found = bins([12, 14, 15, 19, 30], integer=True)  # web/plot.js bins them so too
    assert [(b.lo, b.hi, b.count) for b in found] == [
        (10, 15, 2),
        (15, 20, 2),
        (20, 25, 0),
        (25, 30, 0),
        (30, 35, 1),
    ]
    assert bins([]) == []


def test_a_stats_json_becomes_a_page_that_makes_no_request(tmp_path, browser, capsys):
    small_eval(tmp_path, json_path=tmp_path / "stats.json")
    out = tmp_path / "report.html"
    argv = ["report", str(tmp_path / "stats.json"), "--videos", str(tmp_path / "videos")]
    assert main([*argv, "--out", str(out)]) == 0
    html = out.read_text()
    assert "wrote" in capsys.readouterr().err
    assert html.count('src="data:image/jpeg;base64,') == 3  # a poster per episode
    assert html.count(f'href="{tmp_path / "videos"}/episode_') == 3
    assert "Wilson 95% interval" in html and "<script" not in html
    assert re.search(r"<td class='num'>0</td><td class='num'>\d+</td>", html)  # episode 0's row
    assert _open_offline(browser, html, "report-eval") == []


def test_a_report_needs_its_source(tmp_path):
    with pytest.raises(SystemExit):
        main(["report", "--out", str(tmp_path / "r.html")])
    (tmp_path / "sweep.json").write_text('{"agents": []}')
    from dexdash.errors import DexdashError
    from dexdash.report.sources import record_of_stats_json

    with pytest.raises(DexdashError, match=r"no per-episode table.*--server URL --job ID"):
        record_of_stats_json(tmp_path / "sweep.json")


def test_a_jobs_report_and_table_come_from_the_server(client, server, browser, tmp_path):
    body = {
        "agent": "expert",
        "env": "lift_box",
        "n_rollouts": 3,
        "horizon": 10,
        "seed": 4,
        "video": True,
        "camera_height": 64,
        "camera_width": 64,
    }
    job_id = client.post("/api/jobs", json=body).json()["id"]
    assert wait_for_job(client, job_id, timeout_s=180)["status"] == "completed"

    reply = client.get(f"/api/jobs/{job_id}/episodes.csv")
    assert reply.status_code == 200 and reply.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(reply.text)))
    assert [int(r["index"]) for r in rows] == [0, 1, 2]
    assert {r["success"] for r in rows} <= {"True", "False"}
    assert all(int(r["steps"]) == 10 and float(r["latency_ms"]) >= 0 for r in rows)
    assert rows[0]["video"] == "videos/episode_0000.mp4"

    page = client.get(f"/api/jobs/{job_id}/report")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    html = page.text
    assert f"{server.url}/api/jobs/{job_id}/artifacts/videos/episode_0000.mp4" in html
    assert html.count('src="data:image/jpeg;base64,') == 3
    assert _open_offline(browser, html, "report-job") == []

    out = tmp_path / "job.html"  # dexdash report writes the server's page
    assert main(["report", "--server", server.url, "--job", job_id, "--out", str(out)]) == 0
    assert out.read_text() == client.get(f"/api/jobs/{job_id}/report").text
    assert client.get("/api/jobs/nope/report").status_code == 404


def test_a_sweeps_report_and_table(client, server, browser, tmp_path):
    body = {"agents": ["expert", "expert"], "env": "lift_box", "n_rollouts": 2, "horizon": 5}
    reply = client.post("/api/sweeps", json=body)
    if reply.status_code == 422:  # the same agent twice: give it as two spellings
        body["agents"] = ["expert", "demo"]
        reply = client.post("/api/sweeps", json=body)
    assert reply.status_code == 201, reply.text
    sweep = reply.json()
    for job_id in sweep["job_ids"]:
        wait_for_job(client, job_id, timeout_s=240)
    rows = list(
        csv.DictReader(io.StringIO(client.get(f"/api/sweeps/{sweep['id']}/episodes.csv").text))
    )
    assert len(rows) == 4 and list(rows[0])[:3] == ["agent", "epoch", "index"]
    html = client.get(f"/api/sweeps/{sweep['id']}/report").text
    assert "Success rate by checkpoint" in html and "Best:" in html
    page = browser.new_page()
    page.set_content(html)
    screenshot(page, "report-sweep")
    page.close()


def test_a_robustness_runs_json_becomes_a_page_with_its_levels(tmp_path, browser):
    out_json, out = tmp_path / "robustness.json", tmp_path / "robustness.html"
    argv = ["eval", "--agent", "demo", "--n_rollouts", "2", "--horizon", "15", "--seed", "3",
            "--robustness", "obs_noise_std=0.01,0.05", "--json_path", str(out_json),
            "--no_progress"]  # fmt: skip
    assert main(argv) == 0
    data = json.loads(out_json.read_text())
    assert [(e["factor"], e["level"], e["index"]) for e in data["episodes"]] == [
        (None, None, 0), (None, None, 1), ("obs_noise_std", 0.01, 0), ("obs_noise_std", 0.01, 1),
        ("obs_noise_std", 0.05, 0), ("obs_noise_std", 0.05, 1),
    ]  # fmt: skip
    assert main(["report", str(out_json), "--out", str(out)]) == 0
    html = out.read_text()
    assert "<h2>Robustness</h2>" in html and "p (Holm)" in html
    assert 'aria-label="success rate of the control and each level"' in html
    assert "obs_noise_std=0.05" in html  # a row of the plot
    control, levels = html.split("<h2>Episodes</h2>")[1].split("<h3>Each level</h3>")
    assert control.count("<td class='num'>") == 2 * 5  # the control's two episodes
    assert levels.count("<tbody>") == 2 and levels.count("<tr>") == 1 + 4  # two per level
    rows = re.findall(r"<tr><td>(\w+)</td><td>([\d.]+)</td><td>(\d+)</td>", levels)
    assert rows == [("obs_noise_std", "0.01", "0"), ("obs_noise_std", "0.01", "1"),
                    ("obs_noise_std", "0.05", "0"), ("obs_noise_std", "0.05", "1")]  # fmt: skip
    assert _open_offline(browser, html, "report-robustness") == []


def test_a_sweeps_json_becomes_a_page_with_a_row_per_episode(tmp_path, browser):
    out_json, out = tmp_path / "sweep.json", tmp_path / "sweep.html"
    argv = ["eval", "--agent", "demo", "expert", "--env", "lift_box", "--n_rollouts", "2",
            "--horizon", "5", "--seed", "2", "--json_path", str(out_json),
            "--no_progress"]  # fmt: skip
    assert main(argv) == 0
    data = json.loads(out_json.read_text())
    assert [len(a["episodes"]) for a in data["agents"]] == [2, 2]
    assert main(["report", str(out_json), "--out", str(out)]) == 0
    html = out.read_text()
    assert "Success rate by checkpoint" in html and "<h2>Episodes</h2>" in html
    episodes = html.split("<h2>Episodes</h2>")[1]
    assert episodes.count("<tr>") == 1 + 4  # the header, and a row per episode
    page = browser.new_page()
    page.set_content(html)
    screenshot(page, "report-sweep-json")
    page.close()


def test_a_servers_sweep_json_becomes_a_page_with_a_row_per_episode(server, tmp_path, monkeypatch):
    monkeypatch.setenv("DEXDASH_TOKEN", TOKEN)
    out_json, out = tmp_path / "sweep.json", tmp_path / "sweep.html"
    argv = ["eval", "--server", server.url, "--agent", "demo", "expert", "--env", "lift_box",
            "--n_rollouts", "2", "--horizon", "5", "--seed", "2", "--json_path",
            str(out_json)]  # fmt: skip
    assert main(argv) == 0
    data = json.loads(out_json.read_text())
    assert data["status"] == "completed" and len(data["points"]) == 2  # the server's sweep
    assert [a["job_id"] for a in data["agents"]] == [p["job_id"] for p in data["points"]]
    assert [[e["index"] for e in a["episodes"]] for a in data["agents"]] == [[0, 1], [0, 1]]
    assert main(["report", str(out_json), "--out", str(out)]) == 0
    html = out.read_text()
    assert "Success rate by checkpoint" in html and "McNemar" in html
    episodes = html.split("<h2>Episodes</h2>")[1]
    assert episodes.count("<tr>") == 1 + 4  # the header, and a row per episode


def test_a_robustness_runs_report_and_table_come_from_the_server(client, server, tmp_path):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 2, "horizon": 5, "seed": 6,
            "factors": {"friction_scale": [0.5], "distractors": [1]}}  # fmt: skip
    run = client.post("/api/robustness", json=body).json()
    done = wait_for_group(client, f"/api/robustness/{run['id']}")
    reply = client.get(f"/api/robustness/{run['id']}/episodes.csv")
    assert reply.status_code == 200 and reply.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(reply.text)))
    assert list(rows[0])[:3] == ["factor", "level", "index"]
    assert [(r["factor"], r["level"], r["index"]) for r in rows] == [
        ("", "", "0"), ("", "", "1"), ("friction_scale", "0.5", "0"),
        ("friction_scale", "0.5", "1"), ("distractors", "1", "0"), ("distractors", "1", "1"),
    ]  # fmt: skip
    html = client.get(f"/api/robustness/{run['id']}/report").text
    assert "<h2>Robustness</h2>" in html and "friction_scale=0.5" in html
    assert done["rows"][0]["job_id"] in html  # each level's job, in its row
    out = tmp_path / "robustness.html"
    argv = ["report", "--server", server.url, "--robustness", run["id"], "--out", str(out)]
    assert main(argv) == 0 and out.read_text() == html
    assert client.get("/api/robustness/nope/report").status_code == 404
    assert client.get("/api/robustness/nope/episodes.csv").status_code == 404
