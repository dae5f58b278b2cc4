"""Seeded episodes through every executor, recorded once and compared ever after.

`record_cases(tmp)` runs the same small, seeded evaluations through each path that steps an
env for an episode (`dexdash.evaluate` with one row and with a batch of 16, `dexdash
collect`, the server's local pool and its Ray pool) and returns, per episode, its outcome
and the actions and states it recorded. `tests/fixtures/golden/make_golden.py` saved them
(`episodes.npz`); `tests/rollout/test_golden.py` runs them again and compares: a change to
how episodes are run must not change what they do.
"""

from __future__ import annotations

import hashlib
import json
import platform
from pathlib import Path
from typing import Any

import h5py
import numpy as np

# Small on purpose: every case runs in a few seconds on two cores.
DEMO_HORIZON = 30
EXPERT_HORIZON = 60
BATCH_HORIZON = 20
COLLECT_HORIZON = 60
JOB_HORIZON = 30


def fingerprint() -> dict[str, str]:
    """What decides float results bit for bit: the CPU and the numerical libraries."""
    import mujoco
    import torch

    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "machine": platform.machine(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "mujoco": mujoco.__version__,
    }


def _episodes_of_file(path: Path) -> list[dict[str, Any]]:
    """Each demo of a robomimic HDF5 file, in demo order: seed, success, actions, states."""
    out = []
    with h5py.File(path, "r") as f:
        names = sorted(f["data"], key=lambda n: int(n.split("_")[1]))
        for name in names:
            demo = f["data"][name]
            out.append(
                {
                    "demo": name,
                    "seed": int(demo.attrs["seed"]),
                    "success": bool(demo.attrs["success"]),
                    "actions": np.asarray(demo["actions"], dtype=np.float64),
                    "states": np.asarray(demo["states"], dtype=np.float64),
                }
            )
    return out


def _evaluate(tmp: Path, name: str, **kwargs: Any) -> list[dict[str, Any]]:
    import dexdash

    path = tmp / f"{name}.hdf5"
    dexdash.evaluate(dataset_path=path, progress=False, seed=0, **kwargs)
    return _episodes_of_file(path)


def _collect(tmp: Path) -> list[dict[str, Any]]:
    from dexdash.sim.collect import collect_demos

    path = tmp / "collect.hdf5"
    collect_demos(
        task="lift_box", n=2, seed=0, out=path, record_obs=False, horizon=COLLECT_HORIZON,
        keep_failed=True, progress=False,
    )  # fmt: skip
    return _episodes_of_file(path)


def _job(tmp: Path, backend: str) -> list[dict[str, Any]]:
    """A 2-episode expert job run by the server's pool of `backend`; its episodes' files."""
    from dexdash.jobs.store import Store
    from tests.helpers.jobs import add_job
    from tests.helpers.waiting import wait_for

    runs = tmp / f"runs_{backend}"
    runs.mkdir()
    store = Store(runs / "store.sqlite")
    job_id = add_job(store, "expert", 2, horizon=JOB_HORIZON, seed=3)
    if backend == "local":
        from dexdash.jobs.local_pool import LocalPool

        pool: Any = LocalPool(store.path, runs, 1)
    else:
        from dexdash.jobs.ray_pool import RayPool

        pool = RayPool(store.path, runs, 1)
    with pool:
        wait_for(lambda: store.get_job(job_id).finished, 240.0, f"the {backend} job to finish")
    job = store.get_job(job_id)
    assert job.status == "completed", job.error
    episodes = []
    for row in store.episodes(job_id):
        (episode,) = _episodes_of_file(runs / job_id / row.artifacts["hdf5"])
        episodes.append(episode)
    store.close()
    return episodes


CASES = ("demo", "expert", "demo_batch16", "collect", "job_local", "job_ray")


def record_case(name: str, tmp: Path) -> list[dict[str, Any]]:
    """The episodes of case `name` (one of `CASES`), run now under `tmp`."""
    if name == "demo":
        return _evaluate(tmp, name, agent="demo", n_rollouts=2, horizon=DEMO_HORIZON,
                         batch_size=1, device="cpu")  # fmt: skip
    if name == "expert":
        return _evaluate(tmp, name, agent="expert", env="lift_box", n_rollouts=2,
                         horizon=EXPERT_HORIZON)  # fmt: skip
    if name == "demo_batch16":
        return _evaluate(tmp, name, agent="demo", n_rollouts=16, horizon=BATCH_HORIZON,
                         batch_size=16, device="cpu")  # fmt: skip
    if name == "collect":
        return _collect(tmp)
    if name == "job_local":
        return _job(tmp, "local")
    if name == "job_ray":
        return _job(tmp, "ray")
    raise ValueError(f"unknown case {name!r}; known: {', '.join(CASES)}")


def digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array, dtype=np.float64).tobytes()).hexdigest()


def to_npz(cases: dict[str, list[dict[str, Any]]]) -> dict[str, np.ndarray]:
    """The cases as flat arrays (`<case>/<i>/actions`) and `meta`: each episode's outcome
    and the digests of its actions and states (the states themselves are not kept: the
    actions they follow from are)."""
    flat: dict[str, np.ndarray] = {}
    meta: dict[str, Any] = {"fingerprint": fingerprint(), "cases": {}}
    for case, episodes in cases.items():
        meta["cases"][case] = [
            {"demo": e["demo"], "seed": e["seed"], "success": e["success"],
             "steps": len(e["actions"]), "states_digest": digest(e["states"]),
             "actions_digest": digest(e["actions"])}
            for e in episodes
        ]  # fmt: skip
        for i, e in enumerate(episodes):
            flat[f"{case}/{i}/actions"] = e["actions"]
    flat["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    return flat


def read_npz(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files if k != "meta"}
        meta = json.loads(bytes(data["meta"]).decode())
    return meta, arrays
