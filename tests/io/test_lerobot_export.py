"""LeRobotDataset export: dexdash's export of a tiny collect held to the dataset committed in
`tests/fixtures/lerobot/` and to what the real LeRobot 0.4.4 read from it
(`lerobot_read.json`, made by `tools/lerobot_read_export.py`); refusals; the CLI; the route."""

from __future__ import annotations

import io
import json
import tarfile
from pathlib import Path

import h5py
import imageio
import numpy as np
import pyarrow.parquet as pq
import pytest

from dexdash.cli import main
from dexdash.cli.export_cmd import export_from_server
from dexdash.errors import DatasetError
from dexdash.io.hdf5 import DatasetReader, DatasetWriter, EpisodeData
from dexdash.io.lerobot_export import export_lerobot
from dexdash.io.lerobot_features import STATE_NAMES, FeatureMap, environment_keys
from dexdash.io.lerobot_stats import image_histogram, image_stats, vector_stats
from tests.helpers.server import TOKEN, finished_expert_job, wait_for_job

FIXTURES = Path(__file__).parents[1] / "fixtures" / "lerobot"
SOURCE = FIXTURES / "source.hdf5"
READ = json.loads((FIXTURES / "lerobot_read.json").read_text())


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "dataset"
    export_lerobot([SOURCE], out)
    return out


def _decode(path: Path) -> np.ndarray:
    with imageio.get_reader(path, format="FFMPEG") as reader:
        return np.stack([np.asarray(frame) for frame in reader])


def test_the_export_is_the_committed_dataset(exported):
    committed = FIXTURES / "dataset"
    files = sorted(p.relative_to(committed) for p in committed.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(exported) for p in exported.rglob("*") if p.is_file())
    for name in files:
        ours, theirs = exported / name, committed / name
        if name.suffix == ".json":
            assert json.loads(ours.read_text()) == json.loads(theirs.read_text()), name
        elif name.suffix == ".parquet":
            assert pq.read_table(ours).equals(pq.read_table(theirs)), name
        else:  # the videos: the same frames (an ffmpeg of another build may differ by a bit)
            np.testing.assert_allclose(_decode(ours), _decode(theirs), atol=2)


def test_lerobot_read_the_features_frames_and_labels_of_the_source(exported):
    info = json.loads((exported / "meta" / "info.json").read_text())
    assert (
        READ["lerobot"] == "0.4.4"
        and READ["codebase_version"] == "v3.0" == info["codebase_version"]
    )
    assert {k: (f["dtype"], f["shape"], f["names"]) for k, f in info["features"].items()} == {
        k: (f["dtype"], f["shape"], f["names"]) for k, f in READ["features"].items()
    }
    assert READ["features"]["observation.state"]["names"] == list(STATE_NAMES)
    assert READ["features"]["observation.environment_state"]["names"][0] == "object_pos_0"
    assert READ["fps"] == 20 and READ["num_frames"] == info["total_frames"] == 24

    with DatasetReader(SOURCE) as reader:
        episodes = [reader.episode(d) for d in reader.demo_names]
    assert [e["length"] for e in READ["episodes"]] == [len(e) for e in episodes]
    assert [e["success"] for e in READ["episodes"]] == [False, True]
    assert READ["episodes"][1]["labelled_by"] == "operator:alice"
    # The operator's tags, progress and note of a labelled failure; none given: [], None.
    assert [(e["failure_tags"], e["progress"], e["label_note"]) for e in READ["episodes"]] == [
        (["missed grasp"], 30, "closed too early"),
        ([], None, None),
    ]
    assert READ["tasks"] == ["Both palms squeeze a wide box and lift it 10 cm together."]

    feature_map = FeatureMap.of_observations(episodes[0].obs)
    for frame in READ["frames"]:
        episode = episodes[frame["episode_index"]]
        t = frame["frame_index"]
        features = feature_map.to_features({k: v[t] for k, v in episode.obs.items()})
        np.testing.assert_array_equal(frame["action"], episode.actions[t].astype(np.float32))
        for key in ("observation.state", "observation.environment_state"):
            np.testing.assert_array_equal(frame[key], features[key].astype(np.float32))
        last = t == len(episode) - 1
        assert frame["next.done"] == last
        assert frame["next.success"] == (last and bool(episode.attrs["success"]))
        image = episode.obs["agentview_image"][t] / 255.0
        read = frame["images"]["agentview"]
        assert read["shape"] == [3, 32, 32]
        np.testing.assert_allclose(read["channel_mean"], image.mean(axis=(0, 1)), atol=0.03)
    assert READ["chunk"]["action_is_pad"] == [False, True, True]  # delta_timestamps work


def test_feature_names_round_trip_to_observation_keys():
    with DatasetReader(SOURCE) as reader:
        obs = reader.episode(0).obs
    feature_map = FeatureMap.of_observations(obs)
    back = feature_map.from_features(feature_map.to_features(obs))
    assert set(back) == set(obs)
    for key, value in obs.items():
        np.testing.assert_array_equal(back[key], value)
    keys = ["robot0_eef_pos", "wipe_coverage", "object_quat", "sponge_pos", "object_pos"]
    assert environment_keys(keys) == ("object_pos", "object_quat", "sponge_pos", "wipe_coverage")


def test_image_statistics_from_histograms_equal_numpy():
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(5, 4, 6, 3), dtype=np.uint8)
    stats = image_stats(image_histogram(frames), len(frames))
    pixels = frames.reshape(-1, 3) / 255.0
    direct = vector_stats(pixels)
    for name in ("min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99"):
        np.testing.assert_allclose(stats[name].reshape(3), direct[name], atol=1e-12, err_msg=name)
    assert stats["count"].tolist() == [5]


