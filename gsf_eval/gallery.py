"""The report's gallery: bird's-eye views of the frames with the most misses and the most
false positives, each box drawn in its role (`gsf_data.render`).

Frames are ranked by missed counted ground truth, and separately by false positives (ties:
the earlier frame), skipping frames with none; each picture shows the frame's LiDAR points
where the dataset has a LiDAR, its ground truth (found, missed, ignored) and the run's
detections (true and false positives, dropped).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsf_data.render.bev import BevGrid, BoxLayer, draw_bev
from gsf_data.render.frame_render import View, render_frame
from gsf_data.render.styles import Role
from gsf_data.store.atomic import atomic_path
from gsf_data.store.boxes import Boxes
from gsf_data.store.dataset import Dataset
from gsf_data.store.frame_lookup import frame_positions
from gsf_eval.box_table import BoxArrays
from gsf_eval.outcomes import GT_STATUS, PRED_STATUS, BoxOutcomes

GALLERY = "gallery"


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


def write_gallery(
    outcomes: BoxOutcomes, dataset: Dataset, out_dir: Path, count: int
) -> list[GalleryEntry]:
    """Up to `count` pictures per reason in out_dir/gallery/; the entries, misses first."""
    misses, false = outcomes.per_frame()
    chosen: list[tuple[str, int]] = []
    for reason, per_frame in (("misses", misses), ("false positives", false)):
        ranked = np.argsort(-per_frame, kind="stable")
        chosen += [(reason, int(f)) for f in ranked[:count] if per_frame[f] > 0]
    if not chosen:
        return []
    (out_dir / GALLERY).mkdir(parents=True, exist_ok=True)
    lidar = dataset.lidar_sensors[0] if dataset.lidar_sensors else None
    positions = frame_positions(dataset) if lidar is not None else {}
    entries = []
    for rank, (reason, frame) in enumerate(chosen):
        log_id, frame_id = outcomes.frames.key(frame)
        layers = _layers(outcomes, frame)
        title = (
            f"{log_id} frame {frame_id}: {int(misses[frame])} missed, "
            f"{int(false[frame])} false positives"
        )
        if lidar is not None:
            picked = dataset.frame(positions[(log_id, frame_id)], components=[f"lidar/{lidar}"])
            view = View(picked, layers, f"most {reason}", lidar)
            image = render_frame([view], title=title, cameras=[])
        else:
            image = draw_bev(BevGrid(), None, None, layers)
        name = f"{GALLERY}/{rank:02d}_{reason.replace(' ', '_')}_{log_id}_{frame_id:06d}.png"
        with atomic_path(out_dir / name) as tmp:
            image.save(tmp, format="png")
        entries.append(
            GalleryEntry(reason, log_id, frame_id, int(misses[frame]), int(false[frame]), name)
        )
    return entries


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


def _layers(outcomes: BoxOutcomes, frame: int) -> list[BoxLayer]:
    layers = []
    for boxes, statuses, names in (
        (outcomes.gt, outcomes.gt_status, GT_STATUS),
        (outcomes.pred, outcomes.pred_status, PRED_STATUS),
    ):
        mine = boxes.frame == frame
        for code, role in enumerate(names):
            rows = np.flatnonzero(mine & (statuses == code))
            if len(rows):
                role_: Role = role  # type: ignore[assignment]  # the names are Roles
                layers.append(BoxLayer(_boxes(boxes.take(rows)), role_))
    return layers


def _boxes(boxes: BoxArrays) -> Boxes:
    """gsf_data Boxes of the BEV columns (z and height are not drawn from above)."""
    n = len(boxes)
    z = boxes.z if boxes.z is not None else np.zeros(n)
    height = boxes.height if boxes.height is not None else np.ones(n)
    return Boxes.create(
        np.array([str(i) for i in range(n)], dtype=object),
        boxes.category,
        np.stack([boxes.x, boxes.y, z], axis=1),
        np.stack([boxes.length, boxes.width, height], axis=1),
        boxes.yaw,
    )
