"""A video's poster frame as a small inline JPEG (`data:` URI): the report shows it and
links to the file, so the page stays small and makes no request."""

from __future__ import annotations

import base64
import io
from pathlib import Path
from typing import Any

__all__ = ["POSTER_WIDTH", "poster_uri"]

POSTER_WIDTH = 112  # pixels


def poster_uri(video: Path) -> str | None:
    """The video's last frame (the episode's outcome), `POSTER_WIDTH` wide, as a data URI;
    None when the file cannot be read."""
    import imageio.v2 as imageio
    from PIL import Image

    last = None
    try:
        with imageio.get_reader(str(video), format="FFMPEG") as reader:
            frames: Any = reader  # imageio's readers iterate over their frames (untyped)
            for frame in frames:
                last = frame
    except (OSError, RuntimeError, ValueError):
        return None
    if last is None:
        return None
    image = Image.fromarray(last)
    height = max(1, round(image.height * POSTER_WIDTH / image.width))
    out = io.BytesIO()
    image.resize((POSTER_WIDTH, height)).convert("RGB").save(out, format="JPEG", quality=70)
    return "data:image/jpeg;base64," + base64.b64encode(out.getvalue()).decode("ascii")
