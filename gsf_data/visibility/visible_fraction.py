"""How much of each 3D box the LiDAR and each camera can see, judged from the LiDAR returns.

Samples: each box's faces facing the sensor, on a grid, each weighted by the solid angle it
subtends (`box_samples`), so fractions are fractions of the box's apparent size.

LiDAR: each sample is looked up in the scan's range image (`range_image`) at the cell of the
beam nearest its direction, and classified by that cell's closest return q:

- unknown: the cell has no return (the beam hit nothing, or nothing it could measure);
- hit: q is not clearly closer than the sample (|q| >= |sample| - tolerance), i.e. the beam
  got at least as far as the sample, or q lies on the box itself (inside it, grown by the
  tolerance: the box's own surface seen through a neighbouring beam);
- occluded: q is clearly closer than the sample and not on the box: something is in front.

visible fraction = hit weight / (hit + occluded weight); NaN when no sample is hit or
occluded. tolerance(r) = tolerance + tolerance_per_metre * r, for r the sample's range: range
noise and box annotation slack near the sensor, growing with range for the angular quantisation
of beams at oblique incidence.

Camera: the samples of the faces facing the camera centre; one counts as visible when it
projects inside the image and the camera's sparse LiDAR depth buffer (`camera_depth`) holds no
return clearly closer than it that is not on the box itself (the same test and tolerance as for
the LiDAR, with ranges from the camera centre). visible fraction = visible weight / total
weight of the facing samples, so a box behind the camera or out of its frustum reads 0 and a
box partly out of frame reads its in-frame share. Where the LiDAR saw nothing (sky, beyond its
vertical field of view), nothing is known to occlude, so the sample counts as visible: the
depth buffer can only take visibility away. NaN only for a degenerate box (no facing area).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numba
import numpy as np
import numpy.typing as npt

from gsf_data.geometry.se3 import inverse
from gsf_data.geometry.se3_kernel import transform_point
from gsf_data.store.boxes import Boxes
from gsf_data.store.lidar_scan import LidarScan
from gsf_data.store.sensor_calibration import SensorCalibration
from gsf_data.store.visibility import Visibility
from gsf_data.visibility.box_samples import SamplingGrid, box_arrays, facing_samples, inside_box
from gsf_data.visibility.camera_depth import CameraProjection, DepthGrid, project, sparse_depth
from gsf_data.visibility.defaults import DEFAULT_THRESHOLD
from gsf_data.visibility.range_image import (
    DEFAULT_ELEVATION_STEP,
    RangeImage,
    build_range_image,
    locate,
)


@dataclass(frozen=True)
class VisibilityConfig:
    """Settings of the visibility computation.

    tolerance: metres, and tolerance_per_metre: metres per metre of range, of the range-scaled
    tolerance tolerance + tolerance_per_metre * r within which a return counts as at the
    sample. grid: how the box faces are sampled. elevation_step: radians per row of the
    spherical range image of a scan with neither rings nor a calibration beam table.
    """

    tolerance: float = 0.2
    tolerance_per_metre: float = 0.01
    grid: SamplingGrid = field(default_factory=SamplingGrid)
    elevation_step: float = DEFAULT_ELEVATION_STEP

    def __post_init__(self) -> None:
        if not (self.tolerance >= 0 and self.tolerance_per_metre >= 0):
            raise ValueError(
                "VisibilityConfig: expected tolerance >= 0 m and tolerance_per_metre >= 0, got "
                f"{self.tolerance} and {self.tolerance_per_metre}"
            )


@dataclass(frozen=True, eq=False)
class SensorVisibility:
    """One sensor's view of B boxes: visible_fraction (B,) float32 in [0, 1] (NaN where
    undefined) and num_samples (B,) int32, the samples each fraction is over."""

    visible_fraction: np.ndarray
    num_samples: np.ndarray


def lidar_visibility(
    scan: LidarScan,
    image: RangeImage,
    ego_from_lidar: np.ndarray,
    boxes: Boxes,
    config: VisibilityConfig | None = None,
) -> SensorVisibility:
    """The LiDAR's visible fraction of each box (see the module docstring).

    scan: points in the LiDAR frame; image: its range image; ego_from_lidar: (4, 4); boxes in
    the ego frame. num_samples counts the samples hit or occluded.
    """
    config = config or VisibilityConfig()
    ego_from_lidar = np.ascontiguousarray(ego_from_lidar, np.float64)
    samples = facing_samples(boxes, ego_from_lidar[:3, 3], config.grid)
    centres, half, yaw = box_arrays(boxes)
    hit, occluded, known = _lidar_kernel(
        samples.points,
        samples.weight,
        samples.box,
        len(boxes),
        inverse(ego_from_lidar),
        ego_from_lidar,
        image.range,
        image.point_index,
        image.row_edges,
        image.column_origin,
        image.column_sign,
        image.azimuth_step,
        scan.x,
        scan.y,
        scan.z,
        centres,
        half,
        yaw,
        config.tolerance,
        config.tolerance_per_metre,
    )
    return SensorVisibility(_ratio(hit, hit + occluded), known)


def camera_visibility(
    scan: LidarScan,
    image: RangeImage,
    ego_from_lidar: np.ndarray,
    camera: CameraProjection,
    boxes: Boxes,
    config: VisibilityConfig | None = None,
) -> SensorVisibility:
    """A camera's visible fraction of each box (see the module docstring).

    scan, image, ego_from_lidar: the LiDAR evidence as for `lidar_visibility`; camera: the
    camera's projection; boxes in the ego frame. num_samples counts the samples of the faces
    facing the camera.
    """
    config = config or VisibilityConfig()
    ego_from_lidar = np.ascontiguousarray(ego_from_lidar, np.float64)
    samples = facing_samples(boxes, camera.ego_position, config.grid)
    u, v, r, in_frame = _project_samples(
        samples.points,
        camera.camera_from_ego,
        camera.K,
        camera.distortion,
        camera.width,
        camera.height,
        camera.max_radius,
    )
    grid = DepthGrid.of(camera, image)
    # Only returns closer than some sample (less its tolerance) can occlude it, so the buffer
    # is filled only where a sample might be occluded.
    reach = _reach_map(
        u,
        v,
        r,
        in_frame,
        grid.cell_width,
        grid.cell_height,
        grid.block,
        np.full(grid.block_shape, -np.inf, np.float32),
        config.tolerance,
        config.tolerance_per_metre,
    )
    depth = sparse_depth(
        scan.x, scan.y, scan.z, image, camera.camera_from_ego @ ego_from_lidar, camera, grid, reach
    )
    centres, half, yaw = box_arrays(boxes)
    visible, total, count = _camera_kernel(
        samples.points,
        samples.weight,
        samples.box,
        len(boxes),
        u,
        v,
        r,
        in_frame,
        depth.range,
        depth.point_index,
        depth.cell_width,
        depth.cell_height,
        ego_from_lidar,
        scan.x,
        scan.y,
        scan.z,
        centres,
        half,
        yaw,
        config.tolerance,
        config.tolerance_per_metre,
    )
    return SensorVisibility(_ratio(visible, total), count)


def frame_visibility(
    scan: LidarScan,
    lidar: SensorCalibration,
    cameras: Sequence[SensorCalibration],
    boxes: Boxes,
    config: VisibilityConfig | None = None,
) -> Visibility:
    """Every (box, sensor) row of one frame: the LiDAR's rows, then each camera's in order,
    each in the boxes' order.

    scan: the LiDAR's points (its frame); lidar: its calibration (ego_from_sensor, and beam
    table / azimuth step where known); cameras: the cameras' calibrations; boxes: ego frame.
    """
    config = config or VisibilityConfig()
    image = build_range_image(scan, lidar, elevation_step=config.elevation_step)
    parts = [lidar_visibility(scan, image, lidar.ego_from_sensor, boxes, config)]
    for camera in cameras:
        projection = CameraProjection.of(camera)
        parts.append(
            camera_visibility(scan, image, lidar.ego_from_sensor, projection, boxes, config)
        )
    sensors = [lidar.sensor, *(c.sensor for c in cameras)]
    kinds = ["lidar", *("camera" for _ in cameras)]
    n = len(boxes)
    return Visibility(
        track_id=np.tile(np.asarray(boxes.track_id, dtype=object), len(parts)),
        sensor=np.repeat(np.array(sensors, dtype=object), n),
        kind=np.repeat(np.array(kinds, dtype=object), n),
        visible_fraction=np.concatenate([p.visible_fraction for p in parts]),
        num_samples=np.concatenate([p.num_samples for p in parts]),
    )


def box_visibility(
    visibility: Visibility,
    boxes: Boxes,
    threshold: float = DEFAULT_THRESHOLD,
    cameras: Sequence[str] | None = None,
    lidar: str | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Each box's (visibility, valid) from its per-sensor rows.

    visibility: (B,) float32, the largest visible fraction over the cameras (NaN fractions
    ignored), or the LiDAR's fraction when there are no cameras; NaN when nothing is defined.
    valid: (B,) bool, visibility >= threshold. cameras / lidar: the sensors to use (default:
    every camera in the rows; the only LiDAR in the rows).
    """
    if not 0.0 <= threshold <= 1.0:
        raise ValueError(f"visibility threshold must be in [0, 1], got {threshold}")
    if cameras is None:
        cameras = tuple(
            dict.fromkeys(
                str(s)
                for s, k in zip(visibility.sensor, visibility.kind, strict=True)
                if k == "camera"
            )
        )
    if cameras:
        fractions = visibility.fractions(boxes.track_id, tuple(cameras))
        value = np.fmax.reduce(fractions, axis=1).astype(np.float32)
    else:
        if lidar is None:
            lidars = {
                str(s)
                for s, k in zip(visibility.sensor, visibility.kind, strict=True)
                if k == "lidar"
            }
            if len(lidars) > 1:
                raise ValueError(
                    f"box_visibility: rows of several LiDARs {sorted(lidars)}; name one"
                )
            lidar = next(iter(lidars), None)
        if lidar is None:
            value = np.full(len(boxes), np.nan, np.float32)
        else:
            value = visibility.fractions(boxes.track_id, (lidar,))[:, 0]
    valid = np.nan_to_num(value, nan=-1.0) >= threshold
    return value, valid


