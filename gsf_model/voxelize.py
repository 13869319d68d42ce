"""Hard voxelization of point clouds on a CartesianSpace lattice (numba).

Voxels are numbered in order of their first point in the input, and the points of a voxel
keep their input order, so the result is a pure function of the input. A voxel keeps at most
`max_points_per_voxel` points (the first ones) and at most `max_voxels` voxels are made (the
first ones met); every point in a kept voxel is still mapped to it in `point_voxel`, for
dynamic (scatter) voxelization.

A point is in cell (k, i, j) when, in float32 arithmetic, floor((x - range_min.x) /
resolution.x) = i (likewise j for y, k for z; range_min and resolution rounded to float32) and
every index is inside the lattice. This exact arithmetic, which spconv's PointToVoxel also
uses, is the contract a reference implementation must follow, so that a point within rounding
of a cell face lands on the same side in every implementation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from gsf_model.space import CartesianSpace


@dataclass(frozen=True, eq=False)
class Voxels:
    """Hard-voxelized points of one cloud.

    features: (V, P, F) float32 point features (the input columns) per voxel, zero-padded past
    points_per_voxel. coordinates: (V, 3) int32 (z, x, y) cell indices. points_per_voxel: (V,)
    int32 in [1, P]. point_voxel: (N,) int32 voxel of every input point, -1 when the point is
    outside the lattice or its voxel was not kept (max_voxels).
    """

    features: np.ndarray
    coordinates: np.ndarray
    points_per_voxel: np.ndarray
    point_voxel: np.ndarray

    def __len__(self) -> int:
        return len(self.coordinates)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cells(
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    lo: np.ndarray,
    res: np.ndarray,
    nz: int,
    nx: int,
    ny: int,
    cell: np.ndarray,
) -> None:
    """cell[i]: linear (z * X + x) * Y + y cell of point i, or -1 outside (NaN included).

    Branch-free over contiguous columns so that LLVM vectorizes the divisions; the same loop
    over (N, F) rows stays scalar and takes 6x longer.
    """
    lo0, lo1, lo2 = lo[0], lo[1], lo[2]
    r0, r1, r2 = res[0], res[1], res[2]
    for i in range(x.shape[0]):
        fx = (x[i] - lo0) / r0
        fy = (y[i] - lo1) / r1
        fz = (z[i] - lo2) / r2
        inside = (fx >= 0) & (fx < nx) & (fy >= 0) & (fy < ny) & (fz >= 0) & (fz < nz)
        linear = (np.int32(fz) * nx + np.int32(fx)) * ny + np.int32(fy)
        cell[i] = linear if inside else -1


# error_model="numpy": no Python zero-division checks in the integer div/mod below
@numba.njit(cache=True, nogil=True, error_model="numpy")
def _assign(
    columns: np.ndarray,
    cell: np.ndarray,
    nx: int,
    ny: int,
    table: np.ndarray,
    features: np.ndarray,
    coordinates: np.ndarray,
    counts: np.ndarray,
    written: np.ndarray,
    point_voxel: np.ndarray,
) -> int:
    """Voxel ids in first-appearance order, point slots, features; returns the voxel count."""
    max_voxels, max_points, num_features = features.shape
    num_voxels = 0
    for i in range(cell.shape[0]):
        c = cell[i]
        if c < 0:
            point_voxel[i] = -1
            continue
        v = table[c]
        if v < 0:
            if num_voxels >= max_voxels:
                point_voxel[i] = -1
                continue
            v = num_voxels
            num_voxels += 1
            table[c] = v
            counts[v] = 0
            coordinates[v, 0] = c // (nx * ny)
            coordinates[v, 1] = (c // ny) % nx
            coordinates[v, 2] = c % ny
        point_voxel[i] = v
        k = counts[v]
        if k < max_points:
            if num_features == 4:  # the common x, y, z, intensity: unrolled stores
                features[v, k, 0] = columns[0, i]
                features[v, k, 1] = columns[1, i]
                features[v, k, 2] = columns[2, i]
                features[v, k, 3] = columns[3, i]
            else:
                for f in range(num_features):
                    features[v, k, f] = columns[f, i]
            counts[v] = k + 1
    for v in range(num_voxels):
        # slots past `written` are still zero from before, so only stale ones are cleared
        for k in range(counts[v], written[v]):
            for f in range(num_features):
                features[v, k, f] = 0.0
        written[v] = counts[v]
        # leave the table all -1 for the next call, touching only what this call set
        table[(coordinates[v, 0] * nx + coordinates[v, 1]) * ny + coordinates[v, 2]] = -1
    return num_voxels


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _voxelize_columns(
    columns: np.ndarray,
    lo: np.ndarray,
    res: np.ndarray,
    nz: int,
    nx: int,
    ny: int,
    table: np.ndarray,
    features: np.ndarray,
    coordinates: np.ndarray,
    counts: np.ndarray,
    written: np.ndarray,
    cell: np.ndarray,
    point_voxel: np.ndarray,
) -> int:
    # one compiled entry point: a numba call costs microseconds of argument checks
    _cells(columns[0], columns[1], columns[2], lo, res, nz, nx, ny, cell)
    return _assign(
        columns, cell, nx, ny, table, features, coordinates, counts, written, point_voxel
    )


class Voxelizer:
    """Reusable hard voxelizer for one Space and caps (like a preallocated kernel plan).

    The cell lookup table and output buffers are allocated once and reused, so a call touches
    only memory proportional to its points and voxels: the buffer remembers how many slots of
    each voxel hold stale points, and only those are cleared to keep the zero padding.
    Not thread-safe; pickling drops the buffers (they are rebuilt on first use), so a
    Voxelizer can go to DataLoader workers.
    """

    def __init__(
        self,
        space: CartesianSpace,
        max_points_per_voxel: int,
        max_voxels: int,
        num_features: int = 4,
    ) -> None:
        if max_points_per_voxel < 1 or max_voxels < 1 or num_features < 3:
            raise ValueError(
                "Voxelizer: expected max_points_per_voxel >= 1, max_voxels >= 1 and "
                f"num_features >= 3 (x, y, z first), got {max_points_per_voxel}, {max_voxels}, "
                f"{num_features}"
            )
        self.space = space
        self.max_points_per_voxel = int(max_points_per_voxel)
        self.max_voxels = int(max_voxels)
        self.num_features = int(num_features)
        self._lo = np.asarray(space.range_min, dtype=np.float32)
        self._res = np.asarray(space.resolution, dtype=np.float32)
        self._buffers: tuple[np.ndarray, ...] | None = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_buffers"] = None
        return state

    def _ensure_buffers(self) -> tuple[np.ndarray, ...]:
        if self._buffers is None:
            nz, nx, ny = self.space.shape
            self._buffers = (
                np.full(nz * nx * ny, -1, dtype=np.int32),
                np.zeros(
                    (self.max_voxels, self.max_points_per_voxel, self.num_features), np.float32
                ),
                np.zeros((self.max_voxels, 3), dtype=np.int32),
                np.zeros(self.max_voxels, dtype=np.int32),
                np.zeros(self.max_voxels, dtype=np.int32),
            )
        return self._buffers

    def __call__(self, points: np.ndarray, copy: bool = True) -> Voxels:
        """Voxelize (N, F) points (x, y, z in metres in the Space's frame, then other features).

        copy=False returns views into the reused buffers, valid until the next call.
        """
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] != self.num_features:
            raise ValueError(
                f"Voxelizer: expected (N, {self.num_features}) points, got {points.shape}"
            )
        return self.voxelize_columns(np.ascontiguousarray(points.T, dtype=np.float32), copy)

    def voxelize_columns(self, columns: np.ndarray, copy: bool = True) -> Voxels:
        """Voxelize points given as (F, N) columns (x, y, z, then other features), the layout
        a LidarScan already has; faster than (N, F) rows, which need a transpose."""
        columns = np.asarray(columns)
        if columns.ndim != 2 or columns.shape[0] != self.num_features:
            raise ValueError(
                f"Voxelizer: expected ({self.num_features}, N) columns, got {columns.shape}"
            )
        columns = np.ascontiguousarray(columns, dtype=np.float32)
        table, features, coordinates, counts, written = self._ensure_buffers()
        n = columns.shape[1]
        cell = np.empty(n, dtype=np.int32)
        point_voxel = np.empty(n, dtype=np.int32)
        nz, nx, ny = self.space.shape
        v = _voxelize_columns(
            columns,
            self._lo,
            self._res,
            nz,
            nx,
            ny,
            table,
            features,
            coordinates,
            counts,
            written,
            cell,
            point_voxel,
        )
        out = (features[:v], coordinates[:v], counts[:v])
        if copy:
            out = tuple(a.copy() for a in out)
        return Voxels(*out, point_voxel=point_voxel)


def voxelize(
    points: np.ndarray, space: CartesianSpace, max_points_per_voxel: int, max_voxels: int
) -> Voxels:
    """One-off hard voxelization of (N, F) points; see Voxelizer to reuse buffers."""
    points = np.asarray(points)
    if points.ndim != 2:
        raise ValueError(f"voxelize: expected (N, F) points, got shape {points.shape}")
    return Voxelizer(space, max_points_per_voxel, max_voxels, points.shape[1])(points)
