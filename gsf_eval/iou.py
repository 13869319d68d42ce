"""Exact bird's-eye-view IoU of rotated boxes: convex polygon clipping in the ground plane.

A BEV box is (x, y, length, width, yaw): centre in metres in the ego frame, length along the
heading, width across it, yaw in radians about +z from +x (any value; it need not be wrapped).
The intersection of two rectangles is found by clipping one against the four edge half-planes
of the other (Sutherland-Hodgman), which is exact up to rounding for every yaw, including
parallel and coincident edges. Work is done relative to the first box's centre so boxes far
from the origin lose no precision.
"""

from __future__ import annotations

import math

import numba
import numpy as np

# A rectangle clipped by four half-planes has at most 8 vertices; one spare for the scratch.
MAX_VERTICES = 9

BEV_FIELDS = ("x", "y", "length", "width", "yaw")


@numba.njit(cache=True, inline="always")
def _corners(
    cx: float, cy: float, length: float, width: float, yaw: float, out: np.ndarray
) -> None:
    """The 4 corners of a box, counter-clockwise, into out[:4] (x, y) metres.

    `gsf_data.geometry.box_corners.bev_corners` for one box, inlined: this runs twice per
    candidate pair inside the numba IoU loop, where an array-returning call would allocate.
    """
    c = math.cos(yaw)
    s = math.sin(yaw)
    hl = 0.5 * length
    hw = 0.5 * width
    # (+l, +w), (-l, +w), (-l, -w), (+l, -w) in the box frame are counter-clockwise
    out[0, 0] = cx + c * hl - s * hw
    out[0, 1] = cy + s * hl + c * hw
    out[1, 0] = cx - c * hl - s * hw
    out[1, 1] = cy - s * hl + c * hw
    out[2, 0] = cx - c * hl + s * hw
    out[2, 1] = cy - s * hl - c * hw
    out[3, 0] = cx + c * hl + s * hw
    out[3, 1] = cy + s * hl - c * hw


@numba.njit(cache=True)
def _clip(
    poly: np.ndarray, n: int, ax: float, ay: float, bx: float, by: float, out: np.ndarray
) -> int:
    """Clip the convex polygon poly[:n] to the half-plane left of a->b; vertices into out."""
    ex = bx - ax
    ey = by - ay
    m = 0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        px = poly[i, 0]
        py = poly[i, 1]
        qx = poly[j, 0]
        qy = poly[j, 1]
        dp = ex * (py - ay) - ey * (px - ax)
        dq = ex * (qy - ay) - ey * (qx - ax)
        if dp >= 0.0:
            out[m, 0] = px
            out[m, 1] = py
            m += 1
        # the edge crosses the line strictly: add the crossing point
        if (dp >= 0.0) != (dq >= 0.0):
            t = dp / (dp - dq)
            out[m, 0] = px + t * (qx - px)
            out[m, 1] = py + t * (qy - py)
            m += 1
    return m


@numba.njit(cache=True)
def _area(poly: np.ndarray, n: int) -> float:
    total = 0.0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        total += poly[i, 0] * poly[j, 1] - poly[j, 0] * poly[i, 1]
    return 0.5 * total


@numba.njit(cache=True)
def bev_intersection(
    ax: float,
    ay: float,
    al: float,
    aw: float,
    ayaw: float,
    bx: float,
    by: float,
    bl: float,
    bw: float,
    byaw: float,
    scratch: np.ndarray,
) -> float:
    """Area in square metres (>= 0) shared by two BEV boxes; scratch as for `bev_iou_pair`."""
    if al * aw <= 0.0 or bl * bw <= 0.0:
        return 0.0
    dx = bx - ax
    dy = by - ay
    # circumscribed circles apart: no overlap, and no clipping needed (most pairs of a frame)
    reach = 0.5 * (math.sqrt(al * al + aw * aw) + math.sqrt(bl * bl + bw * bw))
    if dx * dx + dy * dy >= reach * reach:
        return 0.0
    subject = scratch[0]
    clipper = scratch[1]
    other = scratch[2]
    _corners(0.0, 0.0, al, aw, ayaw, subject)
    _corners(dx, dy, bl, bw, byaw, clipper)
    n = 4
    for k in range(4):
        j = k + 1 if k < 3 else 0
        n = _clip(subject, n, clipper[k, 0], clipper[k, 1], clipper[j, 0], clipper[j, 1], other)
        if n < 3:
            return 0.0
        subject, other = other, subject
    inter = _area(subject, n)
    return inter if inter > 0.0 else 0.0


