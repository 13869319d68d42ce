"""The street layout of a synthetic log and the ground's materials and texture.

World frame: a main road runs along x centred on y = 0 (`lanes_per_direction` lanes each
way, two by default, right-hand traffic); an optional cross road of the same width runs along
y at x = `crossing_x`. Everything is flat (z = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gsf_data.sim.materials import Material

LANE_WIDTH = 3.5
LANES_PER_DIRECTION = 2
PARKING_WIDTH = 2.5
SIDEWALK_WIDTH = 3.5
MARKING_WIDTH = 0.15
DASH_LENGTH, DASH_PERIOD = 3.0, 9.0


@dataclass(frozen=True)
class RoadLayout:
    """crossing_x: x (metres) of the cross road's centre line, or None for a straight street;
    lanes_per_direction: driving lanes each way.

    Across the main road from y = 0: the driving lanes, a parking lane, the curb at
    `half_width`, a sidewalk, then the building line.
    """

    crossing_x: float | None
    lanes_per_direction: int = LANES_PER_DIRECTION

    @property
    def half_width(self) -> float:
        """Metres from the centre line to the curb: driving lanes, then a parking lane."""
        return LANE_WIDTH * self.lanes_per_direction + PARKING_WIDTH

    @property
    def building_line(self) -> float:
        """Metres from the centre line to the facades (sidewalk plus a metre)."""
        return self.half_width + SIDEWALK_WIDTH + 1.0

    def lane_centres(self) -> np.ndarray:
        """(2 * lanes,) y of each main-road lane centre; negative y drives towards +x."""
        offsets = (np.arange(self.lanes_per_direction) + 0.5) * LANE_WIDTH
        return np.concatenate([-offsets, offsets])

    def in_crossing(self, x: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """True where x lies within the cross road (plus its sidewalks and `margin` metres)."""
        if self.crossing_x is None:
            return np.zeros(np.shape(x), dtype=bool)
        reach = self.half_width + SIDEWALK_WIDTH + margin
        return np.asarray(np.abs(np.asarray(x) - self.crossing_x) < reach)

    def ground_material(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(N,) Material of the ground at world points (x, y) in metres."""
        half = self.half_width
        ay = np.abs(y)
        material = np.full(x.shape, Material.GRASS, dtype=np.int8)
        on_main = ay < half
        material[(ay >= half) & (ay < half + SIDEWALK_WIDTH)] = Material.SIDEWALK
        material[on_main] = Material.ASPHALT
        centre = ay < MARKING_WIDTH
        edge = np.abs(ay - (half - PARKING_WIDTH)) < MARKING_WIDTH / 2
        dashed = (np.abs(ay - LANE_WIDTH) < MARKING_WIDTH / 2) & (
            np.mod(x, DASH_PERIOD) < DASH_LENGTH
        )
        if self.crossing_x is not None:
            ax = np.abs(x - self.crossing_x)
            material[(ax >= half) & (ax < half + SIDEWALK_WIDTH) & (ay >= half)] = Material.SIDEWALK
            cross = ax < half
            material[cross] = Material.ASPHALT
            # stop lines across the main road's lanes before the junction
            stop = (np.abs(ax - half - 1.0) < 0.25) & on_main
            material[stop] = Material.LANE_MARKING
            inside = cross & on_main
            centre &= ~inside
            edge &= ~cross
            dashed &= ~cross
            material[(ax < MARKING_WIDTH) & ~on_main & (ay < 60)] = Material.LANE_MARKING
        marks = (centre | edge | dashed) & on_main
        material[marks] = Material.LANE_MARKING
        return material

    @staticmethod
    def ground_texture(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(N,) brightness factor around 1 from two octaves of value noise on the ground.

        Gives asphalt and sidewalks a fine, stationary texture that a camera network can use to
        judge distance (its apparent scale shrinks with range).
        """
        return np.asarray(0.75 + 0.35 * _value_noise(x, y, 0.7) + 0.15 * _value_noise(x, y, 0.15))


def _hash01(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) for integer lattice coordinates."""
    h = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF).astype(np.float32) / 65536.0


def _value_noise(x: np.ndarray, y: np.ndarray, cell: float) -> np.ndarray:
    """Bilinearly interpolated lattice noise in [0, 1) with lattice spacing `cell` metres."""
    gx, gy = x / cell, y / cell
    ix, iy = np.floor(gx), np.floor(gy)
    fx, fy = (gx - ix).astype(np.float32), (gy - iy).astype(np.float32)
    a, b = _hash01(ix, iy), _hash01(ix + 1, iy)
    c, d = _hash01(ix, iy + 1), _hash01(ix + 1, iy + 1)
    return np.asarray((a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy)
