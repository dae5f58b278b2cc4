"""`JobFiles`: the one writer of a job's episode files; the verdict attributes it writes
first and after a correction are the store's label history."""

from __future__ import annotations

import json

import h5py
import numpy as np

from dexdash.env import make_env
from dexdash.jobs.artifacts import JobFiles, episode_artifact_names, label_attrs
from dexdash.jobs.records import LabelChange, new_job
from dexdash.jobs.store import Store
from dexdash.policy import bind_policy
from dexdash.policy.agents.expert import ExpertAgent
from dexdash.rollout.plan import RunPlan
from dexdash.rollout.planned import run_plan
from tests.helpers.jobs import ENV_ARGS


def test_an_episode_file_carries_its_label_history_and_a_relabel_rewrites_it(tmp_path):
    store = Store(tmp_path / "store.sqlite")
    plan = RunPlan(agent="expert", algo_name="expert", env_args=ENV_ARGS, horizon=30, seed=2,
                   n_rollouts=1)  # fmt: skip
    job = store.create_job(new_job(plan.to_json(), n_episodes=1, seeds=[plan.episode_seed(0)]))
    env = make_env("lift_box")
    (outcome,) = run_plan([env], bind_policy(ExpertAgent(), env), plan, [0])
    files = JobFiles(tmp_path, job.id)
    first = LabelChange(label=bool(outcome.result.stats.success), source="auto", by="w0", at=1.5)
    artifacts = files.write_episode(outcome, env_args=env.serialize(), history=[first])
    assert artifacts == {"hdf5": episode_artifact_names(0)["hdf5"]}
    path = files.dir / artifacts["hdf5"]
    with h5py.File(path, "r") as f:
        attrs = dict(f["data/demo_0"].attrs)
        np.testing.assert_array_equal(
            f["data/demo_0/actions"][()], outcome.result.trajectory.actions
        )
    assert attrs["seed"] == plan.episode_seed(0) and attrs["labelled_by"] == "w0"
    # No tags, progress or note were given with this label: the entry says so.
    assert json.loads(attrs["label_history"]) == [{"label": first.label, "source": "auto",
                                                   "by": "w0", "at": 1.5, "tags": [],
                                                   "progress": None, "note": None}]  # fmt: skip

    store.claim_next_episode("w0")
    store.complete_episode(job.id, 0, worker="w0", stats={}, success=first.label,
                           label_source="auto", artifacts=artifacts, labelled_at=1.5)  # fmt: skip
    corrected = store.set_label(job.id, 0, not first.label, by="dana")
    assert corrected.label_history[0] == first  # the same entry in the store and the file
    assert files.relabel(corrected)
    with h5py.File(path, "r") as f:
        attrs = dict(f["data/demo_0"].attrs)
    assert attrs == {**attrs, **label_attrs(corrected.label_history)}
    assert bool(attrs["success"]) is (not first.label) and attrs["labelled_by"] == "dana"
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary file left
    env.close()
    store.close()