# ---------------------------------------------------------------------------------- internals

Float64Array = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]
Int32Array = npt.NDArray[np.int32]


def _ratio(numerator: np.ndarray, denominator: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(
            denominator > 0, numerator / np.where(denominator > 0, denominator, 1), np.nan
        )
    return np.clip(ratio, 0.0, 1.0).astype(np.float32)


@numba.njit(cache=True)
def _project_samples(
    points: Float64Array,
    camera_from_ego: Float64Array,
    K: Float64Array,
    distortion: Float64Array,
    width: int,
    height: int,
    max_radius: float,
) -> tuple[Float64Array, Float64Array, Float64Array, npt.NDArray[np.bool_]]:
    """(S,) image-area u, v (pixels; OpenCV's plus half a pixel, see `project`), distance from
    the camera centre r (metres) and whether each sample projects inside the image."""
    n = points.shape[0]
    u = np.empty(n, np.float64)
    v = np.empty(n, np.float64)
    r = np.empty(n, np.float64)
    in_frame = np.zeros(n, np.bool_)
    C = camera_from_ego
    for k in range(n):
        ex, ey, ez = points[k, 0], points[k, 1], points[k, 2]
        xc, yc, zc = transform_point(C, ex, ey, ez)
        u[k], v[k], ok = project(xc, yc, zc, K, distortion, max_radius)
        r[k] = math.sqrt(xc * xc + yc * yc + zc * zc)
        in_frame[k] = ok and 0.0 <= u[k] < width and 0.0 <= v[k] < height
    return u, v, r, in_frame


@numba.njit(cache=True)
def _reach_map(
    u: Float64Array,
    v: Float64Array,
    r: Float64Array,
    in_frame: npt.NDArray[np.bool_],
    cell_width: float,
    cell_height: float,
    block: int,
    reach: Float32Array,
    tolerance: float,
    per_metre: float,
) -> Float32Array:
    """Per block of depth cells: the farthest a return may be and still occlude a sample
    there (max of r - tolerance(r)), spread to the neighbouring blocks since a return's
    splat may cross a block edge; -inf where no sample is."""
    rows, cols = reach.shape
    for k in range(u.shape[0]):
        if not in_frame[k]:
            continue
        br = min(int(v[k] / cell_height) // block, rows - 1)
        bc = min(int(u[k] / cell_width) // block, cols - 1)
        limit = r[k] - tolerance - per_metre * r[k]
        if limit > reach[br, bc]:
            reach[br, bc] = limit
    spread: Float32Array = reach.copy()
    for i in range(rows):
        for j in range(cols):
            for di in range(max(i - 1, 0), min(i + 2, rows)):
                for dj in range(max(j - 1, 0), min(j + 2, cols)):
                    if reach[di, dj] > spread[i, j]:
                        spread[i, j] = reach[di, dj]
    return spread


@numba.njit(cache=True)
def _lidar_kernel(
    points: Float64Array,
    weight: Float64Array,
    box: Int32Array,
    n_boxes: int,
    lidar_from_ego: Float64Array,
    ego_from_lidar: Float64Array,
    ranges: Float32Array,
    point_index: Int32Array,
    edges: Float64Array,
    origin: float,
    sign: int,
    step: float,
    sx: Float32Array,
    sy: Float32Array,
    sz: Float32Array,
    centres: Float64Array,
    half: Float64Array,
    yaw: Float64Array,
    tolerance: float,
    tolerance_per_metre: float,
) -> tuple[Float64Array, Float64Array, Int32Array]:
    """Per box: hit weight, occluded weight, and the count of samples hit or occluded."""
    hit = np.zeros(n_boxes, np.float64)
    occluded = np.zeros(n_boxes, np.float64)
    known = np.zeros(n_boxes, np.int32)
    width = ranges.shape[1]
    T, E = lidar_from_ego, ego_from_lidar
    for k in range(points.shape[0]):
        ex, ey, ez = points[k, 0], points[k, 1], points[k, 2]
        x, y, z = transform_point(T, ex, ey, ez)
        row, col = locate(x, y, z, edges, origin, sign, step, width)
        if row < 0:
            continue
        q = point_index[row, col]
        if q < 0:
            continue
        b = box[k]
        r = math.sqrt(x * x + y * y + z * z)
        tol = tolerance + tolerance_per_metre * r
        seen = ranges[row, col] >= r - tol
        if not seen:
            qx, qy, qz = transform_point(E, sx[q], sy[q], sz[q])
            seen = inside_box(
                qx, qy, qz, centres[b], half[b], math.cos(yaw[b]), math.sin(yaw[b]), tol
            )
        known[b] += 1
        if seen:
            hit[b] += weight[k]
        else:
            occluded[b] += weight[k]
    return hit, occluded, known


@numba.njit(cache=True)
def _camera_kernel(
    points: Float64Array,
    weight: Float64Array,
    box: Int32Array,
    n_boxes: int,
    u: Float64Array,
    v: Float64Array,
    r: Float64Array,
    in_frame: npt.NDArray[np.bool_],
    depth: Float32Array,
    depth_index: Int32Array,
    cell_width: float,
    cell_height: float,
    ego_from_lidar: Float64Array,
    sx: Float32Array,
    sy: Float32Array,
    sz: Float32Array,
    centres: Float64Array,
    half: Float64Array,
    yaw: Float64Array,
    tolerance: float,
    tolerance_per_metre: float,
) -> tuple[Float64Array, Float64Array, Int32Array]:
    """Per box: visible weight, total weight and count of the facing samples."""
    visible = np.zeros(n_boxes, np.float64)
    total = np.zeros(n_boxes, np.float64)
    count = np.zeros(n_boxes, np.int32)
    E = ego_from_lidar
    rows, cols = depth.shape
    for k in range(points.shape[0]):
        b = box[k]
        total[b] += weight[k]
        count[b] += 1
        if not in_frame[k]:
            continue
        tol = tolerance + tolerance_per_metre * r[k]
        row = min(int(v[k] / cell_height), rows - 1)
        col = min(int(u[k] / cell_width), cols - 1)
        if depth[row, col] < r[k] - tol:
            q = depth_index[row, col]
            qx, qy, qz = transform_point(E, sx[q], sy[q], sz[q])
            cos_yaw, sin_yaw = math.cos(yaw[b]), math.sin(yaw[b])
            if not inside_box(qx, qy, qz, centres[b], half[b], cos_yaw, sin_yaw, tol):
                continue
        visible[b] += weight[k]
    return visible, total, count
