"""Argoverse 2 cuboids (`annotations.feather`) as gsf boxes, checked whole before any frame.

The file is read against its schema (`av2_tables`: types, no nulls), then its values: finite
centres, finite sizes > 0 m, unit quaternions (norm within 1e-3 of 1, normalised; a zero or
scaled one is refused), one cuboid per track and timestamp, and, where the log has cuboids,
some at a sweep's exact timestamp (AV2 annotates each sweep at its own timestamp_ns: cuboids
that match no sweep are shifted or belong to another log). While frames are made, each
sweep's cuboids get their points recounted per unit, and `notes` says how many agree with
AV2's num_interior_pts (a warning below 95 %) and how many sweeps had no cuboids.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.compute as pc

from gsf_data.convert.errors import ConversionError
from gsf_data.convert.sources.av2_tables import POSE_COLUMNS, Column, first_duplicate, read_feather
from gsf_data.geometry.points_in_boxes import count_points_in_boxes_xyz
from gsf_data.store.boxes import Boxes

ANNOTATION_COLUMNS = {
    "timestamp_ns": Column("integer", "ns"),
    "track_uuid": Column("string", "track"),
    "category": Column("string", "class"),
    **{c: Column("number", "size, metres") for c in ("length_m", "width_m", "height_m")},
    **POSE_COLUMNS,
    "num_interior_pts": Column("integer", "points", optional=True, nulls=True),
}
# a log where fewer of its cuboids' recounted points equal num_interior_pts is warned about:
# its sweeps are not the points AV2 counted (emptied, damaged, another sweep) or the cuboids moved
AGREEMENT_WARNING = 0.95


class Annotations:
    """A log's cuboids, checked, by timestamp; and the tallies for the log's summary."""

    def __init__(self, path: Path) -> None:
        table = read_feather(path, ANNOTATION_COLUMNS, label="track_uuid")
        self.path = path
        self.stamps = table.column("timestamp_ns").to_numpy().astype(np.int64)
        self.tracks = np.array(table.column("track_uuid").to_pylist(), dtype=object)
        self.categories = np.array(
            [c.lower() for c in table.column("category").to_pylist()], dtype=object
        )
        self.centres = table.finite(("tx_m", "ty_m", "tz_m"), "a finite centre in metres")
        self.dims = table.finite(
            ("length_m", "width_m", "height_m"), "a finite size > 0 m", positive=True
        )
        w, x, y, z = table.unit_quaternions().T
        # heading of the cuboid's +x axis (AV2 cuboids turn about the ego's z only)
        self.yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y**2 + z**2))
        self.interior = (
            pc.fill_null(table.column("num_interior_pts"), -1).to_numpy().astype(np.int64)
            if "num_interior_pts" in table.column_names
            else np.full(table.num_rows, -1, np.int64)
        )
        duplicate = first_duplicate(zip(self.stamps.tolist(), self.tracks.tolist(), strict=True))
        if duplicate is not None:
            row, first = duplicate
            raise table.error(
                row,
                f"a second cuboid of this track at timestamp {int(self.stamps[row])} (row "
                f"{first} is the first); expected one cuboid per track and timestamp",
            )
        order = np.argsort(self.stamps, kind="stable")
        known, starts = np.unique(self.stamps[order], return_index=True)
        self.known = known
        groups = np.split(order, starts[1:]) if len(known) else []
        self.rows_at = dict(zip(known.tolist(), groups, strict=True))
        self.agree = self.compared = self.boxes = self.sweeps = 0
        self.bare: list[int] = []  # sweeps without cuboids

    def nearest(self, stamp: int) -> tuple[int, int]:
        """The annotated timestamp nearest `stamp` and how far it is (ns); needs a cuboid."""
        i = int(np.searchsorted(self.known, stamp))
        near = [int(self.known[j]) for j in (i - 1, i) if 0 <= j < len(self.known)]
        best = min(near, key=lambda t: abs(t - stamp))
        return best, abs(best - stamp)

    def check_sweeps(self, stamps: list[int]) -> None:
        """ConversionError when the log has cuboids but none at any sweep's exact timestamp,
        naming the sweep nearest an annotation and how far it is."""
        if not len(self.known) or any(s in self.rows_at for s in stamps):
            return
        sweep = min(stamps, key=lambda s: self.nearest(s)[1])
        at, gap = self.nearest(sweep)
        raise ConversionError(
            f"{self.path}: no cuboids at sweep {sweep}; the nearest annotation is "
            f"{gap / 1e6:.3f} ms away (at {at}); no sweep of the log's {len(stamps)} has "
            "cuboids at its exact timestamp_ns, where AV2 puts them (shifted timestamps, or "
            "another log's annotations)"
        )

    def boxes_at(self, stamp: int, ego_points: dict[str, np.ndarray]) -> Boxes:
        """The cuboids at `stamp` (ego frame), their points counted per unit from each unit's
        (3, N) ego-frame points; tallied against num_interior_pts."""
        rows = self.rows_at.get(stamp, np.zeros(0, np.int64))
        n = len(rows)
        self.sweeps += 1
        if not n:
            self.bare.append(stamp)
        centres, dims, yaw = self.centres[rows], self.dims[rows], self.yaw[rows]
        counts = {
            name: count_points_in_boxes_xyz(points[0], points[1], points[2], centres, dims, yaw)
            for name, points in ego_points.items()
        }
        boxes = Boxes.create(
            self.tracks[rows],
            self.categories[rows],
            centres.reshape(n, 3),
            dims.reshape(n, 3),
            yaw,
            num_lidar_points_by_sensor=counts,
        )
        interior = self.interior[rows]
        known = interior >= 0
        self.agree += int(np.sum(boxes.num_lidar_points[known] == interior[known]))
        self.compared += int(known.sum())
        self.boxes += n
        return boxes

    def notes(self, log_id: str) -> list[str]:
        """The summary's lines: the num_interior_pts agreement (a warning below 95 %) and the
        sweeps without cuboids."""
        notes = []
        if self.compared:
            share = self.agree / self.compared
            text = (
                f"{log_id}: {self.agree} of {self.compared} cuboids have as many points as "
                f"AV2's num_interior_pts ({100 * share:.1f} %)"
            )
            if share < AGREEMENT_WARNING:
                text = (
                    f"warning: {text}, fewer than {100 * AGREEMENT_WARNING:.0f} %: the sweeps "
                    "are not the points AV2 counted in its cuboids (emptied, damaged or other "
                    "sweeps, or moved cuboids); check the log before using its boxes"
                )
            notes.append(text)
        elif self.boxes:
            notes.append(
                f"{log_id}: annotations.feather has no num_interior_pts: the cuboids' "
                "recounted points are not checked"
            )
        if self.bare:
            text = f"{log_id}: {len(self.bare)} of {self.sweeps} sweeps have no cuboids"
            if len(self.known):
                _, gap = self.nearest(self.bare[0])
                text += (
                    f" (sweep {self.bare[0]}: the nearest annotation is {gap / 1e6:.3f} ms away)"
                )
            else:
                text = f"warning: {text} (annotations.feather holds no cuboid)"
            notes.append(text)
        return notes
