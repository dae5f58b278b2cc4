"""Read a dexdash LeRobot export with the real LeRobot, check it against its source HDF5
file, and write what LeRobot read as JSON (`tests/fixtures/lerobot/lerobot_read.json`, which
`tests/io/test_lerobot_export.py` holds dexdash's export to in CI).

LeRobot is not a dependency of dexdash (lerobot 0.4.4, the last release for Python 3.11,
pins torch < 2.11): run this in a virtual environment of its own,

    python -m venv /work/scratch/lerobot-venv && V=/work/scratch/lerobot-venv/bin
    $V/pip install torch==2.14.1 torchvision==0.29.1 && $V/pip install --no-deps lerobot==0.4.4
    $V/pip install "datasets>=4,<5" draccus==0.10.0 "av>=15,<16" pyarrow pandas h5py \
        "huggingface_hub>=0.34.2,<0.36" safetensors "einops>=0.8,<0.9" termcolor deepdiff \
        jsonlines "gymnasium>=1.1.1,<2" "imageio[ffmpeg]" psutil pyyaml
    $V/pip install --no-deps "accelerate>=1.10,<2" "diffusers>=0.27.2,<0.36" torchcodec==0.17.0
    HF_HUB_OFFLINE=1 $V/python tools/lerobot_read_export.py tests/fixtures/lerobot/dataset \
        --source tests/fixtures/lerobot/source.hdf5 --json tests/fixtures/lerobot/lerobot_read.json

The source, `tests/fixtures/lerobot/source.hdf5`, is a tiny collect whose second episode an
operator relabelled a success and whose first an operator labelled a failure with a tag, a
progress score and a note:

    dexdash collect --task lift_box --n 2 --seed 0 --horizon 12 --keep_failed \
        --camera_names agentview --camera_height 32 --camera_width 32 --out source.hdf5
    python -c "import h5py; a = h5py.File('source.hdf5', 'r+')['data/demo_1'].attrs; \
        a['success'] = True; a['label_source'] = 'operator'; a['labelled_by'] = 'operator:alice'"
    python -c "import h5py; a = h5py.File('source.hdf5', 'r+')['data/demo_0'].attrs; \
        a['label_source'] = 'operator'; a['labelled_by'] = 'operator:alice'; \
        a['failure_tags'] = '[\"missed grasp\"]'; a['progress'] = 30; \
        a['label_note'] = 'closed too early'"

(torchvision 0.29 has no `VideoReader`, so LeRobot's default decoder, torchcodec, reads
the videos.) It exits non-zero, naming the difference, when LeRobot reads anything other
than the source holds: the features and their shapes, the number of episodes and frames,
every frame's action, state and environment state (exactly, as float32), the per-frame
done / success flags, the task strings, the episodes' labels, and each camera's frames
(decoded H.264: within `MAX_PIXEL_ERROR` of the recorded images on average). It also loads
frames with `delta_timestamps`, as LeRobot's training does for action chunks.
"""

from __future__ import annotations

import argparse
import json
import sys
from importlib.metadata import version
from pathlib import Path

import h5py
import numpy as np

MAX_PIXEL_ERROR = 8.0  # mean absolute difference in 0..255 of a decoded frame
STATE_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_eef_hand")
ENV_KEYS = ("object_pos", "object_quat")


def _check(condition: bool, message: str) -> None:
    if not condition:
        sys.exit(f"lerobot_read_export: {message}")


