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

from gsf_model.primitives.space import CartesianSpace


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


# Every kernel indexes with unsigned integers where the index is known to be >= 0: numba
# wraps negative signed indices around (a compare and a select per access), which in the
# per-point loop below costs more than the work itself.
_U = np.uint64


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
    """cell[i]: linear (z * X + x) * Y + y cell of point i, or the sentinel Z * X * Y when the
    point is outside the lattice (NaN included).

    Branch-free over contiguous columns so that LLVM vectorizes the divisions; the same loop
    over (N, F) rows stays scalar and takes 6x longer.
    """
    lo0, lo1, lo2 = lo[0], lo[1], lo[2]
    r0, r1, r2 = res[0], res[1], res[2]
    outside = nz * nx * ny
    for i in range(x.shape[0]):
        fx = (x[i] - lo0) / r0
        fy = (y[i] - lo1) / r1
        fz = (z[i] - lo2) / r2
        inside = (fx >= 0) & (fx < nx) & (fy >= 0) & (fy < ny) & (fz >= 0) & (fz < nz)
        linear = (np.int32(fz) * nx + np.int32(fx)) * ny + np.int32(fy)
        cell[i] = linear if inside else outside


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _assign(
    columns: np.ndarray,
    cell: np.ndarray,
    max_points: int,
    table: np.ndarray,
    flat: np.ndarray,
    voxel_cell: np.ndarray,
    counts: np.ndarray,
    point_voxel: np.ndarray,
) -> int:
    """Voxel ids in first-appearance order, point slots and feature stores; returns the
    number of voxels made.

    Branch-free: which points start a voxel, overflow a full one or fall outside follows no
    pattern a branch predictor can learn, and the mispredictions cost more than doing every
    store unconditionally. So the lattice has a sentinel cell (outside points) that maps to a
    trash voxel (index max_voxels, one past the last real one), a new cell met once
    max_voxels exist maps to the trash voxel too, and a point that finds its voxel full
    writes its features to the trash voxel's first slot. The trash voxel's slots are never
    returned.
    """
    num_features = columns.shape[0]
    trash = voxel_cell.shape[0] - 1
    trash_slot = trash * max_points
    num_voxels = 0
    for i in range(cell.shape[0]):
        c = _U(cell[i])
        t = table[c]
        new = t < 0
        v = num_voxels if new else t  # == trash when new and max_voxels are made
        kept = v != trash
        num_voxels += new & kept
        # a capped new cell stays -1 (so the end-of-call reset need not know it)
        table[c] = v if kept else t
        voxel_cell[_U(v)] = c  # the same value again for an existing voxel
        # counts[v] is stale for a new voxel: masked off (t >> 31 is all ones when t < 0),
        # not selected, as LLVM turns the select into a branch around the load
        k = counts[_U(v)] & ~(t >> 31)
        room = k < max_points
        counts[_U(v)] = k + room
        point_voxel[i] = v if kept else -1
        slot = _U(v * max_points + k if room else trash_slot)
        if num_features == 4:  # the common x, y, z, intensity: unrolled stores
            d = slot * _U(4)
            flat[d] = columns[0, i]
            flat[d + _U(1)] = columns[1, i]
            flat[d + _U(2)] = columns[2, i]
            flat[d + _U(3)] = columns[3, i]
        else:
            d = slot * _U(num_features)
            for f in range(num_features):
                flat[d + _U(f)] = columns[f, i]
    return num_voxels


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _finish(
    num_voxels: int,
    max_points: int,
    num_features: int,
    nx: int,
    ny: int,
    table: np.ndarray,
    flat: np.ndarray,
    voxel_cell: np.ndarray,
    counts: np.ndarray,
    written: np.ndarray,
    coordinates: np.ndarray,
) -> None:
    """Per made voxel: its (z, x, y) coordinates, zeroed stale slots, and its table entry
    reset to -1 for the next call (touching only what this call set)."""
    # unsigned 32-bit division: signed 64-bit // and % (with their floor fix-ups) made this
    # loop cost a tenth of the whole call
    nxy = np.uint32(nx * ny)
    uny = np.uint32(ny)
    for v in range(num_voxels):
        c = np.uint32(voxel_cell[v])
        z = c // nxy
        xy = c - z * nxy
        x = xy // uny
        coordinates[v, 0] = z
        coordinates[v, 1] = x
        coordinates[v, 2] = xy - x * uny
        table[_U(c)] = -1
        # slots past `written` are still zero from before, so only stale ones are cleared
        k = counts[v]
        base = v * max_points
        for j in range((base + k) * num_features, (base + written[v]) * num_features):
            flat[_U(j)] = 0.0
        written[v] = k


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _voxelize_columns(
    columns: np.ndarray,
    lo: np.ndarray,
    res: np.ndarray,
    nz: int,
    nx: int,
    ny: int,
    max_points: int,
    table: np.ndarray,
    flat: np.ndarray,
    voxel_cell: np.ndarray,
    counts: np.ndarray,
    written: np.ndarray,
    coordinates: np.ndarray,
    cell: np.ndarray,
    point_voxel: np.ndarray,
) -> int:
    # one compiled entry point: a numba call costs microseconds of argument checks
    _cells(columns[0], columns[1], columns[2], lo, res, nz, nx, ny, cell)
    v = _assign(columns, cell, max_points, table, flat, voxel_cell, counts, point_voxel)
    _finish(
        v,
        max_points,
        columns.shape[0],
        nx,
        ny,
        table,
        flat,
        voxel_cell,
        counts,
        written,
        coordinates,
    )
    return v


