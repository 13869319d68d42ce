"""Rings from a per-point laser number that is not in elevation order.

Drivers number lasers their own way: the ROS Velodyne driver's `ring` rises with elevation,
but a packet decoder's `channel` or `laser_id` is the firing order (a VLP-16 interleaves:
laser 0 at -15 deg, laser 1 at +1 deg, laser 2 at -13 deg ...). gsf's ring 0 is the lowest
beam, so the lasers are ranked by elevation: through a factory table where one is given
(laser id -> ring), else by the median elevation of each laser's far returns, once per log
(`LaserOrder.learn` on its first scan), so a laser missing from a later scan does not
renumber the others.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gsf_data.errors import GsfError
from gsf_data.geometry.spherical import elevation

FAR_RANGE = 10.0  # metres: nearer returns smear with each laser's height in the head


@dataclass(frozen=True)
class LaserOrder:
    """ring_of_laser: each laser number's ring (0 = lowest elevation); elevations: (R,)
    radians ascending, each ring's elevation; source: "table", "measured" or "rows" (an
    organised cloud's rows as its lasers)."""

    ring_of_laser: dict[int, int]
    elevations: np.ndarray
    source: str

    @staticmethod
    def from_table(ring_of_laser: dict[int, int], elevations: np.ndarray) -> LaserOrder:
        """A factory table's order: laser id -> ring, (R,) radians ascending."""
        return LaserOrder(dict(ring_of_laser), np.asarray(elevations, np.float64), "table")

    @staticmethod
    def learn(x: np.ndarray, y: np.ndarray, z: np.ndarray, laser: np.ndarray) -> LaserOrder:
        """The order of the lasers present in one scan ((N,) sensor-frame metres and laser
        numbers), by the median elevation of their far returns (all returns for a laser
        without far ones)."""
        elev = elevation(x, y, z)
        far = np.hypot(x, y) > FAR_RANGE
        numbers = np.unique(laser)
        medians = []
        for number in numbers:
            mine = laser == number
            chosen = mine & far if np.any(mine & far) else mine
            medians.append(float(np.median(elev[chosen])))
        order = np.argsort(medians, kind="stable")
        ring_of = {int(numbers[i]): rank for rank, i in enumerate(order)}
        return LaserOrder(ring_of, np.asarray(medians)[order], "measured")

    def rings(self, laser: np.ndarray, where: str, table: str | None = None) -> np.ndarray:
        """(N,) int16 ring of each laser number; GsfError naming `where` (and `table`, the
        beam table's name) for a number this order does not know (a laser silent in the
        scan it was learnt from, or not in the table)."""
        numbers = np.unique(laser)
        unknown = [int(n) for n in numbers if int(n) not in self.ring_of_laser]
        if unknown:
            known = sorted(self.ring_of_laser)
            span = f"{known[0]}..{known[-1]}" if known else "none"
            if self.source == "table":
                raise GsfError(
                    f"{where}: laser numbers {unknown[:8]} are not in {table or 'the beam table'}"
                    f" (its laser ids: {span}); expected every scan's lasers there (are the "
                    "table's ids numbered as the scan's, from 0 or from 1?)"
                )
            if self.source == "rows":
                raise GsfError(
                    f"{where}: rows {unknown[:8]} are beyond the {len(known)} rows of the "
                    "log's first organised scan; expected scans of one sensor"
                )
            raise GsfError(
                f"{where}: laser numbers {unknown[:8]} are not in the log's first scan, from "
                f"which the laser order was learnt (lasers {span}); expected every scan's "
                "lasers there (give the sensor's beam table)"
            )
        lookup = np.array([self.ring_of_laser[int(n)] for n in numbers], dtype=np.int16)
        return lookup[np.searchsorted(numbers, laser)]

    @property
    def renumbered(self) -> bool:
        """Whether the rings differ from the laser numbers (they were not in elevation order
        from 0)."""
        return any(laser != ring for laser, ring in self.ring_of_laser.items())
