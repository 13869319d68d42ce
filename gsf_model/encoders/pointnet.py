"""PointNet voxel encoder: hard-voxelized LiDAR points -> per-voxel features -> Grid.

Each point gets (x, y, z, intensity, offset to its voxel's point mean, offset to its voxel's
centre); two shared linear layers (with batch norm and ReLU) lift it, a max over the voxel's
points pools it, and the voxel features are scattered into a dense (N, C, Z, X, Y) Grid.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import torch

from gsf_data.geometry.se3 import inverse
from gsf_data.store.frame import Frame
from gsf_model.config import part_config
from gsf_model.encoders.base import Encoder, EncoderInput, PoseSource, check_pose_source
from gsf_model.encoders.point_layer import PointLayer
from gsf_model.encoders.voxel_pooling import voxel_max
from gsf_model.encoders.voxelize import Voxelizer
from gsf_model.primitives.grid import Grid, Occupancy
from gsf_model.primitives.pose import Pose
from gsf_model.primitives.space import CartesianSpace

POINT_FEATURES = 10  # xyz, intensity, 3 offsets to the mean, 3 offsets to the centre


@dataclass(frozen=True, kw_only=True)
class PointNetConfig:
    """A pointnet encoder's config keys (beside name, type and its [space] table).

    sensor: the LiDAR read; pose: where the Space sits ("ego", or "sensor": riding on the
    LiDAR); channels: the widths of the two point layers; max_points_per_voxel, max_voxels:
    the hard voxelization's caps (points and voxels beyond them are dropped).
    """

    sensor: str = "lidar_top"
    pose: PoseSource = "ego"
    channels: tuple[int, int] = (32, 64)
    max_points_per_voxel: int = 32
    max_voxels: int = 30000


class LidarVoxelInput(EncoderInput):
    """Reads one LiDAR, moves its points into the encoder's frame and voxelizes them.

    pose "ego": the encoder Space is in the ego frame (points go through ego_from_sensor);
    pose "sensor": the Space rides on the sensor (points stay, the Grid's Pose is
    ego_from_sensor).
    """

    def __init__(
        self,
        sensor: str,
        pose: PoseSource,
        space: CartesianSpace,
        max_points_per_voxel: int,
        max_voxels: int,
    ) -> None:
        self.sensor = sensor
        self.pose = pose
        self.components = (f"lidar/{sensor}",)
        self.voxelizer = Voxelizer(space, max_points_per_voxel, max_voxels, num_features=4)

    def prepare(self, frame: Frame) -> dict[str, np.ndarray]:
        if self.sensor not in frame.lidar or self.sensor not in frame.calibration:
            raise KeyError(
                f"frame {frame.log_id}/{frame.frame_id}: no LiDAR {self.sensor!r} (has "
                f"{sorted(frame.lidar)}); the encoder config's sensor must name one"
            )
        scan = frame.lidar[self.sensor]
        ego_from_sensor = frame.calibration[self.sensor].ego_from_sensor
        base_from_space = ego_from_sensor if self.pose == "sensor" else np.eye(4)
        space_from_sensor = inverse(base_from_space) @ ego_from_sensor
        rotation = space_from_sensor[:3, :3].astype(np.float32)
        translation = space_from_sensor[:3, 3].astype(np.float32)
        columns = np.empty((4, len(scan)), dtype=np.float32)
        columns[:3] = rotation @ np.stack([scan.x, scan.y, scan.z]) + translation[:, None]
        columns[3] = scan.intensity
        voxels = self.voxelizer.voxelize_columns(columns)
        return {
            "voxels": voxels.features,
            "coordinates": voxels.coordinates,
            "points_per_voxel": voxels.points_per_voxel,
            "pose": base_from_space,
        }

    def collate(self, samples: Sequence[Mapping[str, np.ndarray]]) -> dict[str, torch.Tensor]:
        """voxels (sum V, P, 4); coordinates (sum V, 4) int64 (sample, z, x, y);
        points_per_voxel (sum V,); pose (N, 4, 4) float64."""
        coordinates = [
            np.concatenate([np.full((len(s["coordinates"]), 1), b), s["coordinates"]], axis=1)
            for b, s in enumerate(samples)
        ]
        return {
            "voxels": torch.from_numpy(np.concatenate([s["voxels"] for s in samples])),
            "coordinates": torch.from_numpy(np.concatenate(coordinates).astype(np.int64)),
            "points_per_voxel": torch.from_numpy(
                np.concatenate([s["points_per_voxel"] for s in samples])
            ),
            "pose": torch.from_numpy(np.stack([s["pose"] for s in samples])),
            "batch_size": torch.tensor(len(samples)),
        }


class PointNetEncoder(Encoder):
    """Two-layer PointNet over hard voxels, max-pooled per voxel, scattered into a Grid."""

    space: CartesianSpace
    _lo: torch.Tensor
    _res: torch.Tensor

    def __init__(self, space: CartesianSpace, config: PointNetConfig | None = None) -> None:
        super().__init__()
        config = config or PointNetConfig()
        channels = config.channels
        if len(channels) != 2:
            raise ValueError(f"PointNetEncoder.channels: expected 2 layer widths, got {channels}")
        self.config = config
        self.space = space
        self.sensor = config.sensor
        self.pose_source = check_pose_source(config.pose, "PointNetEncoder.pose")
        self.max_points_per_voxel = config.max_points_per_voxel
        self.max_voxels = config.max_voxels
        self.out_channels = int(channels[1])
        self.layer1 = PointLayer(POINT_FEATURES, channels[0])
        # the second layer sees each point's features beside its voxel's pooled ones
        self.layer2 = PointLayer(2 * channels[0], channels[1])
        self.register_buffer("_lo", torch.tensor(space.range_min, dtype=torch.float32), False)
        self.register_buffer("_res", torch.tensor(space.resolution, dtype=torch.float32), False)

    @staticmethod
    def from_config(table: Mapping[str, Any], where: str) -> PointNetEncoder:
        config = part_config(PointNetConfig, table, where, skip=("space",))
        if "space" not in table:
            raise ValueError(f"{where}: missing [space] table (range_min, range_max, resolution)")
        return PointNetEncoder(CartesianSpace.from_config(table["space"], f"{where}.space"), config)

    def make_input(self) -> LidarVoxelInput:
        return LidarVoxelInput(
            self.sensor, self.pose_source, self.space, self.max_points_per_voxel, self.max_voxels
        )

    def point_features(
        self, voxels: torch.Tensor, coordinates: torch.Tensor, points_per_voxel: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The decorated features of the real points only, voxel by voxel.

        voxels: (V, P, 4) x, y, z, intensity, each voxel's points first, then padding;
        coordinates: (V, 4) (sample, z, x, y) cells; points_per_voxel: (V,) counts, read
        within [0, P] (the voxelizer stores at most P points a voxel). Returns (M, 10)
        features (x, y, z, intensity, offset to the voxel's point mean, offset to its
        centre; metres), the (M,) voxel of each point (sorted) and the (V,) int64 points of
        each voxel.
        """
        lengths = points_per_voxel.clamp(0, voxels.shape[1]).to(torch.int64)
        if voxels.device.type == "cpu" and voxels.dtype == torch.float32:
            decorated, owner = _decorate(
                voxels.contiguous().numpy(),
                lengths.numpy(),
                coordinates.contiguous().numpy(),
                self._lo.numpy(),
                self._res.numpy(),
            )
            return torch.from_numpy(decorated), torch.from_numpy(owner), lengths
        voxel_of_point = torch.repeat_interleave(
            torch.arange(len(voxels), device=voxels.device), lengths
        )
        # coordinates are (sample, z, x, y); centres in metric (x, y, z)
        cell = coordinates[:, [2, 3, 1]].to(voxels.dtype)
        centre = self._lo + (cell + 0.5) * self._res
        mask = torch.arange(voxels.shape[1], device=voxels.device)[None, :] < lengths[:, None]
        points = voxels[mask]  # row-major: voxel by voxel, as the segment reductions need
        xyz = points[:, :3]
        total = torch.segment_reduce(xyz, "sum", lengths=lengths, axis=0, unsafe=True)
        mean = total / lengths.clamp(min=1).to(voxels.dtype)[:, None]
        features = torch.cat(
            [xyz, points[:, 3:4], xyz - mean[voxel_of_point], xyz - centre[voxel_of_point]],
            dim=1,
        )
        return features, voxel_of_point, lengths

    def forward(self, inputs: Mapping[str, torch.Tensor]) -> Grid:
        voxels = inputs["voxels"]
        coordinates = inputs["coordinates"]
        # only real points go through the layers, so padding never enters batch statistics
        features, voxel_of_point, lengths = self.point_features(
            voxels, coordinates, inputs["points_per_voxel"]
        )
        h = self.layer1(features)
        # layer2 of [h, h's voxel max at each point] max-pooled per voxel; the voxel-max half
        # of its input is multiplied once a voxel, not once a point
        pooled = self.layer2.voxel_max_of_parts(h, voxel_max(h, lengths), lengths, voxel_of_point)
        return self.scatter(pooled, inputs)

    def scatter(self, voxel_features: torch.Tensor, inputs: Mapping[str, torch.Tensor]) -> Grid:
        """The (N, C, Z, X, Y) Grid of (V, C) voxel features at the inputs' (sample, z, x, y)
        coordinates (zeros elsewhere), posed as the inputs say; for pillars (one Z cell) with
        its occupied BEV columns (`Grid.occupied`)."""
        coordinates = inputs["coordinates"]
        n = int(inputs["batch_size"])
        nz, nx, ny = self.space.shape
        canvas = voxel_features.new_zeros(n, nz * nx * ny, self.out_channels)
        cell = (coordinates[:, 1] * nx + coordinates[:, 2]) * ny + coordinates[:, 3]
        canvas = canvas.index_put((coordinates[:, 0], cell), voxel_features)
        grid = canvas.permute(0, 2, 1).reshape(n, self.out_channels, nz, nx, ny)
        # pillars (one Z cell): the voxels are the occupied BEV columns, one each
        occupied = (
            Occupancy(coordinates[:, 0] * nx * ny + cell, voxel_features) if nz == 1 else None
        )
        return Grid(grid, self.space, Pose(inputs["pose"].to(torch.float64)), occupied)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _decorate(
    voxels: np.ndarray,
    lengths: np.ndarray,
    coordinates: np.ndarray,
    lo: np.ndarray,
    res: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """point_features on the CPU in one pass: (M, 10) features of (V, P, 4) voxels' first
    `lengths[v]` points, voxel by voxel, and the (M,) int64 voxel of each.

    coordinates: (V, 4) (sample, z, x, y) cells; lo, res: (3,) the lattice's origin and cell
    size (x, y, z; metres). The torch formula's masked gather, index, segment sum and
    concatenation (kept for other devices) took 5x as long.
    """
    kind = voxels.dtype.type
    points_total = lengths.sum()
    out = np.empty((points_total, 10), dtype=voxels.dtype)
    owner = np.empty(points_total, dtype=np.int64)
    row = 0
    for v in range(voxels.shape[0]):
        n = lengths[v]
        points = voxels[v]
        sx, sy, sz = kind(0.0), kind(0.0), kind(0.0)
        for j in range(n):
            sx += points[j, 0]
            sy += points[j, 1]
            sz += points[j, 2]
        count = kind(max(n, 1))
        mx, my, mz = sx / count, sy / count, sz / count
        cx = lo[0] + (kind(coordinates[v, 2]) + kind(0.5)) * res[0]
        cy = lo[1] + (kind(coordinates[v, 3]) + kind(0.5)) * res[1]
        cz = lo[2] + (kind(coordinates[v, 1]) + kind(0.5)) * res[2]
        for j in range(n):
            x, y, z = points[j, 0], points[j, 1], points[j, 2]
            features = out[np.uint64(row + j)]
            features[0], features[1], features[2], features[3] = x, y, z, points[j, 3]
            features[4], features[5], features[6] = x - mx, y - my, z - mz
            features[7], features[8], features[9] = x - cx, y - cy, z - cz
            owner[np.uint64(row + j)] = v
        row += n
    return out, owner
