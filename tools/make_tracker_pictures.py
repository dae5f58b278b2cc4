"""Screenshot what a `dexdash eval --log_to` run puts in each tracker, for the docs:
`docs/images/trackers/{tensorboard,mlflow,report}.png`, and print the files of the W&B
offline run. Both UIs render in the browser: give them a machine that is not busy (they take
minutes to draw on a loaded one).

One run of the scripted expert on lift_box (8 episodes, seed 0, a video each) is logged to
TensorBoard, MLflow (a sqlite store) and W&B (offline); `tensorboard --logdir` and `mlflow
ui` then serve them on loopback ports and headless Chromium takes the pictures; the run's
`dexdash report` page is taken too.

Run from the repository root (needs Chromium at /usr/bin/chromium, Playwright and the
trackers extra): `MUJOCO_GL=egl python tools/make_tracker_pictures.py`. With `robustness`
(`... make_tracker_pictures.py robustness`) it takes only the report of a robustness run of
the expert (`docs/images/trackers/report-robustness.png`, its robustness section).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
from playwright.sync_api import sync_playwright

OUT = Path("docs/images/trackers").resolve()
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@contextmanager
def _serving(argv: list[str], url: str, *, cwd: Path) -> Iterator[str]:
    """`argv` run until `url` answers, then stopped."""
    # A session of its own: `mlflow ui` runs a server and job runners, all stopped together.
    process = subprocess.Popen(
        argv,
        cwd=cwd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                if httpx.get(url, timeout=2).status_code < 500:
                    break
            except httpx.HTTPError:
                pass
            if process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"{argv[0]} did not start")
            time.sleep(0.5)
        yield url
    finally:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(30)


def main() -> int:
    tmp = Path(tempfile.mkdtemp(prefix="dexdash-trackers-"))
    os.environ.update(WANDB_MODE="offline", WANDB_DIR=str(tmp), WANDB_SILENT="true")
    os.chdir(tmp)  # MLflow's artifacts of a sqlite store go under the working directory
    from mlflow.tracking import MlflowClient

    from dexdash import evaluate
    from dexdash.report.page import report_page
    from dexdash.report.sources import record_of_stats_json

    uri = f"sqlite:///{tmp / 'mlflow.db'}"
    evaluate(
        "expert",
        env="lift_box",
        n_rollouts=8,
        seed=0,
        per_episode_video=tmp / "videos",
        json_path=tmp / "stats.json",
        camera_height=128,
        camera_width=128,
        log_to=[f"tensorboard:{tmp / 'tb'}", f"mlflow:{uri}", "wandb:dexdash-docs"],
        mlflow_experiment="dexdash-docs",
        progress=False,
    )
    OUT.mkdir(parents=True, exist_ok=True)
    client = MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name("dexdash-docs")
    (run,) = client.search_runs([experiment.experiment_id])
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        # The UIs ask for web fonts and the like elsewhere; nothing here reaches out.
        page.route(
            "**/*",
            lambda route: (
                route.continue_()
                if route.request.url.startswith(("http://127.0.0.1", "data:"))
                else route.abort()
            ),
        )
        tb_port = _free_port()
        argv = ["tensorboard", "--logdir", str(tmp / "tb"), "--host", "127.0.0.1"]
        with _serving([*argv, "--port", str(tb_port)], f"http://127.0.0.1:{tb_port}/", cwd=tmp):
            page.goto(
                f"http://127.0.0.1:{tb_port}/#timeseries", wait_until="commit", timeout=120_000
            )
            page.wait_for_timeout(20_000)
            page.screenshot(path=str(OUT / "tensorboard.png"), timeout=240_000)
        ml_port = _free_port()
        argv = ["mlflow", "ui", "--backend-store-uri", uri, "--host", "127.0.0.1"]
        with _serving([*argv, "--port", str(ml_port)], f"http://127.0.0.1:{ml_port}/", cwd=tmp):
            run_url = (
                f"http://127.0.0.1:{ml_port}/#/experiments/{experiment.experiment_id}/runs/"
                f"{run.info.run_id}/model-metrics"
            )
            page.goto(run_url, wait_until="commit", timeout=120_000)
            page.wait_for_timeout(20_000)
            page.screenshot(path=str(OUT / "mlflow.png"), timeout=240_000)
        html = report_page(
            record_of_stats_json(tmp / "stats.json", videos=tmp / "videos"),
            title="dexdash stats",
        )
        page.set_content(html)
        page.wait_for_timeout(500)
        page.screenshot(path=str(OUT / "report.png"), full_page=True)
        browser.close()
    (run_dir,) = (tmp / "wandb").glob("offline-run-*")
    for path in sorted(run_dir.rglob("*")):
        if path.is_file():
            print(path.relative_to(tmp), path.stat().st_size)
    print(f"wrote {OUT}/*.png; the runs are in {tmp}", file=sys.stderr)
    return 0


def robustness() -> int:
    """The robustness section of a robustness run's report (the expert on lift_box, 8
    episodes, seed 0, four factors)."""
    from dexdash.report.page import report_page
    from dexdash.rollout.robustness import run_robustness
    from dexdash.spec import EvalSpec
    from dexdash.trackers.robustness import record_of_robustness

    spec = EvalSpec(agent="expert", env="lift_box", n_rollouts=8, seed=0)
    grid = {
        "friction_scale": (0.3,),
        "object_mass_scale": (3.0,),
        "distractors": (3,),
        "action_delay_steps": (2, 6),
    }
    result = run_robustness(spec, grid, progress=False)
    html = report_page(record_of_robustness(result), title="dexdash expert-seed0-robustness")
    OUT.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1100, "height": 900})
        page.route("**/*", lambda route: route.abort())  # the page asks for nothing
        page.set_content(html)
        page.wait_for_timeout(500)
        section = page.locator("h2:text('Robustness') + figure").locator("..")
        heading = page.locator("h2:text('Robustness')").bounding_box()
        table = page.locator("h2:text('Robustness') ~ table").first.bounding_box()
        assert heading is not None and table is not None and section.count()
        top, bottom = heading["y"] - 8, table["y"] + table["height"] + 8
        page.screenshot(
            path=str(OUT / "report-robustness.png"),
            full_page=True,
            clip={"x": 0, "y": top, "width": 1100, "height": bottom - top},
        )
        browser.close()
    print(result.table.text())
    print(f"wrote {OUT}/report-robustness.png", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(robustness() if sys.argv[1:] == ["robustness"] else main())