@dataclass
class _Buffers:
    """A Voxelizer's reused memory; V = max_voxels, P = max_points_per_voxel, F features, and
    index V of the per-voxel arrays is the trash voxel (see _assign).

    table: (Z * X * Y + 1,) int32 voxel of each cell, -1 between calls; the last entry is the
    outside sentinel and holds V for good. flat: ((V + 1) * P * F,) float32 features, of which
    the first V * P * F are returned as (V, P, F). voxel_cell: (V + 1,) int32 linear cell of
    each voxel made. counts: (V + 1,) int32 points stored per voxel. written: (V,) int32 slots
    of each voxel that may hold non-zero features. coordinates: (V, 3) int32. cell: (capacity,)
    int32 per-point scratch, grown on demand.
    """

    table: np.ndarray
    flat: np.ndarray
    voxel_cell: np.ndarray
    counts: np.ndarray
    written: np.ndarray
    coordinates: np.ndarray
    cell: np.ndarray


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
        nz, nx, ny = space.shape
        if nz * nx * ny >= 2**31 - 1 or max_voxels >= 2**31 - 1:
            raise ValueError(
                f"Voxelizer: lattice {space.shape} or max_voxels {max_voxels} too large for "
                "int32 cell and voxel ids"
            )
        self.space = space
        self.max_points_per_voxel = int(max_points_per_voxel)
        self.max_voxels = int(max_voxels)
        self.num_features = int(num_features)
        self._lo = np.asarray(space.range_min, dtype=np.float32)
        self._res = np.asarray(space.resolution, dtype=np.float32)
        self._buffers: _Buffers | None = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_buffers"] = None
        return state

    def _ensure_buffers(self, num_points: int) -> _Buffers:
        b = self._buffers
        if b is None:
            nz, nx, ny = self.space.shape
            v, p, f = self.max_voxels, self.max_points_per_voxel, self.num_features
            table = np.full(nz * nx * ny + 1, -1, dtype=np.int32)
            table[-1] = v
            b = self._buffers = _Buffers(
                table=table,
                flat=np.zeros((v + 1) * p * f, np.float32),
                voxel_cell=np.zeros(v + 1, np.int32),
                counts=np.zeros(v + 1, np.int32),
                written=np.zeros(v, np.int32),
                coordinates=np.zeros((v, 3), np.int32),
                cell=np.empty(0, np.int32),
            )
        if len(b.cell) < num_points:
            b.cell = np.empty(max(num_points, 2 * len(b.cell)), np.int32)
        return b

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
        a LidarScan already has; faster than (N, F) rows, which need a transpose.

        copy=False returns views into the reused buffers (point_voxel is always new).
        """
        columns = np.asarray(columns)
        if columns.ndim != 2 or columns.shape[0] != self.num_features:
            raise ValueError(
                f"Voxelizer: expected ({self.num_features}, N) columns, got {columns.shape}"
            )
        columns = np.ascontiguousarray(columns, dtype=np.float32)
        n = columns.shape[1]
        b = self._ensure_buffers(n)
        point_voxel = np.empty(n, dtype=np.int32)
        nz, nx, ny = self.space.shape
        p, f = self.max_points_per_voxel, self.num_features
        v = _voxelize_columns(
            columns,
            self._lo,
            self._res,
            nz,
            nx,
            ny,
            p,
            b.table,
            b.flat,
            b.voxel_cell,
            b.counts,
            b.written,
            b.coordinates,
            b.cell[:n],
            point_voxel,
        )
        out = (b.flat[: v * p * f].reshape(v, p, f), b.coordinates[:v], b.counts[:v])
        if copy:
            out = tuple(a.copy() for a in out)
        return Voxels(*out, point_voxel=point_voxel)


def lattice_cells(x: np.ndarray, y: np.ndarray, z: np.ndarray, space: CartesianSpace) -> np.ndarray:
    """(N,) int32 linear (z * X + x) * Y + y cell of `space` holding each point, by the
    module's float32 cell rule (the voxelizer's), or Z * X * Y where the point is outside
    the lattice (NaN included). x, y, z: (N,) metres in the Space's frame."""
    nz, nx, ny = space.shape
    if nz * nx * ny >= 2**31 - 1:
        raise ValueError(f"lattice_cells: lattice {space.shape} too large for int32 cell ids")
    xs, ys, zs = (np.ascontiguousarray(c, dtype=np.float32) for c in (x, y, z))
    if not (xs.ndim == ys.ndim == zs.ndim == 1 and len(xs) == len(ys) == len(zs)):
        raise ValueError(
            f"lattice_cells: expected three (N,) coordinates, got {xs.shape}, {ys.shape}, "
            f"{zs.shape}"
        )
    cell = np.empty(len(xs), np.int32)
    lo = np.asarray(space.range_min, dtype=np.float32)
    res = np.asarray(space.resolution, dtype=np.float32)
    _cells(xs, ys, zs, lo, res, nz, nx, ny, cell)
    return cell


def voxelize(
    points: np.ndarray, space: CartesianSpace, max_points_per_voxel: int, max_voxels: int
) -> Voxels:
    """One-off hard voxelization of (N, F) points; see Voxelizer to reuse buffers."""
    points = np.asarray(points)
    if points.ndim != 2:
        raise ValueError(f"voxelize: expected (N, F) points, got shape {points.shape}")
    return Voxelizer(space, max_points_per_voxel, max_voxels, points.shape[1])(points)
