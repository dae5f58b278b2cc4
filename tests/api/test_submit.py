"""The server's submit plans a job from the agent's metadata: no torch in the HTTP process,
and the stored spec is the plan the workers run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from dexdash.api.limits import JobLimits
from dexdash.api.schemas import JobCreate
from dexdash.api.submit import prepare_job
from dexdash.rollout.plan import RunPlan

REPO = Path(__file__).resolve().parents[2]


def test_a_demo_job_is_planned_without_importing_torch():
    code = (
        "import json, sys; import dexdash.api.app; "
        "from dexdash.api.schemas import JobCreate; from dexdash.api.submit import prepare_job; "
        "from dexdash.api.limits import JobLimits; "
        "job = prepare_job(JobCreate(agent='demo', n_rollouts=3, seed=5, video=True, "
        "camera_height=64, camera_width=64), limits=JobLimits(max_episodes_per_job=10)); "
        "print(json.dumps({'torch': 'torch' in sys.modules, 'spec': job.spec, "
        "'seeds': list(job.seeds)}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO
    )
    result = json.loads(out.stdout)
    assert result["torch"] is False
    plan = RunPlan.from_json(result["spec"])
    assert plan.algo_name == "diffusion_policy" and plan.task == "lift_box"
    assert plan.seed == 5 and result["seeds"] == [plan.episode_seed(i) for i in range(3)]
    assert plan.video is not None and plan.video.height == 64


def test_the_stored_spec_is_the_request_beside_the_plan():
    job = prepare_job(JobCreate(agent="expert", env="pick_place", n_rollouts=2, priority=4),
                      limits=JobLimits(max_episodes_per_job=10))  # fmt: skip
    assert job.spec["priority"] == 4 and job.spec["env"] == "pick_place"
    assert RunPlan.from_json(job.spec) == job.plan
    assert job.plan.agent == "expert" and job.plan.env_args["env_name"] == "pick_place"
