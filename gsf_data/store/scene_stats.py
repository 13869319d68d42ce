"""Scene statistics of any dataset, measured from its boxes and poses (`gsf-data info`).

What makes LiDAR points per object differ between two datasets is often the scenes, not the
sensor: how many vehicles are parked (close to the curb, side by side, occluding each other)
or moving, how densely they line the street, how many objects are occluded. These are measured
the same way for synthetic and converted data, so the sim-vs-real table can be matched
against them: a track is static (a parked car, a standing pedestrian) when its box moves
less than STATIC_SPEED in the world frame
between its first and last frame (single-frame tracks cannot tell); density is the mean
number of a category's boxes within NEAR_M (BEV) of the ego per frame, which a single sweep
measures as well as a log; occlusion is the share of boxes whose visibility (from `gsf-data
visibility`) is under OCCLUDED_BELOW.
A synthetic dataset also shows the scene settings it was made with (its spec's `scene`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa

from gsf_data.store import arrow as arrays
from gsf_data.store import component as comp
from gsf_data.store.dataset import Dataset
from gsf_data.store.tables import poses

STATIC_SPEED = 0.5  # m/s: slower than a walk between a track's first and last box
OCCLUDED_BELOW = 0.3  # visibility under the default validity threshold
NEAR_M = 50.0  # the range within which densities count boxes


BOX_COLUMNS = ["log_id", "frame_id", "track_id", "category", "x", "y", "z", "visibility"]


def scene_statistics(ds: Dataset, boxes: pa.Table | None = None) -> dict[str, Any] | None:
    """{"tracks": {category: {"tracks", "timed", "static", "static_share", "near_per_frame"}},
    "occluded_share" (None without visibility), "settings" (a synthetic spec's scene, or
    None)}; None for a dataset without boxes. boxes: the boxes component with at least
    BOX_COLUMNS, where the caller has read it already."""
    if comp.BOXES not in ds.components:
        return None
    frames = ds.read_component(
        comp.FRAMES, columns=["log_id", "frame_id", "timestamp_ns", "world_from_ego"]
    )
    world_from_ego = poses(frames.column("world_from_ego"))
    key_of = {
        (log, int(f)): i
        for i, (log, f) in enumerate(
            zip(
                frames.column("log_id").to_pylist(),
                frames.column("frame_id").to_pylist(),
                strict=True,
            )
        )
    }
    stamps = arrays.to_numpy(frames.column("timestamp_ns"))
    logs = np.array(frames.column("log_id").to_pylist(), dtype=object)
    if boxes is None:
        boxes = ds.read_component(comp.BOXES, columns=BOX_COLUMNS)
    index = np.array(
        [
            key_of[(log, int(f))]
            for log, f in zip(
                boxes.column("log_id").to_pylist(),
                boxes.column("frame_id").to_pylist(),
                strict=True,
            )
        ],
        dtype=np.int64,
    )
    centres = np.column_stack(
        [arrays.to_floats(boxes.column(c)) for c in "xyz"] + [np.ones(len(index))]
    )
    world = np.einsum("nij,nj->ni", world_from_ego[index], centres)[:, :2]
    track_ids = np.array(boxes.column("track_id").to_pylist(), dtype=object)
    categories = np.array(boxes.column("category").to_pylist(), dtype=object)
    keys = np.char.add(np.char.add(logs[index].astype(str), "\x00"), track_ids.astype(str))
    _, track = np.unique(keys, return_inverse=True)
    # each track's boxes in time order: its first and last box bound the motion
    order = np.lexsort((stamps[index], track))
    starts = np.flatnonzero(np.r_[True, np.diff(track[order]) != 0])
    ends = np.r_[starts[1:], len(order)] - 1
    first, last = order[starts], order[ends]
    seconds = (stamps[index[last]] - stamps[index[first]]) / 1e9
    distance = np.hypot(*(world[last] - world[first]).T)
    timed = seconds > 0
    static = timed & (distance < STATIC_SPEED * np.where(timed, seconds, 1.0))
    tracks: dict[str, dict[str, Any]] = {}
    for category in np.unique(categories[first]):
        mine = categories[first] == category
        tracks[str(category)] = {
            "tracks": int(mine.sum()),
            "timed": int((mine & timed).sum()),
            "static": int((mine & static).sum()),
        }
    near = np.hypot(centres[:, 0], centres[:, 1]) < NEAR_M
    for category, entry in tracks.items():
        entry["static_share"] = entry["static"] / entry["timed"] if entry["timed"] else None
        entry["near_per_frame"] = float(np.sum(near & (categories == category))) / len(stamps)
    visibility = arrays.to_floats(boxes.column("visibility"))
    known = np.isfinite(visibility)
    occluded = float(np.mean(visibility[known] < OCCLUDED_BELOW)) if known.any() else None
    provenance = ds.manifest.provenance
    spec = provenance.get("spec")
    settings = None
    if provenance.get("command") == "gsf-data synth" and isinstance(spec, dict):
        # synth records only a scene that differs from its defaults
        settings = spec.get("scene", "the defaults (synthetic.md, Scene settings)")
    return {
        "tracks": dict(sorted(tracks.items())),
        "occluded_share": occluded,
        "settings": settings,
    }


def format_scene(stats: dict[str, Any]) -> list[str]:
    """Lines of `gsf-data info`."""
    lines = []
    settings = stats["settings"]
    if isinstance(settings, dict):
        lines.append("scene     settings: " + ", ".join(f"{k} {v}" for k, v in settings.items()))
    elif settings:
        lines.append(f"scene     settings: {settings}")
    parts = []
    for category, t in stats["tracks"].items():
        still = "" if t["static_share"] is None else f", {100 * t['static_share']:.0f} % static"
        parts.append(f"{category} {t['tracks']} ({t['near_per_frame']:.1f} a frame{still})")
    lines.append(f"scene     tracks (within {NEAR_M:g} m a frame): " + "; ".join(parts))
    occluded = stats["occluded_share"]
    lines.append(
        "scene     occluded boxes (visibility < 0.3): "
        + ("unknown (run gsf-data visibility)" if occluded is None else f"{100 * occluded:.0f} %")
    )
    return lines
