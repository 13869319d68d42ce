"""One frame as one picture: the bird's-eye view (or two side by side), a legend with the
points' colour bar, and every camera below.

Layout, top to bottom: a title line; the BEV of the frame's LiDAR (and, with `compare`, the
same frame of another dataset beside it, e.g. a simulated LD scan beside its HD parent) with
the legend to its right; the cameras, three to a row, each scaled to `camera_width` pixels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from PIL import Image, ImageDraw

from gsf_data.geometry.se3 import transform_points
from gsf_data.render.bev import BevGrid, BoxLayer, draw_bev
from gsf_data.render.styles import BACKGROUND, STYLES, TEXT, point_colours
from gsf_data.store.frame import Frame

ColourBy = Literal["height", "intensity"]
TITLE_HEIGHT = 22
LEGEND_WIDTH = 210
CAMERAS_PER_ROW = 3


@dataclass(frozen=True, eq=False)
class View:
    """What one BEV panel shows: a frame's LiDAR `lidar` and its box layers, captioned."""

    frame: Frame
    layers: Sequence[BoxLayer]
    caption: str
    lidar: str | None = None


def lidar_points_ego(frame: Frame, lidar: str | None) -> tuple[str, np.ndarray, np.ndarray]:
    """(sensor, (N, 3) ego-frame points in metres, (N,) intensities) of one LiDAR (the first
    by name when None)."""
    if not frame.lidar:
        raise ValueError(f"frame ({frame.log_id!r}, {frame.frame_id}) has no LiDAR to draw")
    name = lidar if lidar is not None else sorted(frame.lidar)[0]
    if name not in frame.lidar:
        raise ValueError(f"no LiDAR {name!r} in the frame; it has {sorted(frame.lidar)}")
    scan = frame.lidar[name]
    ego_from_lidar = frame.calibration[name].ego_from_sensor
    return name, transform_points(ego_from_lidar, scan.xyz.astype(np.float64)), scan.intensity


def render_frame(
    views: Sequence[View],
    *,
    title: str,
    colour_by: ColourBy = "height",
    grid: BevGrid | None = None,
    cameras: Sequence[str] | None = None,
    camera_width: int = 360,
) -> Image.Image:
    """The picture of `views` (one BEV panel each, side by side) and the first view's
    cameras (`cameras`, all of the frame's when None)."""
    grid = grid or BevGrid()
    first = views[0]
    prepared = [(view, *lidar_points_ego(view.frame, view.lidar)) for view in views]
    values = [p[2][:, 2] if colour_by == "height" else p[3] for p in prepared]
    joined = np.concatenate(values) if values else np.zeros(0)
    low, high = np.percentile(joined, [2, 98]) if len(joined) else (0.0, 1.0)
    panels = []
    for (view, name, points, _), shown in zip(prepared, values, strict=True):
        # a sparse (LD) scan's single pixels would vanish: two pixels a point below 20,000
        size = 2 if len(points) < 20_000 else 1
        bev = draw_bev(grid, points, point_colours(shown, low, high), view.layers, point_size=size)
        _caption(bev, f"{view.caption}  {name}: {len(points)} points")
        panels.append(bev)
    roles = sorted({layer.role for view in views for layer in view.layers if len(layer.boxes)})
    legend = _legend(grid.size, roles, colour_by, float(low), float(high))
    top = _row([*panels, legend])
    names = sorted(first.frame.camera) if cameras is None else list(cameras)
    if names:
        # imported where a camera is drawn: its projection brings numba (~0.2 s to import),
        # which a bird's-eye picture alone (gsf-eval's gallery) need not load
        from gsf_data.render.camera_view import draw_camera
    shots = [
        _scaled(
            draw_camera(
                first.frame.camera[c],
                first.frame.calibration[c],
                prepared[0][2],
                first.layers,
                # points of 2 px hide a small image; 1 px is enough there
                point_size=2 if first.frame.camera[c].width >= 640 else 1,
            ),
            camera_width,
            c,
        )
        for c in names
    ]
    rows = [top] + [
        _row(shots[i : i + CAMERAS_PER_ROW]) for i in range(0, len(shots), CAMERAS_PER_ROW)
    ]
    return _stack(rows, title)


def _caption(image: Image.Image, text: str) -> None:
    ImageDraw.Draw(image).text((6, 4), text, fill=TEXT)


def _legend(
    height: int, roles: Sequence[str], colour_by: ColourBy, low: float, high: float
) -> Image.Image:
    panel = Image.new("RGB", (LEGEND_WIDTH, height), BACKGROUND)
    draw = ImageDraw.Draw(panel)
    y = 10
    for role in roles:
        style = STYLES[role]  # type: ignore[index]
        draw.line([(10, y + 6), (40, y + 6)], fill=style.rgb, width=max(style.width, 2))
        draw.text((48, y), style.label, fill=TEXT)
        y += 20
    # the points' colour bar, low at the bottom
    top, bottom = y + 20, min(height - 30, y + 220)
    unit = "height (m, ego frame)" if colour_by == "height" else "intensity (sensor units)"
    draw.text((10, top - 16), unit, fill=TEXT)
    if bottom > top:
        ramp = np.linspace(high, low, bottom - top)
        colours = point_colours(ramp, low, high)
        for k, rgb in enumerate(colours):
            draw.line([(10, top + k), (30, top + k)], fill=tuple(int(c) for c in rgb))
        draw.text((36, top - 4), f"{high:.2f}", fill=TEXT)
        draw.text((36, bottom - 10), f"{low:.2f}", fill=TEXT)
    return panel


def _scaled(image: Image.Image, width: int, caption: str) -> Image.Image:
    height = max(1, round(image.height * width / image.width))
    scaled = image.resize((width, height), Image.Resampling.BILINEAR)
    _caption(scaled, caption)
    return scaled


def _row(images: Sequence[Image.Image]) -> Image.Image:
    width = sum(i.width for i in images)
    height = max(i.height for i in images)
    row = Image.new("RGB", (width, height), BACKGROUND)
    x = 0
    for image in images:
        row.paste(image, (x, 0))
        x += image.width
    return row


def _stack(rows: Sequence[Image.Image], title: str) -> Image.Image:
    width = max(r.width for r in rows)
    height = TITLE_HEIGHT + sum(r.height for r in rows)
    out = Image.new("RGB", (width, height), BACKGROUND)
    ImageDraw.Draw(out).text((6, 5), title, fill=TEXT)
    y = TITLE_HEIGHT
    for row in rows:
        out.paste(row, (0, y))
        y += row.height
    return out
