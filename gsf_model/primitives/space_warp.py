"""SpaceWarp: resample a Grid into another Space and Pose, differentiably.

The target Space lists its cell centres; a chain of poses maps them into the source Grid's
frame; the source Space turns them into continuous cell indices; trilinear interpolation reads
the source features there, zero outside the source lattice.

Interpolation is torch grid_sample (mode "bilinear", i.e. trilinear on 5-D input, padding
"zeros") with align_corners=False: normalised -1 and +1 are the outer faces of the lattice and
cell k's centre is at (2k + 1) / size - 1. grid_sample's float32 un-normalisation misses
integers by an ulp, which would leak ~1e-7 of a neighbour into every cell; when every sample
point lands on a cell centre (identity, whole-cell translations, 90-degree turns) the warp is a
pure gather instead, which is exact. When the target keeps the source's z slabs and resamples
the same x/y extent at another resolution, at the same Pose (an encoder Grid warped onto the
backbone's lattice), the warp is a bilinear resize of every slab (torch's interpolate, with the
edge rows grid_sample blends with the zero outside scaled to match): the same values, to float
rounding, about 9x faster than grid_sample forward and backward on a CPU.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from gsf_model.primitives.bilinear_resize import resize_planes
from gsf_model.primitives.grid import Grid
from gsf_model.primitives.pose import Pose
from gsf_model.primitives.space import Space

# Index coordinates closer than this (in cells) to an integer count as lattice-aligned; float64
# pose chains are accurate to ~1e-12 cells, so this only absorbs rounding.
_ALIGN_TOLERANCE = 1e-6


def source_index_coordinates(
    source: Grid, target_space: Space, target_pose: Pose, hops: Sequence[Pose] = ()
) -> torch.Tensor:
    """(N, Zt, Xt, Yt, 3) float64 (z, x, y) source cell indices of the target's cell centres.

    target_pose: `base_from_target`. hops: poses between the two bases, applied left to right
    after target_pose, e.g. (`prev_ego_from_world`, `world_from_ego`) when the source Grid's
    Pose is relative to the previous frame's ego; empty when both share one base.
    """
    device = source.features.device
    centres = target_space.cell_centres(torch.float64, device)
    chain = target_pose.to(device)
    for hop in reversed(hops):
        chain = hop.to(device) @ chain
    source_from_target = source.pose.to(device).inverse() @ chain
    n = max(source.batch_size, len(source_from_target))
    points = source_from_target.apply(centres[None])
    if points.shape[0] != n:
        points = points.expand(n, *points.shape[1:])
    return source.space.index_coordinates(points)


def space_warp(
    grid: Grid, target_space: Space, target_pose: Pose, hops: Sequence[Pose] = ()
) -> Grid:
    """`grid` resampled on `target_space`'s lattice in `target_pose` (`base_from_target`).

    Returns a Grid (N, C, Zt, Xt, Yt) with the target Space and Pose; cells whose centre falls
    outside the source lattice are zero. Differentiable with respect to the features.
    """
    index = source_index_coordinates(grid, target_space, target_pose, hops)
    n = index.shape[0]
    features = grid.features.expand(n, *grid.features.shape[1:])
    rounded = torch.round(index)
    if torch.all(torch.abs(index - rounded) <= _ALIGN_TOLERANCE):
        out = _gather(features, rounded.to(torch.int64))
    else:
        lattice = _resize_axes(index, features.shape[2:])
        out = _interpolate(features, index) if lattice is None else _resize(features, *lattice)
    return Grid(out, target_space, target_pose.expand(n) if len(target_pose) != n else target_pose)


def _gather(features: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Exact copy of source cells at integer (z, x, y) indices (N, Zt, Xt, Yt, 3)."""
    n, c, zs, xs, ys = features.shape
    target_shape = index.shape[1:4]
    z, x, y = index.unbind(-1)
    inside = (z >= 0) & (z < zs) & (x >= 0) & (x < xs) & (y >= 0) & (y < ys)
    flat = torch.where(inside, (z * xs + x) * ys + y, 0).reshape(n, 1, -1)
    values = torch.gather(features.reshape(n, c, -1), 2, flat.expand(n, c, flat.shape[2]))
    values = values * inside.reshape(n, 1, -1).to(values.dtype)
    return values.reshape(n, c, *target_shape)


def _resize_axes(
    index: torch.Tensor, source_shape: Sequence[int]
) -> tuple[torch.Tensor, ...] | None:
    """The (Xt,) and (Yt,) source indices when the sample points (N, Zt, Xt, Yt, 3) are the
    source's own z slabs and an x/y lattice spanning the source's exact extent for every
    sample (index (k + 0.5) * S / T - 0.5 along each axis, as bilinear resizing samples); else
    None."""
    zs, xs, ys = source_shape
    axes = (index[0, :, 0, 0, 0], index[0, 0, :, 0, 1], index[0, 0, 0, :, 2])
    shapes = ((1, -1, 1, 1), (1, 1, -1, 1), (1, 1, 1, -1))
    for k, (axis, shape) in enumerate(zip(axes, shapes, strict=True)):
        if not torch.all(torch.abs(index[..., k] - axis.reshape(shape)) <= _ALIGN_TOLERANCE):
            return None
    for axis, size in zip(axes, (zs, xs, ys), strict=True):
        cells = torch.arange(len(axis), dtype=axis.dtype, device=axis.device)
        spanning = (cells + 0.5) * (size / len(axis)) - 0.5
        if not torch.all(torch.abs(axis - spanning) <= _ALIGN_TOLERANCE):
            return None
    if len(axes[0]) != zs:
        return None
    return axes[1], axes[2]


def _resize(features: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of every z slab at the x/y lattice (Xt,), (Yt,) that spans the
    source exactly (`_resize_axes`), zero padding outside as grid_sample's: a point less than
    half a cell beyond the first or last centre keeps the weight of the cell it has
    (`bilinear_resize`)."""
    n, c, z, xs, ys = features.shape
    out = resize_planes(features.reshape(n, c * z, xs, ys), x, y)
    return out.reshape(n, c, z, len(x), len(y))


def _interpolate(features: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Trilinear samples at continuous (z, x, y) indices (N, Zt, Xt, Yt, 3), zeros outside."""
    sizes = torch.tensor(features.shape[2:], dtype=torch.float64, device=index.device)
    normalised = (2.0 * index + 1.0) / sizes - 1.0
    # grid_sample's last axis is (W, H, D) = (y, x, z) for (N, C, D, H, W) = (N, C, Z, X, Y)
    sample = normalised[..., [2, 1, 0]].to(features.dtype)
    return F.grid_sample(
        features, sample, mode="bilinear", padding_mode="zeros", align_corners=False
    )


class SpaceWarp(nn.Module):
    """A module warping Grids into a fixed target Space; the target Pose comes per call."""

    def __init__(self, target_space: Space) -> None:
        super().__init__()
        self.target_space = target_space

    def forward(self, grid: Grid, target_pose: Pose, hops: Sequence[Pose] = ()) -> Grid:
        if not hops and grid.space == self.target_space and grid.pose.allclose(target_pose):
            return grid  # same lattice and frame: nothing to resample
        return space_warp(grid, self.target_space, target_pose, hops)
