"""Write a LeRobotDataset (format v3.0) with pyarrow and dexdash's video writer.

Layout (LeRobot's own; many episodes per file)::

    meta/info.json                                  codebase_version, fps, features, totals
    meta/stats.json                                 per feature: mean std min max count q01..q99
    meta/tasks.parquet                              task string (the index) -> task_index
    meta/episodes/chunk-000/file-000.parquet        one row per episode
    data/chunk-000/file-000.parquet                 one row per frame
    videos/<feature>/chunk-000/file-000.mp4         each camera's frames, episodes one after another

A data or video file is closed and the next one started once it passes LeRobot's size limits
(100 and 200 MB), 1000 files to a chunk. Episodes are given in order with `write_episode`;
`close` writes the metadata. Nothing of LeRobot is imported: the format is written here.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dexdash.contract import ACTION_DIM
from dexdash.io.lerobot_features import ACTION, ACTION_NAMES, ENV_STATE, FPS, STATE, FeatureMap
from dexdash.io.lerobot_stats import image_histogram, image_stats, vector_stats
from dexdash.io.video import VideoWriter, partial_video_path

__all__ = ["CODEBASE_VERSION", "EpisodeFrames", "LeRobotWriter"]

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_FILE_SIZE_MB = 100
VIDEO_FILE_SIZE_MB = 200
ROBOT_TYPE = "dexdash_bimanual_leap"
_CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + _CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + _CHUNK_FILE + ".mp4"
EPISODES_PATH = "meta/episodes/" + _CHUNK_FILE + ".parquet"
_MB = 1024 * 1024


@dataclass(frozen=True)
class EpisodeFrames:
    """One episode as LeRobot frames: N rows of each feature, its task and its labels."""

    features: Mapping[str, np.ndarray]  # action, observation.*, next.reward/done/success
    task: str
    labels: Mapping[str, Any] = field(default_factory=dict)  # episode columns: success, ...

    def __len__(self) -> int:
        return len(self.features[ACTION])


@dataclass
class _FileSlot:
    """The chunk and file index a writer appends to; `advance` moves to the next file."""

    chunk_index: int = 0
    file_index: int = 0

    def advance(self) -> None:
        self.file_index += 1
        if self.file_index == CHUNKS_SIZE:
            self.chunk_index, self.file_index = self.chunk_index + 1, 0

    def path(self, template: str, **keys: str) -> str:
        return template.format(chunk_index=self.chunk_index, file_index=self.file_index, **keys)


def _vector_type(dtype: str, size: int) -> pa.DataType:
    return pa.list_(pa.from_numpy_dtype(np.dtype(dtype)), size)


class LeRobotWriter:
    """Writes episodes of the features `feature_map` describes into a new dataset at `root`."""

    def __init__(self, root: str | os.PathLike, *, feature_map: FeatureMap, fps: int = FPS) -> None:
        self.root = Path(root)
        self.map = feature_map
        self.fps = int(fps)
        self.features = self._feature_spec()
        self._columns = [k for k, f in self.features.items() if f["dtype"] != "video"]
        self._schema = pa.schema(
            [
                (k, pa.from_numpy_dtype(np.dtype(f["dtype"])))
                if tuple(f["shape"]) == (1,)
                else (k, _vector_type(f["dtype"], f["shape"][0]))
                for k, f in self.features.items()
                if f["dtype"] != "video"
            ]
        )
        self._data_slot = _FileSlot()
        self._data_writer: pq.ParquetWriter | None = None
        self._data_bytes = 0
        self._video_slots = {key: _FileSlot() for key in self.map.image_features()}
        self._videos: dict[str, VideoWriter] = {}
        self._tasks: dict[str, int] = {}
        self._episodes: list[dict[str, Any]] = []
        self._values: dict[str, list[np.ndarray]] = {k: [] for k in self._columns}
        self._histograms = {key: np.zeros((3, 256), dtype=np.int64) for key in self._video_slots}
        self.n_frames = 0

    def _feature_spec(self) -> dict[str, dict[str, Any]]:
        """info.json's `features`: LeRobot's conventional names, dtypes, shapes and names."""
        spec: dict[str, dict[str, Any]] = {
            ACTION: {"dtype": "float32", "shape": [ACTION_DIM], "names": list(ACTION_NAMES)},
            STATE: {
                "dtype": "float32",
                "shape": [self.map.state_dim],
                "names": self.map.state_names(),
            },
        }
        if self.map.env_keys:
            spec[ENV_STATE] = {
                "dtype": "float32",
                "shape": [self.map.env_dim],
                "names": self.map.env_names(),
            }
        for key, (height, width, channels) in self.map.image_features().items():
            spec[key] = {
                "dtype": "video",
                "shape": [height, width, channels],
                "names": ["height", "width", "channels"],
                "info": {
                    "video.height": height,
                    "video.width": width,
                    "video.codec": "h264",
                    "video.pix_fmt": "yuv420p",
                    "video.is_depth_map": False,
                    "video.fps": self.fps,
                    "video.channels": channels,
                    "has_audio": False,
                },
            }
        spec["next.reward"] = {"dtype": "float32", "shape": [1], "names": None}
        spec["next.done"] = {"dtype": "bool", "shape": [1], "names": None}
        spec["next.success"] = {"dtype": "bool", "shape": [1], "names": None}
        for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
            spec[key] = {
                "dtype": "float32" if key == "timestamp" else "int64",
                "shape": [1],
                "names": None,
            }
        return spec

    def write_episode(self, episode: EpisodeFrames) -> int:
        """Append one episode (its frames, video frames and episode row); its index."""
        index = len(self._episodes)
        n = len(episode)
        task_index = self._tasks.setdefault(episode.task, len(self._tasks))
        columns: dict[str, np.ndarray] = {}
        for key in self._columns:
            dtype = np.dtype(self.features[key]["dtype"])
            if key in episode.features:
                columns[key] = np.asarray(episode.features[key]).astype(dtype, copy=False)
        columns["timestamp"] = (np.arange(n) / self.fps).astype(np.float32)
        columns["frame_index"] = np.arange(n, dtype=np.int64)
        columns["episode_index"] = np.full(n, index, dtype=np.int64)
        columns["index"] = np.arange(self.n_frames, self.n_frames + n, dtype=np.int64)
        columns["task_index"] = np.full(n, task_index, dtype=np.int64)

        row: dict[str, Any] = {
            "episode_index": index,
            "tasks": [episode.task],
            "length": n,
            **self._write_data(columns),
            "dataset_from_index": self.n_frames,
            "dataset_to_index": self.n_frames + n,
        }
        for key in self._video_slots:
            row.update(self._write_video(key, episode.features[key]))
        row.update(self._episode_stats(columns, episode))
        row["meta/episodes/chunk_index"] = 0
        row["meta/episodes/file_index"] = 0
        row.update(episode.labels)
        self._episodes.append(row)
        self.n_frames += n
        return index

    def _write_data(self, columns: dict[str, np.ndarray]) -> dict[str, int]:
        arrays = []
        for key in self._columns:
            value = columns[key]
            field_type = self._schema.field(key).type
            if pa.types.is_fixed_size_list(field_type):
                flat = pa.array(value.reshape(-1), type=field_type.value_type)
                arrays.append(pa.FixedSizeListArray.from_arrays(flat, field_type.list_size))
            else:
                arrays.append(pa.array(value.reshape(-1), type=field_type))
            self._values[key].append(value)
        table = pa.Table.from_arrays(arrays, schema=self._schema)
        if self._data_writer is not None and self._data_bytes >= DATA_FILE_SIZE_MB * _MB:
            self._data_writer.close()
            self._data_writer, self._data_bytes = None, 0
            self._data_slot.advance()
        if self._data_writer is None:
            path = self.root / self._data_slot.path(DATA_PATH)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._data_writer = pq.ParquetWriter(path, self._schema, compression="snappy")
        self._data_writer.write_table(table)
        self._data_bytes += table.nbytes
        return {
            "data/chunk_index": self._data_slot.chunk_index,
            "data/file_index": self._data_slot.file_index,
        }

    def _write_video(self, key: str, frames: np.ndarray) -> dict[str, Any]:
        """Append the episode's frames to the camera's video file (a new one past the limit);
        where they lie in it, in seconds."""
        slot = self._video_slots[key]
        writer = self._videos.get(key)
        if (
            writer is not None
            and _written_mb(partial_video_path(writer.path)) >= VIDEO_FILE_SIZE_MB
        ):
            writer.close()
            writer = None
            slot.advance()
        if writer is None:
            path = self.root / slot.path(VIDEO_PATH, video_key=key)
            path.parent.mkdir(parents=True, exist_ok=True)
            writer = self._videos[key] = VideoWriter(path, fps=self.fps)
        start = writer.n_frames
        for frame in frames:
            writer.append(frame)
        self._histograms[key] += image_histogram(frames)
        prefix = f"videos/{key}/"
        return {
            prefix + "chunk_index": slot.chunk_index,
            prefix + "file_index": slot.file_index,
            prefix + "from_timestamp": start / self.fps,
            prefix + "to_timestamp": writer.n_frames / self.fps,
        }

    def _episode_stats(self, columns: dict[str, np.ndarray], episode: EpisodeFrames) -> dict:
        """The episode's `stats/<feature>/<stat>` columns."""
        stats = {key: vector_stats(columns[key]) for key in self._columns}
        for key in self._video_slots:
            frames = episode.features[key]
            stats[key] = image_stats(image_histogram(frames), len(frames))
        return {
            f"stats/{key}/{name}": value.tolist()
            for key, feature in stats.items()
            for name, value in feature.items()
        }

    def close(self) -> dict[str, Any]:
        """Finish the data and video files and write meta/: the dataset's info.json."""
        if self._data_writer is not None:
            self._data_writer.close()
            self._data_writer = None
        for writer in self._videos.values():
            writer.close()
        self._videos.clear()
        meta = self.root / "meta"
        meta.mkdir(parents=True, exist_ok=True)
        self._write_tasks(meta / "tasks.parquet")
        episodes_path = self.root / _FileSlot().path(EPISODES_PATH)
        episodes_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(self._episodes), episodes_path, compression="snappy")
        stats = {key: vector_stats(np.concatenate(v)) for key, v in self._values.items() if v}
        for key, histogram in self._histograms.items():
            stats[key] = image_stats(histogram, self.n_frames)
        _write_json(
            meta / "stats.json",
            {key: {name: v.tolist() for name, v in f.items()} for key, f in stats.items()},
        )
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": ROBOT_TYPE,
            "total_episodes": len(self._episodes),
            "total_frames": self.n_frames,
            "total_tasks": len(self._tasks),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": DATA_FILE_SIZE_MB,
            "video_files_size_in_mb": VIDEO_FILE_SIZE_MB,
            "fps": self.fps,
            "splits": {"train": f"0:{len(self._episodes)}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if self._video_slots else None,
            "features": self.features,
        }
        _write_json(meta / "info.json", info)
        return info

    def _write_tasks(self, path: Path) -> None:
        """tasks.parquet as pandas writes a frame indexed by the task strings, so that
        `pandas.read_parquet` (LeRobot's reader) gives back that index."""
        tasks = list(self._tasks)
        table = pa.table(
            {
                "task_index": pa.array([self._tasks[t] for t in tasks], type=pa.int64()),
                "__index_level_0__": pa.array(tasks, type=pa.string()),
            }
        )
        pandas_meta = {
            "index_columns": ["__index_level_0__"],
            "column_indexes": [],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                 "numpy_type": "int64", "metadata": None},
                {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
                 "numpy_type": "object", "metadata": None},
            ],
            "creator": {"library": "pyarrow", "version": pa.__version__},
            "pandas_version": "2.2.3",
        }  # fmt: skip
        table = table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
        pq.write_table(table, path)


def _written_mb(path: Path) -> float:
    """The size of a file being written by ffmpeg (which creates it in its own time)."""
    try:
        return path.stat().st_size / _MB
    except FileNotFoundError:
        return 0.0


def _write_json(path: Path, value: Any) -> None:
    path.write_text(json.dumps(value, indent=4) + "\n")