def _episode(n: int = 4, *, cameras: tuple[str, ...] = (), actions: int = 46) -> EpisodeData:
    obs = {
        "robot0_eef_pos": np.zeros((n, 6)),
        "robot0_eef_quat": np.zeros((n, 8)),
        "robot0_eef_hand": np.zeros((n, 32)),
        "object_pos": np.zeros((n, 3)),
        "object_quat": np.zeros((n, 4)),
    }
    obs.update({f"{c}_image": np.zeros((n, 8, 8, 3), np.uint8) for c in cameras})
    return EpisodeData(
        actions=np.zeros((n, actions)), states=np.zeros((n, 1)), rewards=np.zeros(n),
        dones=np.zeros(n), obs=obs, attrs={"success": True},
    )  # fmt: skip


def _file(path: Path, *episodes: EpisodeData) -> Path:
    with DatasetWriter(path, env_args={"env_name": "lift_box", "type": 10, "env_kwargs": {}}) as w:
        for i, episode in enumerate(episodes):
            w.write_episode(i, episode)
    return path


def test_bad_sources_are_refused_with_the_reason_and_nothing_is_written(tmp_path):
    out = tmp_path / "out"
    plain, with_camera = _file(tmp_path / "a.hdf5", _episode()), _episode(cameras=("top",))
    cases = {
        "mixed": (
            [plain, _file(tmp_path / "b.hdf5", with_camera)],
            "object_quat (4); top_image (8, 8, 3), but a.hdf5 demo_0 has",
        ),
        "actions": ([_file(tmp_path / "c.hdf5", _episode(actions=14))], "actions of shape (4, 14)"),
        "steps": ([_file(tmp_path / "d.hdf5", _episode(n=0))], "has no steps"),
        "empty": ([_file(tmp_path / "e.hdf5")], "no demos to export"),
    }  # fmt: skip
    no_actions = _file(tmp_path / "f.hdf5", _episode())
    with h5py.File(no_actions, "r+") as f:
        del f["data/demo_0/actions"]
    cases["no actions"] = ([no_actions], "no 'actions' dataset")
    no_obs = tmp_path / "g.hdf5"
    with DatasetWriter(no_obs, env_args={"env_name": "lift_box"}) as w:
        w.write_episode(
            0, EpisodeData(np.zeros((2, 46)), np.zeros((2, 1)), np.zeros(2), np.zeros(2))
        )
    cases["no obs"] = ([no_obs], "has no observations")
    for name, (sources, reason) in cases.items():
        with pytest.raises(DatasetError) as info:
            export_lerobot(sources, out)
        assert reason in str(info.value), (name, str(info.value))
        assert list(tmp_path.glob("*out*")) == [], name

    export_lerobot([tmp_path / "a.hdf5"], out)
    with pytest.raises(DatasetError, match="already exists"):
        export_lerobot([tmp_path / "a.hdf5"], out)
    export_lerobot([tmp_path / "a.hdf5", tmp_path / "a.hdf5"], out, overwrite=True, task="lift")
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 2 and "observation.images.top" not in info["features"]
    assert pq.read_table(out / "meta" / "tasks.parquet").column(
        "__index_level_0__"
    ).to_pylist() == ["lift"]


def test_the_cli_exports_files(tmp_path, capsys):
    out = tmp_path / "ds"
    assert main(["export", "--format", "lerobot", "--out", str(out), str(SOURCE)]) == 0
    assert "2 episodes, 24 frames" in capsys.readouterr().out
    assert main(["export", "--format", "lerobot", "--out", str(out), str(SOURCE)]) == 2
    assert "already exists" in capsys.readouterr().err


def test_a_job_exports_as_a_tar_and_the_cli_unpacks_it(server, client, tmp_path, monkeypatch):
    body = {"agent": "expert", "env": "lift_box", "n_rollouts": 2, "horizon": 5, "seed": 3,
            "dataset_obs": True}  # fmt: skip
    job_id = client.post("/api/jobs", json=body).json()["id"]
    assert wait_for_job(client, job_id, timeout_s=120)["status"] == "completed"

    reply = client.get(f"/api/jobs/{job_id}/export", params={"format": "lerobot"})
    assert reply.status_code == 200, reply.text
    assert reply.headers["content-type"] == "application/x-tar"
    with tarfile.open(fileobj=io.BytesIO(reply.content)) as tar:
        info = json.load(tar.extractfile(f"{job_id}-lerobot/meta/info.json"))
    assert info["total_episodes"] == 2 and info["total_frames"] == 10
    assert info["features"]["observation.state"]["shape"] == [46]

    monkeypatch.setenv("DEXDASH_TOKEN", TOKEN)
    out = export_from_server(server.url, job_id, tmp_path / "job", task="lift it")
    episodes = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    assert episodes.column("tasks").to_pylist() == [["lift it"], ["lift it"]]
    assert episodes.column("seed").to_pylist() == [e["seed"] for e in client.get(
        f"/api/jobs/{job_id}/episodes").json()["data"]]  # fmt: skip

    no_obs = finished_expert_job(server)
    refused = client.get(f"/api/jobs/{no_obs}/export")
    assert refused.status_code == 422 and "has no observations" in refused.json()["detail"]
    assert client.get("/api/jobs/nosuchjob/export").status_code == 404
    assert client.get(f"/api/jobs/{job_id}/export", params={"format": "zarr"}).status_code == 422
