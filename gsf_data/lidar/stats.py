"""`gsf-data lidar-stats`: the paper's LiDAR table for each LiDAR of a dataset.

Angular step and beams come from calibration (the azimuth step is estimated from the first
scan with points where calibration lacks it, and beams counted from its ring field; unknown,
None, when no scan has enough points); the achieved step is measured in that first scan (the
median gap between neighbouring azimuths of a ring), which shows what a subsample really
gives on a sensor whose native step is not a divisor of the target; points per scan from
the scans themselves; points per object from the boxes' `num_lidar_points_by_sensor`, over
valid boxes of the chosen categories. Empty scans count as scans of 0 points.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pyarrow.compute as pc

from gsf_data.errors import DatasetError
from gsf_data.geometry.spherical import estimate_azimuth_step
from gsf_data.store.boxes import Boxes
from gsf_data.store.dataset import Dataset
from gsf_data.store.tables import boxes_from_table


@dataclass(frozen=True)
class LidarStats:
    """One LiDAR's row of the table; points per object over `num_objects` boxes."""

    sensor: str
    angular_step_deg: float | None  # None: no calibration, and no scan to estimate it from
    achieved_step_deg: float | None  # measured in the first scan with points; None: none
    intensity_units: str  # the calibration's (sensor_calibration.INTENSITY_UNITS)
    # the first scan's median and 90th percentile intensity as reflectance; None: unknown units
    median_reflectance: float | None
    p90_reflectance: float | None
    beams: int
    scans: int
    max_points_per_scan: int
    mean_points_per_scan: float
    num_objects: int
    median_points_per_object: float
    mean_points_per_object: float
    p10_points_per_object: float
    p90_points_per_object: float
    share_objects_without_points: float

    def to_json(self) -> dict[str, Any]:
        """The row as JSON values: a statistic without objects (NaN) is null, not a bare
        NaN, which JSON does not have."""
        return {
            k: None if isinstance(v, float) and not np.isfinite(v) else v
            for k, v in asdict(self).items()
        }


def check_categories(ds: Dataset, boxes: Boxes | None, categories: tuple[str, ...] | None) -> None:
    """DatasetError (field "categories") naming the classes present where one of
    `categories` has no box in the dataset (a typo would otherwise read as no points)."""
    if not categories:
        return
    present = sorted({str(c) for c in boxes.category}) if boxes is not None else []
    unknown = [c for c in categories if c not in present]
    if unknown:
        raise DatasetError(
            f"{ds.root}: no boxes of category {', '.join(map(repr, unknown))}; expected one of "
            f"the dataset's: {present}",
            field="categories",
        )