@numba.njit(cache=True)
def bev_iou_pair(
    ax: float,
    ay: float,
    al: float,
    aw: float,
    ayaw: float,
    bx: float,
    by: float,
    bl: float,
    bw: float,
    byaw: float,
    scratch: np.ndarray,
) -> float:
    """IoU in [0, 1] of two BEV boxes; scratch: (3, MAX_VERTICES, 2) float64 work space.

    Callable from other numba kernels, which pass one scratch buffer per thread so that the
    hot loop allocates nothing.
    """
    inter = bev_intersection(ax, ay, al, aw, ayaw, bx, by, bl, bw, byaw, scratch)
    if inter <= 0.0:
        return 0.0
    iou = inter / (al * aw + bl * bw - inter)
    return 1.0 if iou > 1.0 else iou


@numba.njit(cache=True)
def iou_3d_pair(a: np.ndarray, b: np.ndarray, scratch: np.ndarray) -> float:
    """3D IoU in [0, 1] of two boxes rotated about z only.

    a, b: (7,) x, y, z (centre), length, width, height, yaw, metres and radians. The shared
    volume is the BEV intersection times the overlap of the two height intervals.
    """
    overlap = min(a[2] + 0.5 * a[5], b[2] + 0.5 * b[5]) - max(a[2] - 0.5 * a[5], b[2] - 0.5 * b[5])
    if overlap <= 0.0:
        return 0.0
    inter = overlap * bev_intersection(
        a[0], a[1], a[3], a[4], a[6], b[0], b[1], b[3], b[4], b[6], scratch
    )
    if inter <= 0.0:
        return 0.0
    iou = inter / (a[3] * a[4] * a[5] + b[3] * b[4] * b[5] - inter)
    return 1.0 if iou > 1.0 else iou


@numba.njit(cache=True)
def _matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros((a.shape[0], b.shape[0]))
    scratch = np.empty((3, MAX_VERTICES, 2))
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            out[i, j] = bev_iou_pair(
                a[i, 0], a[i, 1], a[i, 2], a[i, 3], a[i, 4],
                b[j, 0], b[j, 1], b[j, 2], b[j, 3], b[j, 4],
                scratch,
            )  # fmt: skip
    return out


@numba.njit(cache=True)
def _pairwise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros(a.shape[0])
    scratch = np.empty((3, MAX_VERTICES, 2))
    for i in range(a.shape[0]):
        out[i] = bev_iou_pair(
            a[i, 0], a[i, 1], a[i, 2], a[i, 3], a[i, 4],
            b[i, 0], b[i, 1], b[i, 2], b[i, 3], b[i, 4],
            scratch,
        )  # fmt: skip
    return out


def _bev_array(boxes: np.ndarray, name: str) -> np.ndarray:
    array = np.ascontiguousarray(boxes, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 5:
        raise ValueError(f"{name}: expected (N, 5) boxes {BEV_FIELDS}, got shape {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name}: expected finite values")
    if np.any(array[:, 2:4] < 0):
        raise ValueError(f"{name}: expected length and width >= 0")
    return array


def bev_iou_matrix(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """(N, M) float64 IoU in [0, 1] of every pair of BEV boxes.

    boxes_a: (N, 5), boxes_b: (M, 5), columns (x, y, length, width, yaw): metres and radians,
    both in the same ground-plane frame. A box of zero area has IoU 0 with everything.
    """
    return _matrix(_bev_array(boxes_a, "boxes_a"), _bev_array(boxes_b, "boxes_b"))


def bev_iou_pairwise(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """(N,) float64 IoU of boxes_a[i] with boxes_b[i]; both (N, 5) as in `bev_iou_matrix`."""
    a = _bev_array(boxes_a, "boxes_a")
    b = _bev_array(boxes_b, "boxes_b")
    if a.shape != b.shape:
        raise ValueError(f"bev_iou_pairwise: shapes differ: {a.shape} and {b.shape}")
    return _pairwise(a, b)
