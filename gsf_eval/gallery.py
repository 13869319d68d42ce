"""The report's gallery: bird's-eye views of the frames with the most misses and the most
false positives (chosen by `gallery_index.choose_frames`), each box drawn in its role
(`gsf_data.render`).

Each picture shows the frame's LiDAR points where the dataset has a LiDAR, its ground truth
(found, missed, ignored) and the run's detections (true and false positives, dropped).
"""

from __future__ import annotations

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
from gsf_eval.gallery_index import GALLERY, GalleryEntry, GalleryFrame
from gsf_eval.outcomes import GT_STATUS, PRED_STATUS, BoxOutcomes


def write_gallery(
    frames: list[GalleryFrame], outcomes: BoxOutcomes, dataset: Dataset, out_dir: Path
) -> list[GalleryEntry]:
    """A picture of each of `frames` in out_dir/gallery/, in that order; the entries.

    outcomes: the evaluation's, or the part of them in `frames` (`BoxOutcomes.in_frames`).
    """
    if not frames:
        return []
    (out_dir / GALLERY).mkdir(parents=True, exist_ok=True)
    lidar = dataset.lidar_sensors[0] if dataset.lidar_sensors else None
    positions = frame_positions(dataset) if lidar is not None else {}
    entries = []
    for rank, chosen in enumerate(frames):
        reason, frame = chosen.reason, chosen.frame
        log_id, frame_id = outcomes.frames.key(frame)
        layers = _layers(outcomes, frame)
        title = (
            f"{log_id} frame {frame_id}: {chosen.misses} missed, "
            f"{chosen.false_positives} false positives"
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
            GalleryEntry(reason, log_id, frame_id, chosen.misses, chosen.false_positives, name)
        )
    return entries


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
