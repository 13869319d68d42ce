"""A camera image with the LiDAR points and the boxes drawn through its calibration.

Points and box corners go from the ego frame into the image through
`CameraProjection.project_ego` (pinhole with plumb_bob distortion, as the visibility job sees
them), so an overlay sits exactly where scoring and visibility put the object. Points are
coloured by depth along the optical axis; boxes are their 12 edges, each clipped to a plane
0.3 m in front of the camera.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw

from gsf_data.geometry.box_corners import BOX_EDGES, box_corners
from gsf_data.render.bev import BoxLayer
from gsf_data.render.styles import DRAW_ORDER, STYLES, point_colours
from gsf_data.store.camera_image import CameraImage
from gsf_data.store.sensor_calibration import SensorCalibration
from gsf_data.visibility.camera_depth import CameraProjection

MAX_DEPTH_COLOUR_M = 60.0  # depth at the top of the points' colour map
NEAR_M = 0.3  # box edges are clipped to this depth in front of the camera


def draw_camera(
    image: CameraImage,
    calibration: SensorCalibration,
    points_ego: np.ndarray | None,
    layers: Sequence[BoxLayer],
    *,
    point_size: int = 2,
) -> Image.Image:
    """The camera's image (RGB) with `points_ego` (N, 3) metres and the boxes drawn on it."""
    projection = CameraProjection.of(calibration)
    canvas = Image.fromarray(image.image).convert("RGB")
    if points_ego is not None and len(points_ego):
        canvas = _points(canvas, projection, points_ego, point_size)
    draw = ImageDraw.Draw(canvas)
    for layer in sorted(layers, key=lambda layer: DRAW_ORDER.index(layer.role)):
        _wireframes(draw, projection, layer)
    return canvas


def _points(
    canvas: Image.Image, projection: CameraProjection, points: np.ndarray, size: int
) -> Image.Image:
    seen = projection.project_ego(points)
    uv, depth, visible = seen.uv, seen.depth, seen.visible
    # far points first, so that near ones cover them
    order = np.flatnonzero(visible)[np.argsort(-depth[visible], kind="stable")]
    cols = np.clip(np.floor(uv[order, 0]).astype(np.int64), 0, projection.width - size)
    rows = np.clip(np.floor(uv[order, 1]).astype(np.int64), 0, projection.height - size)
    colours = point_colours(depth[order], 0.0, MAX_DEPTH_COLOUR_M)
    pixels = np.asarray(canvas).copy()
    for dr in range(size):
        for dc in range(size):
            pixels[rows + dr, cols + dc] = colours
    return Image.fromarray(pixels)


def _wireframes(draw: ImageDraw.ImageDraw, projection: CameraProjection, layer: BoxLayer) -> None:
    boxes, style = layer.boxes, STYLES[layer.role]
    if len(boxes) == 0:
        return
    corners = box_corners(boxes.centres, boxes.dims, boxes.yaw)  # (N, 8, 3) ego frame
    depth = corners @ projection.camera_from_ego[2, :3] + projection.camera_from_ego[2, 3]
    a, b = corners[:, BOX_EDGES[:, 0]], corners[:, BOX_EDGES[:, 1]]  # (N, 12, 3)
    da, db = depth[:, BOX_EDGES[:, 0]], depth[:, BOX_EDGES[:, 1]]
    # edges clipped to the near plane, so that a box beside the camera draws its visible part
    # and no edge wraps round through infinity
    keep = (da > NEAR_M) | (db > NEAR_M)
    t_a = np.where(da < NEAR_M, (NEAR_M - da) / np.where(db != da, db - da, 1.0), 0.0)
    t_b = np.where(db < NEAR_M, (NEAR_M - db) / np.where(da != db, da - db, 1.0), 0.0)
    start = a + t_a[..., None] * (b - a)
    end = b + t_b[..., None] * (a - b)
    ends = projection.project_ego(np.stack([start, end], axis=2).reshape(-1, 3))
    uv = ends.uv.reshape(-1, 12, 2, 2)
    usable = keep & ends.projected.reshape(-1, 12, 2).all(axis=2)
    for box_uv, box_ok in zip(uv, usable, strict=True):
        for (p, q), ok in zip(box_uv, box_ok, strict=True):
            if ok:
                draw.line([tuple(p), tuple(q)], fill=style.rgb, width=style.width)
