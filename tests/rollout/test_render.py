"""`dexdash eval --render` as a real process: it prints the viewer's URL, and a real viser
client receives the poses of the episodes as they run, in this process and a worker."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading

from tests.helpers.replay import write_replay
from tests.helpers.viser_client import ViserTestClient

URL_RE = re.compile(r"dexdash: live viewer at http://127\.0\.0\.1:(\d+)")


def test_render_streams_every_running_episode_to_the_viewer(tmp_path):
    dataset = write_replay(tmp_path / "hold.hdf5", expert_first=False)
    stats = tmp_path / "stats.json"
    process = subprocess.Popen(
        [sys.executable, "-m", "dexdash", "eval", "--agent", f"replay:{dataset}",
         "--n_rollouts", "2", "--horizon", "2500", "--workers", "2", "--render",
         "--viser_port", "0", "--json_path", str(stats), "--no_progress"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )  # fmt: skip
    log: list[str] = []
    port: list[int] = []
    found = threading.Event()

    def read() -> None:
        for line in process.stderr:
            log.append(line)
            match = URL_RE.search(line)
            if match and not port:
                port.append(int(match.group(1)))
                found.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert found.wait(120), f"no viewer URL printed: {''.join(log)}"
        client = ViserTestClient(port[0])
        try:
            # Both episodes run at once (this process and the worker): both are offered.
            options = client.wait_for(
                lambda c: (
                    [o for o in c.options("Episode") if "eval" in o and "live" in o]
                    if len([o for o in c.options("Episode") if "live" in o and "eval" in o]) >= 2
                    else None
                ),
                timeout_s=120,
            )
            assert any("episode 0" in o for o in options)
            assert any("episode 1" in o for o in options)
            client.wait_for(lambda c: len(c.pose_updates) > 10, timeout_s=60)
            assert "eval" in client.overlay()
        finally:
            client.close()
        stdout, _ = process.communicate(timeout=180)
    finally:
        if process.poll() is None:
            process.kill()
    reader.join(timeout=10)
    assert process.returncode == 0, "".join(log)
    assert json.loads(stdout)["Num_Episode"] == 2
    assert json.loads(stats.read_text())["Num_Episode"] == 2
