"""Occupancy head: per-voxel occupancy logits from the BEV backbone Grid (auxiliary task).

Two 2D conv layers; the last has one output channel per Z cell of the head's Space, so channel
k of BEV cell (i, j) is the logit of voxel (k, i, j). The target is a LiDAR (usually the HD
one, which may be absent from the model's inputs) voxelised in the head's Space: a voxel with
at least one point is occupied. Loss: binary cross-entropy, averaged over voxels.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from gsf_data.geometry.se3 import transform_points
from gsf_data.store.frame import Frame
from gsf_model.config import part_config
from gsf_model.encoders.voxelize import lattice_cells
from gsf_model.heads.base import Head, HeadTargets
from gsf_model.pointwise_conv import PointwiseConv2d
from gsf_model.primitives.grid import Grid
from gsf_model.primitives.space import CartesianSpace
from gsf_model.primitives.space_warp import SpaceWarp


def occupancy_grid(points: np.ndarray, space: CartesianSpace) -> np.ndarray:
    """(Z, X, Y) bool: cells of `space` holding >= 1 of the (N, 3) points (Space frame, m),
    by the voxelizer's float32 cell rule (voxelize.lattice_cells): on the lattice of a LiDAR
    encoder in the same frame, a point's target cell is its voxel's."""
    points = np.asarray(points)
    cell = lattice_cells(points[:, 0], points[:, 1], points[:, 2], space)
    nz, nx, ny = space.shape
    occupied = np.zeros(nz * nx * ny + 1, bool)  # + the outside points' sentinel cell
    occupied[cell] = True
    return occupied[:-1].reshape(nz, nx, ny)


@dataclass(frozen=True, kw_only=True)
class OccupancyConfig:
    """An occupancy head's config keys (beside name, type, loss_weight and its [space]).

    sensor: the LiDAR whose points are the target; hidden_channels: the first conv's width.
    """

    sensor: str = "lidar_top"
    hidden_channels: int = 64


class OccupancyTargets(HeadTargets):
    def __init__(self, space: CartesianSpace, sensor: str) -> None:
        self.space = space
        self.sensor = sensor
        self.components = (f"lidar/{sensor}",)

    def prepare(self, frame: Frame) -> dict[str, np.ndarray]:
        if self.sensor not in frame.lidar:
            raise KeyError(
                f"frame {frame.log_id}/{frame.frame_id}: no LiDAR {self.sensor!r} for the "
                f"occupancy target (has {sorted(frame.lidar)})"
            )
        scan = frame.lidar[self.sensor]
        xyz = np.stack([scan.x, scan.y, scan.z], axis=1)
        ego = transform_points(frame.calibration[self.sensor].ego_from_sensor, xyz)
        return {"occupancy": occupancy_grid(ego, self.space)}


class OccupancyHead(Head):
    """space: the occupancy lattice (ego frame); input_space: the backbone Grid's Space, whose
    z slab the head reads (the input is warped onto the head's x/y lattice over that slab).
    """

    space: CartesianSpace

    def __init__(
        self,
        space: CartesianSpace,
        input_space: CartesianSpace,
        in_channels: int,
        config: OccupancyConfig | None = None,
    ) -> None:
        super().__init__()
        config = config or OccupancyConfig()
        self.config = config
        self.space = space
        self.sensor = config.sensor
        lo, hi = input_space.range_min, input_space.range_max
        res = (*space.resolution[:2], hi[2] - lo[2])
        self.bev_space = CartesianSpace(
            (*space.range_min[:2], lo[2]), (*space.range_max[:2], hi[2]), res
        )
        self.warp = SpaceWarp(self.bev_space)
        bev_channels = in_channels * self.bev_space.shape[0]
        self.layers = nn.Sequential(
            nn.Conv2d(bev_channels, config.hidden_channels, 3, 1, 1),
            nn.ReLU(True),
            PointwiseConv2d(config.hidden_channels, space.shape[0]),
        )

    @staticmethod
    def from_config(
        table: Mapping[str, Any],
        where: str,
        input_space: CartesianSpace,
        in_channels: int,
        classes: Sequence[str] = (),
    ) -> OccupancyHead:
        """classes: unused (the occupancy head is class-agnostic), kept for one signature."""
        config = part_config(OccupancyConfig, table, where, skip=("space",))
        if "space" not in table:
            raise ValueError(f"{where}: missing [space] table (the occupancy voxel lattice)")
        space = CartesianSpace.from_config(table["space"], f"{where}.space")
        return OccupancyHead(space, input_space, in_channels, config)

    def make_targets(self) -> OccupancyTargets:
        return OccupancyTargets(self.space, self.sensor)

    def forward(self, grid: Grid) -> dict[str, torch.Tensor]:
        """logits (N, Z, X, Y), Z = the head Space's z cells."""
        grid = self.warp(grid, grid.pose)
        return {"logits": self.layers(grid.bev())}

    def loss(
        self, outputs: Mapping[str, torch.Tensor], targets: Mapping[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        logits = outputs["logits"]
        target = targets["occupancy"].to(logits.dtype)
        return {"occupancy": F.binary_cross_entropy_with_logits(logits, target)}