def lidar_stats(ds: Dataset, sensor: str, categories: tuple[str, ...] | None = None) -> LidarStats:
    """Statistics of LiDAR `sensor` over the whole dataset."""
    component = f"lidar/{sensor}"
    lengths = pc.list_value_length(ds.read_component(component, columns=["x"]).column("x"))
    points = np.asarray(lengths.to_numpy(zero_copy_only=False), dtype=np.int64)
    calibration = ds.calibration(ds.log_ids[0])[sensor]
    step = calibration.azimuth_step
    elevations = calibration.beam_elevations
    beams = 0 if elevations is None else len(elevations)
    with_points = np.flatnonzero(points > 0)
    achieved = None
    factor = calibration.reflectance_factor
    reflectance: np.ndarray | None = None
    if len(with_points):
        # what calibration lacks is read off the first scan with points (empty scans show
        # neither columns nor beams), and so is the step the scan really has
        first = ds.frame(int(with_points[0]), [component]).lidar[sensor]
        achieved = achieved_step(first.x, first.y, first.ring)
        if factor is not None:
            reflectance = first.intensity.astype(np.float64) * factor
        if step is None:
            try:
                step = estimate_azimuth_step(first.x, first.y, first.ring)
            except ValueError:  # too few points per ring to see a column spacing
                step = None
        if elevations is None and first.ring is not None:
            beams = len(np.unique(first.ring))
    per_object = np.zeros(0)
    boxes = boxes_from_table(ds.read_component("boxes")) if "boxes" in ds.components else None
    check_categories(ds, boxes, categories)
    if boxes is not None:
        keep = np.ones(len(boxes), bool) if boxes.valid is None else boxes.valid.copy()
        if categories:
            keep &= np.isin(boxes.category, list(categories))
        counts = boxes.num_lidar_points_by_sensor.get(sensor)
        if counts is not None:
            per_object = counts[keep].astype(np.float64)

    def stat(fn: Callable[[np.ndarray], Any], default: float = float("nan")) -> float:
        return float(fn(per_object)) if len(per_object) else default

    return LidarStats(
        sensor=sensor,
        angular_step_deg=None if step is None else round(float(np.rad2deg(step)), 6),
        achieved_step_deg=None if achieved is None else round(float(np.rad2deg(achieved)), 4),
        intensity_units=calibration.intensity_units or "unknown",
        median_reflectance=None if reflectance is None else float(np.median(reflectance)),
        p90_reflectance=None if reflectance is None else float(np.percentile(reflectance, 90)),
        beams=beams,
        scans=len(points),
        max_points_per_scan=int(points.max()) if len(points) else 0,
        mean_points_per_scan=float(points.mean()) if len(points) else 0.0,
        num_objects=len(per_object),
        median_points_per_object=stat(np.median),
        mean_points_per_object=stat(np.mean),
        p10_points_per_object=stat(lambda a: np.percentile(a, 10)),
        p90_points_per_object=stat(lambda a: np.percentile(a, 90)),
        share_objects_without_points=stat(lambda a: np.mean(a == 0)),
    )


def achieved_step(x: np.ndarray, y: np.ndarray, ring: np.ndarray | None) -> float | None:
    """The azimuth step (radians) a scan has: per ring, the median gap between the sorted
    azimuths of its points (gaps of missing returns do not move a median), the median over
    rings; None with fewer than 3 points in every ring. A scan without rings counts as one."""
    azimuth = np.arctan2(np.asarray(y, np.float64), np.asarray(x, np.float64))
    rings = np.zeros(len(azimuth), np.int64) if ring is None else np.asarray(ring, np.int64)
    gaps = []
    for r in np.unique(rings):
        sorted_az = np.sort(azimuth[rings == r])
        if len(sorted_az) < 3:
            continue
        # returns of one column differ by rounding only: a gap counts from 1e-4 rad
        diffs = np.diff(sorted_az)
        diffs = diffs[diffs > 1e-4]
        if len(diffs):
            gaps.append(float(np.median(diffs)))
    return float(np.median(gaps)) if gaps else None


def _intensity(r: LidarStats) -> str:
    if r.median_reflectance is None or r.p90_reflectance is None:
        return f"{r.intensity_units}; n/a"
    return f"{r.intensity_units}; {r.median_reflectance:.3f}, {r.p90_reflectance:.3f}"


def format_table(rows: list[LidarStats]) -> str:
    """The paper's table (plus mean, p10/p90 and the share of objects without points)."""
    header = (
        "| LiDAR | angular step | achieved step | beams | max points/scan | "
        "median points/object | mean | p10 | p90 | objects with 0 points | "
        "intensity (units; median, p90 reflectance) |"
    )
    lines = [header, "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        step = "unknown" if r.angular_step_deg is None else f"{r.angular_step_deg:g} deg"
        achieved = "n/a" if r.achieved_step_deg is None else f"{r.achieved_step_deg:.3g} deg"
        lines.append(
            f"| {r.sensor} | {step} | {achieved} | {r.beams} | {r.max_points_per_scan:,} | "
            f"{r.median_points_per_object:g} | {r.mean_points_per_object:.1f} | "
            f"{r.p10_points_per_object:g} | {r.p90_points_per_object:g} | "
            f"{100 * r.share_objects_without_points:.1f} % | {_intensity(r)} |"
        )
    return "\n".join(lines)
