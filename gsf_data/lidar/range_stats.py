"""`gsf-data lidar-stats --by-range`: LiDAR points per object by range bin and category.

How many returns an object gets falls with its range (roughly as 1 / range^2 for a spinning
sensor), so one median over a dataset mixes near and far objects in whatever proportion the
scenes hold; by range bin the synthetic world and real scans can be compared like for like.
An object's range is its box centre's horizontal distance from the ego origin (the BEV
distance the paper's AP buckets use). Counts come from the boxes' `num_lidar_points_by_sensor`
(as converted or simulated), per LiDAR, and summed over a rig's LiDARs ("all").
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from gsf_data.errors import DatasetError
from gsf_data.lidar.stats import check_categories
from gsf_data.store.dataset import Dataset
from gsf_data.store.tables import boxes_from_table

MAX_BINS = 1000  # range bins a table may have: a finer one is a typo, and slow

ALL_LIDARS = "all"


@dataclass(frozen=True)
class RangeRow:
    """One (LiDAR, category, range bin) cell: points per object over `objects` boxes whose
    range lies in [range_min, range_max) metres; quartiles as q1, median, q3; share_empty the
    share of those boxes without a single point."""

    sensor: str
    category: str
    range_min: float
    range_max: float
    objects: int
    median: float
    q1: float
    q3: float
    mean: float
    share_empty: float

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def points_by_range(
    ds: Dataset,
    sensors: tuple[str, ...],
    *,
    categories: tuple[str, ...] | None = None,
    bin_m: float = 10.0,
    max_range: float = 80.0,
    valid_only: bool = True,
    min_points: int = 0,
) -> list[RangeRow]:
    """Rows per sensor (and "all" for a dataset of several LiDARs), category and range bin
    with at least one object, in that order.

    categories: those to report (default every category present); valid_only: only boxes
    marked valid (fair to score) when True, every box otherwise; min_points: only boxes with
    at least this many points (in the row's LiDAR; real datasets label few objects no
    return reached, a synthetic world boxes every actor).
    """
    bins_wanted = max_range / bin_m
    if bins_wanted > MAX_BINS:
        raise DatasetError(
            f"{bin_m:g} m bins to {max_range:g} m make {bins_wanted:.0f} range bins; expected "
            f"at most {MAX_BINS} (a bin of at least {max_range / MAX_BINS:g} m)",
            field="bin_m",
        )
    if "boxes" not in ds.components:
        check_categories(ds, None, categories)
        return []
    boxes = boxes_from_table(ds.read_component("boxes"))
    check_categories(ds, boxes, categories)
    keep = np.ones(len(boxes), bool)
    if valid_only and boxes.valid is not None:
        keep &= boxes.valid
    distance = np.hypot(boxes.centres[:, 0], boxes.centres[:, 1])
    edges = np.arange(0.0, max_range + bin_m / 2, bin_m)
    keep &= distance < edges[-1]
    bins = np.digitize(distance, edges) - 1
    names = sorted(set(boxes.category[keep])) if categories is None else list(categories)
    counts = {s: boxes.num_lidar_points_by_sensor.get(s) for s in sensors}
    if len(ds.lidar_sensors) > 1 and set(sensors) == set(ds.lidar_sensors):
        counts[ALL_LIDARS] = boxes.num_lidar_points
    rows = []
    for sensor, per_box in counts.items():
        if per_box is None:
            continue
        for category in names:
            mine = keep & (boxes.category == category)
            for b in range(len(edges) - 1):
                values = per_box[mine & (bins == b)].astype(np.float64)
                values = values[values >= min_points]
                if len(values) == 0:
                    continue
                q1, median, q3 = np.percentile(values, [25, 50, 75])
                rows.append(
                    RangeRow(
                        sensor=sensor,
                        category=str(category),
                        range_min=float(edges[b]),
                        range_max=float(edges[b + 1]),
                        objects=len(values),
                        median=float(median),
                        q1=float(q1),
                        q3=float(q3),
                        mean=float(values.mean()),
                        share_empty=float(np.mean(values == 0)),
                    )
                )
    return rows


def format_range_table(rows: list[RangeRow]) -> str:
    """A markdown table of the rows."""
    lines = [
        "| LiDAR | category | range | objects | median points (q1-q3) | mean | 0 points |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.sensor} | {r.category} | {r.range_min:g}-{r.range_max:g} m | {r.objects} | "
            f"{r.median:g} ({r.q1:g}-{r.q3:g}) | {r.mean:.1f} | {100 * r.share_empty:.0f} % |"
        )
    return "\n".join(lines)
