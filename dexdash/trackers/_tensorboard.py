"""`tensorboard:DIR`: event files under DIR/<run name>, written with torch's
`SummaryWriter`; videos as animated GIFs in the Images tab (what `add_video` writes, encoded
here with imageio so that moviepy is not needed)."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from dexdash.trackers.record import RunRecord, SweepRecord, markdown_rows
from dexdash.trackers.robustness import robustness_metrics, shown_rows
from dexdash.trackers.tracker import TrackerSettings

# A video's GIF: every n-th frame, at most this wide (a thumbnail, not the file).
GIF_FRAME_STRIDE = 2
GIF_MAX_WIDTH = 240


class TensorBoardTracker:
    """Writes one run (or sweep) into `directory / name`."""

    def __init__(self, directory: Path, *, name: str) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.log_dir = directory / name
        self.writer = SummaryWriter(log_dir=str(self.log_dir))

    def log_run(self, run: RunRecord) -> None:
        writer = self.writer
        writer.add_text("settings", _settings_markdown(run), 0)
        writer.add_text("plan", _code(run.settings.get("plan", {})), 0)
        for index, point in run.episode_series():
            for key, value in point.items():
                writer.add_scalar(key, value, index)
        step = run.epoch or 0
        for key, value in run.summary().items():
            writer.add_scalar(f"eval/{key}", value, step)
        rate = run.rate
        lo, hi = rate.ci95
        writer.add_text(
            "eval/success_rate",
            f"{rate.successes}/{rate.n} = {rate.success_rate:.1%} "
            f"(95% interval {lo:.1%} to {hi:.1%})",
            step,
        )
        writer.add_text("episodes", run.markdown_table(), step)
        if run.early_stop is not None:
            writer.add_text("early_stop", _code(run.early_stop), step)
        if run.robustness:
            for key, value in robustness_metrics(run.robustness).items():
                writer.add_scalar(key, value, step)
            shown = shown_rows(run.robustness)
            writer.add_text("robustness", markdown_rows(shown, list(shown[0])), step)
        for video in run.videos:
            self._add_video(f"videos/{video.stem}", video, step)

    def log_sweep(self, sweep: SweepRecord) -> None:
        for position, point in enumerate(sweep.points):
            step = sweep.step_of(position)
            for key, value in point.summary().items():
                self.writer.add_scalar(f"eval/{key}", value, step)
        self.writer.add_text("sweep", sweep.markdown_table(), 0)
        if sweep.comparison is not None:
            self.writer.add_text("sweep/paired_test", _code(sweep.comparison), 0)

    def _add_video(self, tag: str, path: Path, step: int) -> None:
        from tensorboard.compat.proto.summary_pb2 import Summary

        gif, height, width = _gif(path)
        image = Summary.Image(height=height, width=width, colorspace=3, encoded_image_string=gif)
        summary = Summary(value=[Summary.Value(tag=tag, image=image)])
        # What `add_video` does once moviepy has made the GIF: an image summary of it.
        self.writer._get_file_writer().add_summary(summary, step)

    def close(self) -> None:
        self.writer.close()


def open_destination(target: str, settings: TrackerSettings, *, name: str) -> TensorBoardTracker:
    return TensorBoardTracker(Path(target), name=name)


def _gif(path: Path) -> tuple[bytes, int, int]:
    """The video at `path` as a small looping GIF, with its height and width."""
    import imageio.v2 as imageio
    from PIL import Image

    frames = []
    with imageio.get_reader(str(path), format="FFMPEG") as reader:
        reader_frames: Any = reader  # imageio's readers iterate over their frames (untyped)
        for i, frame in enumerate(reader_frames):
            if i % GIF_FRAME_STRIDE == 0:
                frames.append(_thumbnail(np.asarray(frame), Image))
    out = io.BytesIO()
    first, *rest = frames
    first.save(out, format="GIF", save_all=True, append_images=rest, duration=100, loop=0)
    return out.getvalue(), first.height, first.width


def _thumbnail(frame: np.ndarray, image_module: Any) -> Any:
    image = image_module.fromarray(frame)
    if image.width > GIF_MAX_WIDTH:
        height = max(2, round(image.height * GIF_MAX_WIDTH / image.width))
        image = image.resize((GIF_MAX_WIDTH, height))
    return image


def _settings_markdown(run: RunRecord) -> str:
    rows = [f"| {k} | {v} |" for k, v in run.flat_settings().items() if not k.startswith("plan.")]
    return "\n".join(["| setting | value |", "| --- | --- |", *rows])


def _code(value: Any) -> str:
    """JSON as a Markdown code block (TensorBoard renders text as Markdown)."""
    text = json.dumps(value, indent=2, sort_keys=True, default=str)
    return "\n".join("    " + line for line in text.splitlines())
