"""The bird's-eye view: LiDAR points, range rings, the ego and the boxes, seen from above.

The ego frame's +x (forward) points up the image and +y (left) to the left, the ego at the
centre; `BevGrid` maps metres to pixels exactly, so tests can look up the pixel a point or box
edge lands on. Rings every `ring_step_m` (the paper's 5 m distance buckets) are labelled every
other ring.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw

from gsf_data.geometry.box_corners import bev_corners
from gsf_data.render.styles import BACKGROUND, DRAW_ORDER, RINGS, STYLES, TEXT, Role
from gsf_data.store.boxes import Boxes


@dataclass(frozen=True)
class BevGrid:
    """A square view `extent_m` metres from the ego to each edge, `pixels_per_m` per metre."""

    extent_m: float = 60.0
    pixels_per_m: float = 6.0

    @property
    def size(self) -> int:
        """Width and height in pixels."""
        return round(2 * self.extent_m * self.pixels_per_m)

    def to_pixels(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(N, 2) float64 (column, row) image positions of ego-frame (x, y) metres; pixel
        (i, j) covers columns [i, i + 1) and rows [j, j + 1)."""
        half = self.size / 2
        return np.stack(
            [half - np.asarray(y) * self.pixels_per_m, half - np.asarray(x) * self.pixels_per_m],
            axis=1,
        )


@dataclass(frozen=True, eq=False)
class BoxLayer:
    """Boxes (ego frame) drawn in one role; labels: one text per box (class and track or
    score) where a view shows them (Rerun), None for none."""

    boxes: Boxes
    role: Role
    labels: tuple[str, ...] | None = None


def draw_bev(
    grid: BevGrid,
    points_ego: np.ndarray | None,
    point_rgb: np.ndarray | None,
    layers: Sequence[BoxLayer],
    *,
    ring_step_m: float = 5.0,
    point_size: int = 1,
) -> Image.Image:
    """The view as an RGB image.

    points_ego: (N, 3) metres, ego frame, or None; point_rgb: (N, 3) uint8 their colours;
    layers: the boxes, drawn in `styles.DRAW_ORDER` of their roles (the most telling last).
    """
    size = grid.size
    canvas = np.empty((size, size, 3), dtype=np.uint8)
    canvas[:] = BACKGROUND
    image = Image.fromarray(canvas)
    draw = ImageDraw.Draw(image)
    _rings(draw, grid, ring_step_m)
    if points_ego is not None and point_rgb is not None and len(points_ego):
        image = _points(image, grid, points_ego, point_rgb, point_size)
        draw = ImageDraw.Draw(image)
    _ego(draw, grid)
    by_role = sorted(layers, key=lambda layer: DRAW_ORDER.index(layer.role))
    for layer in by_role:
        _boxes(draw, grid, layer)
    return image


def _rings(draw: ImageDraw.ImageDraw, grid: BevGrid, step: float) -> None:
    centre = grid.size / 2
    radius_m = step
    k = 1
    # rings out to the corners of the view
    while radius_m <= grid.extent_m * np.sqrt(2):
        r = radius_m * grid.pixels_per_m
        draw.ellipse([centre - r, centre - r, centre + r, centre + r], outline=RINGS, width=1)
        if k % 2 == 0 and radius_m < grid.extent_m:
            draw.text((centre + 3, centre - r + 2), f"{radius_m:g} m", fill=RINGS)
        radius_m += step
        k += 1


def _points(
    image: Image.Image, grid: BevGrid, points: np.ndarray, rgb: np.ndarray, size: int
) -> Image.Image:
    pixels = np.floor(grid.to_pixels(points[:, 0], points[:, 1])).astype(np.int64)
    inside = ((pixels >= 0) & (pixels < grid.size - size + 1)).all(axis=1)
    # low points first, so that what stands up covers the ground beneath it
    order = np.argsort(points[inside, 2], kind="stable")
    cols, rows = pixels[inside][order, 0], pixels[inside][order, 1]
    colours = rgb[inside][order]
    canvas = np.asarray(image).copy()
    for dr in range(size):
        for dc in range(size):
            canvas[rows + dr, cols + dc] = colours
    return Image.fromarray(canvas)


def _ego(draw: ImageDraw.ImageDraw, grid: BevGrid) -> None:
    """A white triangle, 4.5 m long, nose forward (up)."""
    corners = grid.to_pixels(np.array([2.25, -2.25, -2.25]), np.array([0.0, 1.0, -1.0]))
    draw.polygon([tuple(p) for p in corners], outline=TEXT)


def _boxes(draw: ImageDraw.ImageDraw, grid: BevGrid, layer: BoxLayer) -> None:
    boxes, style = layer.boxes, STYLES[layer.role]
    if len(boxes) == 0:
        return
    corners = bev_corners(boxes.centres, boxes.dims, boxes.yaw)  # (N, 4, 2)
    pixels = grid.to_pixels(corners[..., 0].ravel(), corners[..., 1].ravel()).reshape(-1, 4, 2)
    centres = grid.to_pixels(boxes.x, boxes.y)
    # corners 0 and 3 are the front ones (+length / 2): the heading line ends between them
    fronts = (pixels[:, 0] + pixels[:, 3]) / 2
    for outline, centre, front in zip(pixels, centres, fronts, strict=True):
        points = [tuple(p) for p in outline]
        draw.line([*points, points[0]], fill=style.rgb, width=style.width)
        draw.line([tuple(centre), tuple(front)], fill=style.rgb, width=style.width)