def _source(path: Path) -> list[dict]:
    with h5py.File(path) as f:
        demos = sorted(f["data"], key=lambda name: int(name.split("_")[1]))
        return [
            {
                "actions": f["data"][d]["actions"][()],
                "obs": {k: f["data"][d]["obs"][k][()] for k in f["data"][d]["obs"]},
                "attrs": dict(f["data"][d].attrs),
            }
            for d in demos
        ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--source", type=Path, required=True)
    parser.add_argument("--json", type=Path, required=True)
    args = parser.parse_args()

    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset("dexdash/export", root=args.dataset)
    source = _source(args.source)
    cameras = sorted(k[: -len("_image")] for k in source[0]["obs"] if k.endswith("_image"))
    expected_features = {
        "action": [46],
        "observation.state": [46],
        "observation.environment_state": [7],
        **{
            f"observation.images.{c}": list(source[0]["obs"][f"{c}_image"].shape[1:])
            for c in cameras
        },
    }
    for key, shape in expected_features.items():
        _check(key in dataset.features, f"LeRobot sees no feature {key}")
        _check(
            list(dataset.features[key]["shape"]) == shape,
            f"{key} has shape {dataset.features[key]['shape']}",
        )
    _check(
        dataset.num_episodes == len(source), f"{dataset.num_episodes} episodes, not {len(source)}"
    )
    _check(dataset.fps == 20, f"fps {dataset.fps}")
    lengths = [len(e["actions"]) for e in source]
    _check(dataset.num_frames == sum(lengths), f"{dataset.num_frames} frames, not {sum(lengths)}")

    frames = []
    index = 0
    worst_pixel_error = 0.0
    for e, episode in enumerate(source):
        n = len(episode["actions"])
        state = np.concatenate([episode["obs"][k] for k in STATE_KEYS], axis=1).astype(np.float32)
        env = np.concatenate([episode["obs"][k] for k in ENV_KEYS], axis=1).astype(np.float32)
        success = bool(episode["attrs"].get("success", False))
        for t in range(n):
            item = dataset[index]
            _check(
                int(item["episode_index"]) == e and int(item["frame_index"]) == t,
                f"frame {index} is not episode {e} step {t}",
            )
            np.testing.assert_array_equal(
                item["action"].numpy(), episode["actions"][t].astype(np.float32)
            )
            np.testing.assert_array_equal(item["observation.state"].numpy(), state[t])
            np.testing.assert_array_equal(item["observation.environment_state"].numpy(), env[t])
            _check(bool(item["next.done"]) == (t == n - 1), f"frame {index}: next.done")
            _check(
                bool(item["next.success"]) == (success and t == n - 1),
                f"frame {index}: next.success",
            )
            _check(abs(float(item["timestamp"]) - t / 20) < 1e-6, f"frame {index}: timestamp")
            images = {}
            for camera in cameras:
                decoded = item[f"observation.images.{camera}"]  # (3, H, W) float in [0, 1]
                _check(
                    decoded.dtype == torch.float32 and decoded.shape[0] == 3,
                    f"{camera}: {decoded.shape}",
                )
                pixels = (decoded.permute(1, 2, 0).numpy() * 255.0).round()
                error = float(np.abs(pixels - episode["obs"][f"{camera}_image"][t]).mean())
                worst_pixel_error = max(worst_pixel_error, error)
                images[camera] = {
                    "shape": list(decoded.shape),
                    "channel_mean": decoded.mean(dim=(1, 2)).tolist(),
                    "mean_abs_error_0_255": error,
                }
            if t in (0, n - 1):
                frames.append(
                    {
                        "index": index,
                        "episode_index": e,
                        "frame_index": t,
                        "task": item["task"],
                        "action": item["action"].tolist(),
                        "observation.state": item["observation.state"].tolist(),
                        "observation.environment_state": item[
                            "observation.environment_state"
                        ].tolist(),
                        "next.done": bool(item["next.done"]),
                        "next.success": bool(item["next.success"]),
                        "next.reward": float(item["next.reward"]),
                        "timestamp": float(item["timestamp"]),
                        "images": images,
                    }
                )
            index += 1
    _check(
        worst_pixel_error <= MAX_PIXEL_ERROR, f"decoded frames differ by {worst_pixel_error:.2f}"
    )

    chunked = LeRobotDataset(
        "dexdash/export",
        root=args.dataset,
        delta_timestamps={
            "action": [0.0, 0.05, 0.1],
            f"observation.images.{cameras[0]}": [-0.05, 0.0],
        },
    )
    last = chunked[lengths[0] - 1]  # the last frame of episode 0: the chunk runs past its end
    chunk = {
        "index": lengths[0] - 1,
        "action_shape": list(last["action"].shape),
        "action_is_pad": last["action_is_pad"].tolist(),
        "image_shape": list(last[f"observation.images.{cameras[0]}"].shape),
    }

    episodes = dataset.meta.episodes
    labels = [
        "success", "label_source", "labelled_by", "failure_tags", "progress", "label_note",
        "seed", "source",
    ]  # fmt: skip
    read = {
        "lerobot": version("lerobot"),
        "torch": version("torch"),
        "torchcodec": version("torchcodec"),
        "datasets": version("datasets"),
        "codebase_version": dataset.meta.info["codebase_version"],
        "fps": dataset.fps,
        "num_episodes": dataset.num_episodes,
        "num_frames": dataset.num_frames,
        "features": {
            key: {"dtype": f["dtype"], "shape": list(f["shape"]), "names": f["names"]}
            for key, f in dataset.features.items()
        },
        "tasks": list(dataset.meta.tasks.index),
        "episodes": [
            {
                "episode_index": episodes[i]["episode_index"],
                "length": episodes[i]["length"],
                "tasks": episodes[i]["tasks"],
                **{k: episodes[i][k] for k in labels},
            }
            for i in range(len(episodes))
        ],
        "stats_shapes": {
            key: {name: list(np.shape(v)) for name, v in stats.items()}
            for key, stats in dataset.meta.stats.items()
        },
        "frames": frames,
        "chunk": chunk,
        "worst_mean_abs_pixel_error": worst_pixel_error,
    }
    args.json.write_text(json.dumps(read, indent=1) + "\n")
    print(
        f"{args.dataset}: LeRobot {read['lerobot']} read {dataset.num_episodes} episodes, "
        f"{dataset.num_frames} frames, as the source holds them"
    )


if __name__ == "__main__":
    main()
