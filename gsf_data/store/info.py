"""`info`: what a dataset holds, as a JSON-ready summary and as text for the terminal."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from gsf_data.errors import DatasetError
from gsf_data.store import arrow as arrays
from gsf_data.store import component as comp
from gsf_data.store.dataset import Dataset
from gsf_data.store.manifest import MANIFEST_FILE
from gsf_data.store.scene_stats import BOX_COLUMNS, format_scene, scene_statistics


def summarize(dataset: Dataset | Path | str) -> dict[str, Any]:
    """Summary of a dataset (resolving components from its parents).

    Counts come from the shards (`_frame_counts`): a manifest that disagrees with them is a
    DatasetError naming both numbers, never a summary repeating the manifest's.

    Keys: path, format, version, parent, num_frames, splits, logs, shards, lidar
    ({sensor: scans, points_per_scan min/mean/max, invalid_dropped}), camera ({sensor: images,
    resolutions {"WxH": count}, encodings}), boxes (count, valid, per_category,
    mean_num_lidar_points) or None, scene (`scene_stats.scene_statistics`: tracks parked and
    moving, densities, occlusion, a synthetic spec's scene settings) or None, components
    ({name: files, bytes, source}).
    """
    ds = dataset if isinstance(dataset, Dataset) else Dataset.open(dataset)
    num_frames, splits, logs = _frame_counts(ds)
    summary: dict[str, Any] = {
        "path": str(ds.root),
        "format": ds.manifest.format,
        "version": ds.manifest.version,
        "parent": None if ds.parent is None else str(ds.parent.root),
        "num_frames": num_frames,
        "splits": splits,
        "logs": logs,
        "shards": len(ds.shard_names),
        "lidar": {},
        "camera": {},
        "boxes": None,
        "scene": None,
        "components": {},
    }
    for sensor in ds.lidar_sensors:
        table = ds.read_component(f"lidar/{sensor}", columns=["x", "num_invalid_dropped"])
        points = arrays.list_lengths(table.column("x"))
        summary["lidar"][sensor] = {
            "scans": table.num_rows,
            "points_per_scan": _stats(points),
            "invalid_dropped": int(arrays.to_numpy(table.column("num_invalid_dropped")).sum()),
        }
    for sensor in ds.camera_sensors:
        table = ds.read_component(f"camera/{sensor}", columns=["width", "height", "encoding"])
        sizes = Counter(
            f"{w}x{h}"
            for w, h in zip(
                table.column("width").to_pylist(), table.column("height").to_pylist(), strict=True
            )
        )
        summary["camera"][sensor] = {
            "images": table.num_rows,
            "resolutions": dict(sizes),
            "encodings": dict(Counter(table.column("encoding").to_pylist())),
        }
    if comp.BOXES in ds.components:
        # one read for the summary and the scene statistics
        columns = sorted({"num_lidar_points", "valid", *BOX_COLUMNS})
        table = ds.read_component(comp.BOXES, columns=columns)
        points = arrays.to_floats(table.column("num_lidar_points"))
        summary["boxes"] = {
            "count": table.num_rows,
            "valid": int(arrays.to_booleans(table.column("valid")).sum()),
            "per_category": dict(sorted(Counter(table.column("category").to_pylist()).items())),
            "mean_num_lidar_points": float(points.mean()) if len(points) else None,
        }
        summary["scene"] = scene_statistics(ds, table)
    for name in ds.components:
        owner = ds.owner(name)
        files = owner.manifest.components[name]
        summary["components"][name] = {
            "files": len(files),
            "bytes": sum(f.bytes for f in files),
            "source": "this dataset" if owner is ds else str(owner.root),
        }
    return summary


def _frame_counts(ds: Dataset) -> tuple[int, dict[str, int], int]:
    """(Frames, frames per split, logs) as the frames shards hold them: rows counted by each
    file's Parquet footer, splits and logs by its columns. DatasetError naming the manifest,
    the file and both numbers where the manifest says otherwise (e.g. a hand-edited
    `num_frames`), so the summary never repeats a count the shards do not hold."""
    source = ds.root / MANIFEST_FILE
    stored = ds.stored_rows(comp.FRAMES)
    for entry, rows, path in zip(ds.manifest.shards, stored, _frames_files(ds), strict=True):
        if rows != entry.rows:
            raise DatasetError(
                f"{path}: {rows} frames; expected {entry.rows} as {source} lists for shard "
                f"{entry.name!r}"
            )
    if sum(stored) != ds.manifest.num_frames:
        raise DatasetError(
            f"{source}: num_frames is {ds.manifest.num_frames} but the frames shards hold "
            f"{sum(stored)} frames; expected the two to agree"
        )
    frames = ds.read_component(comp.FRAMES, columns=["log_id", "split"])
    splits = dict(Counter(str(s) for s in frames.column("split").to_pylist()))
    if splits != ds.manifest.splits:
        raise DatasetError(
            f"{source}: splits {ds.manifest.splits}; the frames shards hold {splits}; expected "
            "the two to agree"
        )
    return sum(stored), ds.splits, len(set(frames.column("log_id").to_pylist()))


def _frames_files(ds: Dataset) -> list[Path]:
    owner = ds.owner(comp.FRAMES)
    return [owner.root / f.path for f in owner.manifest.components[comp.FRAMES]]


def format_summary(summary: dict[str, Any]) -> str:
    """The summary as lines of text."""
    lines = [
        f"dataset   {summary['path']} ({summary['format']} v{summary['version']})",
        f"parent    {summary['parent'] or '-'}",
        f"frames    {summary['num_frames']} in {summary['shards']} shards, {summary['logs']} logs; "
        + ", ".join(f"{k}: {v}" for k, v in summary["splits"].items()),
    ]
    for sensor, info in summary["lidar"].items():
        p = info["points_per_scan"]
        mean = "-" if p["mean"] is None else f"{p['mean']:.1f}"
        lines.append(
            f"lidar     {sensor}: {info['scans']} scans, points/scan min {p['min']} mean "
            f"{mean} max {p['max']}, {info['invalid_dropped']} invalid dropped"
        )
    for sensor, info in summary["camera"].items():
        sizes = ", ".join(f"{k} ({v})" for k, v in info["resolutions"].items())
        lines.append(f"camera    {sensor}: {info['images']} images, {sizes}")
    boxes = summary["boxes"]
    if boxes is not None:
        per = ", ".join(f"{k}: {v}" for k, v in boxes["per_category"].items())
        mean = boxes["mean_num_lidar_points"]
        lines.append(
            f"boxes     {boxes['count']} ({boxes['valid']} valid; {per or 'none'}); mean LiDAR "
            f"points per box {'-' if mean is None else f'{mean:.1f}'}"
        )
    if summary.get("scene") is not None:
        lines += format_scene(summary["scene"])
    for name, info in summary["components"].items():
        source = "" if info["source"] == "this dataset" else f"  (from {info['source']})"
        lines.append(f"  {name:<24} {info['files']:>4} files {_human(info['bytes']):>10}{source}")
    return "\n".join(lines)


def _stats(values: np.ndarray) -> dict[str, Any]:
    if len(values) == 0:
        return {"min": None, "mean": None, "max": None}
    return {"min": int(values.min()), "mean": float(values.mean()), "max": int(values.max())}


def _human(num_bytes: int) -> str:
    size = float(num_bytes)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{size:.1f} TiB"
