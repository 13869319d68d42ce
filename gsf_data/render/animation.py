"""Several rendered frames as one animated GIF (Pillow; no ffmpeg needed)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from PIL import Image

from gsf_data.store.atomic import atomic_path

FRAME_MS = 200  # 5 frames per second, about real time for gsf's 10 Hz logs shown every other


def write_gif(pictures: Sequence[Image.Image], path: Path, *, frame_ms: int = FRAME_MS) -> Path:
    """`pictures` (one size or not: each is padded to the largest) as a looping GIF."""
    width = max(p.width for p in pictures)
    height = max(p.height for p in pictures)
    frames = []
    for picture in pictures:
        canvas = Image.new("RGB", (width, height))
        canvas.paste(picture, (0, 0))
        # one adaptive palette per frame: the views' colours are few and stay apart
        frames.append(canvas.quantize(colors=255, method=Image.Quantize.MEDIANCUT))
    with atomic_path(path) as tmp:
        frames[0].save(
            tmp, format="gif", save_all=True, append_images=frames[1:], duration=frame_ms, loop=0
        )
    return path
