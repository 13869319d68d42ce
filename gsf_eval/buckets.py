"""Radial distance buckets in the ground plane, centred on the ego origin.

Bucket b holds ranges in [edges[b], edges[b + 1]): a range exactly on an edge belongs to the
farther bucket. Edges are multiples of the bucket width, the last one cut at the maximum range
when that is not a multiple. Assignment compares against the same float edges that the report
prints, so what a report says and what was counted agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# more rings than this says little per ring and costs time and memory per class
MAX_BUCKETS = 1000


@dataclass(frozen=True)
class DistanceBuckets:
    """B rings; edges: (B + 1) increasing metres, edges[0] = 0."""

    edges: tuple[float, ...]

    def __post_init__(self) -> None:
        if (
            len(self.edges) < 2
            or self.edges[0] != 0.0
            or any(b <= a for a, b in zip(self.edges, self.edges[1:], strict=False))
        ):
            raise ValueError(f"bucket edges: expected increasing metres from 0, got {self.edges}")

    @staticmethod
    def covering(width: float, max_range: float) -> DistanceBuckets:
        """Rings of `width` metres from 0 to `max_range` metres (the last one may be narrower)."""
        if not (math.isfinite(width) and width > 0):
            raise ValueError(f"bucket width: expected metres > 0, got {width}")
        if not (math.isfinite(max_range) and max_range > 0):
            raise ValueError(f"max range: expected metres > 0, got {max_range}")
        count = max(math.ceil(max_range / width - 1e-9), 1)
        if count > MAX_BUCKETS:
            raise ValueError(
                f"bucket width: {width} m makes {count} rings to {max_range} m; expected at "
                f"most {MAX_BUCKETS}"
            )
        edges = [k * width for k in range(count)]
        edges.append(float(max_range))
        # a last edge a hair past the previous one from rounding would make an empty ring
        if len(edges) > 2 and edges[-1] - edges[-2] < 1e-9 * width:
            edges.pop(-2)
        return DistanceBuckets(tuple(float(e) for e in edges))

    def __len__(self) -> int:
        return len(self.edges) - 1

    @property
    def max_range(self) -> float:
        return self.edges[-1]

    def assign(self, ranges: np.ndarray) -> np.ndarray:
        """(N,) int64 bucket of each of (N,) ranges in metres; -1 at or beyond the last edge."""
        edges = np.asarray(self.edges)
        index = np.searchsorted(edges, np.asarray(ranges, dtype=np.float64), side="right") - 1
        return np.where(index >= len(self), -1, index).astype(np.int64)
