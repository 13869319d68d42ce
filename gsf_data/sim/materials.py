"""Surface materials of the synthetic world: camera albedo and LiDAR reflectivity.

Each triangle of the world carries a material index. A *tinted* material takes its colour from
the object it belongs to (car paint, building facades) so that objects of one kind still differ.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np


class Material(IntEnum):
    ASPHALT = 0
    LANE_MARKING = 1
    SIDEWALK = 2
    GRASS = 3
    PAINT = 4
    GLASS = 5
    RUBBER = 6
    FACADE = 7
    METAL = 8
    BARK = 9
    FOLIAGE = 10
    CLOTH = 11
    SKIN = 12


# Linear RGB albedo in [0, 1] for untinted materials; tinted ones use the object's colour.
ALBEDO = np.array(
    [
        [0.22, 0.22, 0.23],  # asphalt
        [0.90, 0.90, 0.85],  # lane marking
        [0.62, 0.60, 0.57],  # sidewalk
        [0.25, 0.45, 0.18],  # grass
        [0.50, 0.50, 0.50],  # paint (tinted)
        [0.08, 0.10, 0.12],  # glass
        [0.05, 0.05, 0.05],  # rubber
        [0.60, 0.55, 0.50],  # facade (tinted)
        [0.55, 0.56, 0.58],  # metal
        [0.35, 0.25, 0.15],  # bark
        [0.18, 0.40, 0.12],  # foliage
        [0.30, 0.30, 0.40],  # cloth (tinted)
        [0.80, 0.62, 0.50],  # skin
    ],
    dtype=np.float32,
)

# Diffuse LiDAR reflectivity at 905 nm in [0, 1]; retro-reflective paint on lane markings is bright.
REFLECTIVITY = np.array(
    [0.10, 0.70, 0.30, 0.35, 0.45, 0.05, 0.04, 0.40, 0.55, 0.25, 0.45, 0.30, 0.35],
    dtype=np.float32,
)

TINTED = np.zeros(len(Material), dtype=bool)
TINTED[[Material.PAINT, Material.FACADE, Material.CLOTH]] = True
