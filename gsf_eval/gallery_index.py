"""The report's gallery without its drawing: which frames it shows, the entry for each
picture drawn, and report.md's section listing them.

Frames are ranked by missed counted ground truth, and separately by false positives (ties:
the earlier frame), skipping frames with none. This runs where the evaluation ran, so only
the chosen frames' boxes travel to the figures' helper process that draws them
(`gsf_eval.gallery`: PIL and the renderer), and the entries that come back unpickle here
without loading the drawing code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gsf_eval.outcomes import BoxOutcomes

# the report's folder of pictures (gsf_eval.gallery draws them)
GALLERY = "gallery"


@dataclass(frozen=True)
class GalleryFrame:
    """A frame the gallery shows: why ("misses" or "false positives"), its position in the
    evaluated frames, and its missed ground truth and false positives."""

    reason: str
    frame: int
    misses: int
    false_positives: int


def choose_frames(outcomes: BoxOutcomes, count: int) -> list[GalleryFrame]:
    """Up to `count` frames per reason, misses first."""
    misses, false = outcomes.per_frame()
    chosen = []
    for reason, per_frame in (("misses", misses), ("false positives", false)):
        ranked = np.argsort(-per_frame, kind="stable")
        chosen += [
            GalleryFrame(reason, int(f), int(misses[f]), int(false[f]))
            for f in ranked[:count]
            if per_frame[f] > 0
        ]
    return chosen


@dataclass(frozen=True)
class GalleryEntry:
    """One picture: why it was chosen ("misses" or "false positives"), the frame's key, its
    counts and the file, relative to the report directory."""

    reason: str
    log_id: str
    frame_id: int
    misses: int
    false_positives: int
    path: str


def gallery_markdown(entries: list[GalleryEntry]) -> list[str]:
    """report.md's section for the gallery."""
    if not entries:
        return []
    out = [
        "## Frames to look at",
        "",
        "The frames with the most missed ground truth and the most false positives (every "
        "class), seen from above: ground truth found green, missed red, ignored grey; true "
        "positives blue, false positives magenta, dropped detections light grey.",
        "",
        "| why | log | frame | missed | false positives | picture |",
        "|---|---|---:|---:|---:|---|",
    ]
    for e in entries:
        out.append(
            f"| most {e.reason} | {e.log_id} | {e.frame_id} | {e.misses} | "
            f"{e.false_positives} | [view]({e.path}) |"
        )
    return [*out, ""]
