"""LiDAR returns seen from a camera: a sparse depth buffer of the closest return per image cell.

Each return is projected into the camera (OpenCV frame, pinhole with optional plumb_bob
distortion) and splatted over the image area its beam covers: half the LiDAR's azimuth step
either side horizontally and half its row spacing vertically, converted to pixels at the
point's place in the image. So a surface the LiDAR sampled continuously covers the buffer
continuously, without bleeding more than half a beam spacing past its edges. The buffer's cells
are half the beam spacing, not pixels: with pixels coarser than the beams, a pixel's closest
return would often be the ground just in front of a distant object. Each cell keeps the
distance from the camera centre of the closest return and that return's index.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from gsf_data.geometry.projection import pixel_rays
from gsf_data.geometry.se3 import inverse
from gsf_data.store.sensor_calibration import SensorCalibration
from gsf_data.visibility.range_image import RangeImage

# Points and samples closer to the camera plane than this (metres, along the optical axis)
# are treated as behind the camera.
MIN_DEPTH = 0.05
# Splats are clipped to this many cells per axis so a point grazing the camera cannot stall.
_MAX_SPLAT_CELLS = 64
# Cells per buffer at most (a very fine LiDAR seen by a very wide camera gets coarser cells).
_MAX_CELLS = 1 << 22
_DISTORTION_MODELS = ("none", "plumb_bob")


@dataclass(frozen=True, eq=False)
class ImagePoints:
    """N points seen by a camera: uv (N, 2) float64 image-area pixels (pixel (i, j) covers u in
    [i, i + 1), v in [j, j + 1): OpenCV's coordinates plus half a pixel), depth (N,) metres
    along the optical axis, projected (N,) bool in front of the camera and within the radius
    where the distortion is trusted (uv is meaningless elsewhere), visible (N,) bool projected
    and inside [0, W) x [0, H)."""

    uv: np.ndarray
    depth: np.ndarray
    projected: np.ndarray
    visible: np.ndarray


@dataclass(frozen=True, eq=False)
class CameraProjection:
    """A camera's projection, checked once per log.

    camera_from_ego: (4, 4) float64; K: (3, 3) pixels; distortion: (5,) float64 plumb_bob
    (k1, k2, p1, p2, k3), zeros for "none"; width, height: pixels; max_radius: the largest
    normalised image radius (x/z, y/z) projected at all, past which the distortion polynomial
    is no longer trusted.
    """

    name: str
    camera_from_ego: np.ndarray
    K: np.ndarray
    distortion: np.ndarray
    width: int
    height: int
    max_radius: float

    def project_ego(self, points_ego: np.ndarray) -> ImagePoints:
        """Where (N, 3) ego-frame points land in the image, distortion included (`project`).

        The renderings and notebooks draw through this, so their overlays sit where the
        visibility job and scoring put the points.
        """
        points = np.asarray(points_ego, np.float64).reshape(-1, 3)
        camera = points @ self.camera_from_ego[:3, :3].T + self.camera_from_ego[:3, 3]
        uv = np.zeros((len(points), 2))
        projected = _project_all(camera, self.K, self.distortion, self.max_radius, uv)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < self.width) & (uv[:, 1] >= 0)
        inside &= uv[:, 1] < self.height
        return ImagePoints(uv, camera[:, 2].copy(), projected, projected & inside)

    @property
    def ego_position(self) -> np.ndarray:
        """(3,) camera centre in the ego frame, metres."""
        return inverse(self.camera_from_ego)[:3, 3]

    @staticmethod
    def of(calibration: SensorCalibration) -> CameraProjection:
        """The projection of a camera calibration; ValueError naming the camera and field when
        it lacks intrinsics or uses an unsupported distortion model."""
        where = f"calibration of camera {calibration.sensor!r}"
        if calibration.kind != "camera":
            raise ValueError(f"{where}: kind is {calibration.kind!r}; expected 'camera'")
        if calibration.K is None or calibration.width is None or calibration.height is None:
            raise ValueError(f"{where}: K, width and height are required; got null")
        model = calibration.distortion_model or "none"
        coefficients = np.zeros(5)
        given = np.zeros(0) if calibration.distortion is None else calibration.distortion
        if model not in _DISTORTION_MODELS:
            raise ValueError(
                f"{where}: distortion_model {model!r} is not supported; expected one of "
                f"{_DISTORTION_MODELS}"
            )
        if model == "plumb_bob":
            if len(given) not in (4, 5):
                raise ValueError(
                    f"{where}: plumb_bob distortion needs 4 or 5 coefficients (k1, k2, p1, p2"
                    f"[, k3]); got {len(given)}"
                )
            coefficients[: len(given)] = given
        K = np.asarray(calibration.K, np.float64)
        w, h = calibration.width, calibration.height
        normalised = pixel_rays(np.array([[0, 0], [w, 0], [0, h], [w, h]], np.float64), K)
        radius = float(np.max(np.hypot(normalised[:, 0], normalised[:, 1])))
        return CameraProjection(
            name=calibration.sensor,
            camera_from_ego=inverse(calibration.ego_from_sensor),
            K=K,
            distortion=coefficients,
            width=calibration.width,
            height=calibration.height,
            max_radius=1.5 * radius,
        )


@dataclass(frozen=True, eq=False)
class SparseDepth:
    """The LiDAR's closest returns in one camera's image.

    range: (Hc, Wc) float32 metres from the camera centre, inf where no return covers the
    cell; point_index: (Hc, Wc) int32 index into the scan, -1 where none; cell_width,
    cell_height: pixels per cell (fractions of a pixel for fine LiDARs); an image point at
    OpenCV pixel (u, v) lies in cell (floor((v + 0.5) / cell_height),
    floor((u + 0.5) / cell_width)): the cells tile the image area [-0.5, W - 0.5).
    """

    range: np.ndarray
    point_index: np.ndarray
    cell_width: float
    cell_height: float


@dataclass(frozen=True)
class DepthGrid:
    """The cell layout of a camera's depth buffer: cell_width x cell_height pixels (fractions
    of a pixel for fine LiDARs), `shape` (rows, columns) cells covering the image, and blocks
    of `block` x `block` cells for the reach map (`sparse_depth`)."""

    cell_width: float
    cell_height: float
    shape: tuple[int, int]
    block: int = 16

    @property
    def block_shape(self) -> tuple[int, int]:
        return (-(-self.shape[0] // self.block), -(-self.shape[1] // self.block))

    @staticmethod
    def of(camera: CameraProjection, image: RangeImage) -> DepthGrid:
        """Cells of half the LiDAR's azimuth step by half its finest row spacing, in pixels at
        the image centre."""
        half_rows = image.row_half_spacing
        cell_width = float(0.5 * image.azimuth_step * camera.K[0, 0])
        cell_height = float(np.min(half_rows) * camera.K[1, 1]) if len(half_rows) else cell_width
        scale = math.sqrt(camera.width * camera.height / (cell_width * cell_height) / _MAX_CELLS)
        if scale > 1:
            cell_width, cell_height = cell_width * scale, cell_height * scale
        shape = (math.ceil(camera.height / cell_height), math.ceil(camera.width / cell_width))
        return DepthGrid(cell_width, cell_height, shape)


@dataclass(frozen=True)
class ColumnWindow:
    """The range-image columns a camera can see: `count` columns from `start` on (mod the
    image width), for returns at least `near_range` metres from the LiDAR; nearer returns are
    checked wherever they are, since parallax can bring them into view from any azimuth."""

    start: int
    count: int
    near_range: float

    @staticmethod
    def of(
        camera: CameraProjection, image: RangeImage, camera_from_lidar: np.ndarray
    ) -> ColumnWindow:
        """The window of the cone of directions the camera projects at all (half-angle
        atan(max_radius) about its optical axis), widened for the camera's offset b from the
        LiDAR: returns beyond near_range = 10 b appear within asin(0.1) of their LiDAR
        azimuth."""
        width = image.range.shape[1]
        lidar_from_camera = inverse(camera_from_lidar)
        axis = lidar_from_camera[:3, 2]
        offset = float(np.linalg.norm(lidar_from_camera[:3, 3]))
        near_range = 10.0 * offset
        half_angle = math.atan(camera.max_radius) + (math.asin(0.1) if offset > 0 else 0.0)
        axis_elevation = math.asin(
            max(-1.0, min(1.0, float(axis[2]) / float(np.linalg.norm(axis))))
        )
        if abs(axis_elevation) + half_angle >= math.pi / 2 - 1e-6:
            return ColumnWindow(0, width, near_range)  # the cone holds a pole: every azimuth
        # the widest azimuth spread of directions within half_angle of the axis
        spread = math.asin(min(1.0, math.sin(half_angle) / math.cos(axis_elevation)))
        count = min(width, math.ceil(2 * spread / image.azimuth_step) + 2)
        centre = math.atan2(float(axis[1]), float(axis[0]))
        low = centre - image.column_sign * spread
        first = math.floor(image.column_sign * (low - image.column_origin) / image.azimuth_step)
        return ColumnWindow(first % width, count, near_range)


def sparse_depth(
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    image: RangeImage,
    camera_from_lidar: np.ndarray,
    camera: CameraProjection,
    grid: DepthGrid | None = None,
    reach: np.ndarray | None = None,
) -> SparseDepth:
    """The depth buffer of scan points (x, y, z: (N,) metres, LiDAR frame) in `camera`.

    Only each range-image cell's closest return is splatted (the farther ones of a cell lie
    behind it). image: the scan's range image (its beam spacing sizes the splats, its columns
    bound the search to the camera's field of view); camera_from_lidar: (4, 4). grid: the
    buffer's cells (default `DepthGrid.of`). reach: grid.block_shape float32 metres; a return
    is left out where its distance from the camera exceeds its block's reach (it cannot
    occlude anything there), so only the returns in front of something being judged are
    splatted. None splats all.
    """
    grid = grid or DepthGrid.of(camera, image)
    if reach is None:
        reach = np.full(grid.block_shape, np.inf, np.float32)
    elif reach.shape != grid.block_shape:
        raise ValueError(
            f"sparse_depth: reach has shape {reach.shape}; expected {grid.block_shape}"
        )
    camera_from_lidar = np.ascontiguousarray(camera_from_lidar, np.float64)
    window = ColumnWindow.of(camera, image, camera_from_lidar)
    max_reach = float(np.max(reach)) if reach.size else -np.inf
    depth = np.full(grid.shape, np.inf, np.float32)
    index = np.full(grid.shape, -1, np.int32)
    if max_reach > 0:
        _splat(
            np.asarray(x, np.float32),
            np.asarray(y, np.float32),
            np.asarray(z, np.float32),
            image.range,
            image.point_index,
            image.row_half_spacing,
            0.5 * image.azimuth_step,
            window.start,
            window.count,
            window.near_range,
            # a return's LiDAR range and camera distance differ by at most the camera offset
            max_reach + float(np.linalg.norm(inverse(camera_from_lidar)[:3, 3])),
            camera_from_lidar,
            camera.K,
            camera.distortion,
            camera.max_radius,
            grid.cell_width,
            grid.cell_height,
            grid.block,
            reach,
            depth,
            index,
        )
    return SparseDepth(depth, index, grid.cell_width, grid.cell_height)


@numba.njit(cache=True, inline="always")
def project(
    xc: float,
    yc: float,
    zc: float,
    K: npt.NDArray[np.float64],
    distortion: npt.NDArray[np.float64],
    max_radius: float,
) -> tuple[float, float, bool]:
    """Image-area position (u, v) of camera-frame point (xc, yc, zc), and whether it projects
    at all (in front of the camera and within the trusted radius).

    The per-point, distortion-aware counterpart of `gsf_data.geometry.projection` for the
    numba loops here and in `visible_fraction` (a vectorised call per point would allocate).

    K follows OpenCV's convention (pixel centres at integers, so the image spans
    [-0.5, W - 0.5)); (u, v) are shifted by half a pixel from it, so that the image area is
    [0, W) x [0, H) and pixel or cell indices are plain floors."""
    if zc < MIN_DEPTH:
        return 0.0, 0.0, False
    a, b = xc / zc, yc / zc
    r2 = a * a + b * b
    if r2 > max_radius * max_radius:
        return 0.0, 0.0, False
    k1, k2, p1, p2, k3 = distortion[0], distortion[1], distortion[2], distortion[3], distortion[4]
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    ad = a * radial + 2.0 * p1 * a * b + p2 * (r2 + 2.0 * a * a)
    bd = b * radial + p1 * (r2 + 2.0 * b * b) + 2.0 * p2 * a * b
    u = K[0, 0] * ad + K[0, 1] * bd + K[0, 2] + 0.5
    v = K[1, 1] * bd + K[1, 2] + 0.5
    return u, v, True


@numba.njit(cache=True)
def _project_all(
    camera: npt.NDArray[np.float64],
    K: npt.NDArray[np.float64],
    distortion: npt.NDArray[np.float64],
    max_radius: float,
    uv: npt.NDArray[np.float64],
) -> npt.NDArray[np.bool_]:
    """`project` for (N, 3) camera-frame points: uv (N, 2) filled, (N,) bool returned."""
    ok = np.zeros(len(camera), dtype=np.bool_)
    for i in range(len(camera)):
        u, v, hit = project(camera[i, 0], camera[i, 1], camera[i, 2], K, distortion, max_radius)
        uv[i, 0] = u
        uv[i, 1] = v
        ok[i] = hit
    return ok


@numba.njit(cache=True)
def _splat(
    x: npt.NDArray[np.float32],
    y: npt.NDArray[np.float32],
    z: npt.NDArray[np.float32],
    ranges: npt.NDArray[np.float32],
    point_index: npt.NDArray[np.int32],
    half_rows: npt.NDArray[np.float64],
    half_azimuth: float,
    start: int,
    count: int,
    near_range: float,
    max_range: float,
    R: npt.NDArray[np.float64],
    K: npt.NDArray[np.float64],
    distortion: npt.NDArray[np.float64],
    max_radius: float,
    cell_width: float,
    cell_height: float,
    block: int,
    reach: npt.NDArray[np.float32],
    depth: npt.NDArray[np.float32],
    index: npt.NDArray[np.int32],
) -> None:
    """Splat each cell's closest return over the buffer cells its beam covers, keeping the
    closest return per buffer cell. R: camera_from_lidar."""
    rows, width = ranges.shape
    rows_c, cols_c = depth.shape
    # column by column: spinning sensors store their points that way, so x, y, z are read
    # nearly in order
    for col in range(width):
        limit = max_range if (col - start) % width < count else min(near_range, max_range)
        for row in range(rows):
            if not ranges[row, col] <= limit:
                continue
            i = point_index[row, col]
            px, py, pz = x[i], y[i], z[i]
            # se3.transform_point inlined: depth first, so points behind skip the rest
            zc = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + R[2, 3]
            if zc < MIN_DEPTH:
                continue
            xc = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + R[0, 3]
            yc = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + R[1, 3]
            u, v, ok = project(xc, yc, zc, K, distortion, max_radius)
            if not ok:
                continue
            cu, cv = math.floor(u / cell_width), math.floor(v / cell_height)
            if cu < 0 or cv < 0 or cu >= cols_c or cv >= rows_c:
                # the centre is off the image; a splat reaching in from outside only matters
                # at the border, where a quarter-spacing sliver is not worth a second test
                continue
            r = math.sqrt(xc * xc + yc * yc + zc * zc)
            if r > reach[cv // block, cu // block]:
                continue
            a, b = xc / zc, yc / zc
            # angle -> pixels at this place in the image: d(f tan t)/dt = f (1 + tan^2 t)
            hu = half_azimuth * K[0, 0] * (1.0 + a * a)
            hv = half_rows[row] * K[1, 1] * (1.0 + b * b)
            c0 = max(math.floor((u - hu) / cell_width), 0)
            r0 = max(math.floor((v - hv) / cell_height), 0)
            c1 = min(math.floor((u + hu) / cell_width), cols_c - 1, c0 + _MAX_SPLAT_CELLS)
            r1 = min(math.floor((v + hv) / cell_height), rows_c - 1, r0 + _MAX_SPLAT_CELLS)
            rf = np.float32(r)
            for rr in range(r0, r1 + 1):
                for cc in range(c0, c1 + 1):
                    if rf < depth[rr, cc]:
                        depth[rr, cc] = rf
                        index[rr, cc] = i
