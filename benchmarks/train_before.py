"""The training step's code as it was before the speed-ups of issue #19, for bench_train.py.

`before()` switches today's model back, for as long as the context lasts, to:

- the SpaceWarp that warped every encoder Grid onto the backbone lattice with grid_sample
  (today a lattice of the same extent is a bilinear resize, `primitives/space_warp.py`);
- the PointNet encoder that decorated all V x P point slots, then pooled each voxel with a
  scatter over an (M, C) index (today: the real points only, pooled by numba loops over each
  voxel's run, `voxel_pooling`), its point layers torch's batch norm and ReLU (today one numba
  batch norm + ReLU in training, `point_layer.PointLayer`);
- the backbone's first convolutions of the LiDAR canvas dense (today at its occupied cells
  only, `occupied_conv`);
- 1x1 convolutions (heads, the backbone's channel-changing shortcuts) by torch's convolution
  (today a batched product on the CPU, `pointwise_conv.PointwiseConv2d`);
- the Raycast's bilinear gather differentiated by torch's own `embedding_bag` backward (today
  `raycast.WeightedGather`, which reads each feature row as a bag of its entries);
- the stereo cost volume built channels-first and aggregated so (today channels-last on the
  CPU, `hourglass.conv3d_layout` / `conv3d_cat`), its right view warped to every plane by
  grid_sample (today one sub-pixel shift a plane, `stereo_warp.sweep_right_to_left`);
- SSIM's 3x3 window means by avg_pool2d (today three shifted views a dimension,
  `losses.depth.window_mean_3x3`), in the unsupervised stereo loss.

The same weights give the same model either way (bench_train.py compares the losses).
"""

from __future__ import annotations

import contextlib
import importlib
from collections.abc import Iterator, Mapping

import torch
import torch.nn.functional as F
from torch import nn

from gsf_model.encoders.point_layer import PointLayer
from gsf_model.encoders.pointnet import PointNetEncoder
from gsf_model.encoders.stereo_warp import warp_right_to_left
from gsf_model.pointwise_conv import PointwiseConv2d
from gsf_model.primitives.grid import Grid

warp_module = importlib.import_module("gsf_model.primitives.space_warp")
raycast_module = importlib.import_module("gsf_model.encoders.raycast")
hourglass_module = importlib.import_module("gsf_model.encoders.hourglass")
cost_volume_module = importlib.import_module("gsf_model.encoders.stereo_cost_volume")
depth_loss_module = importlib.import_module("gsf_model.losses.depth")
occupied_conv_module = importlib.import_module("gsf_model.occupied_conv")


def _grid_sample_sweep(right: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
    """The old plane sweep: warp_right_to_left's grid_sample over (N, D, H, W) maps."""
    h, w = right.shape[-2:]
    warped, _ = warp_right_to_left(right, disparity[:, :, None, None].expand(-1, -1, h, w))
    return warped


def _embedding_bag_gather(
    table: torch.Tensor, rows: torch.Tensor, weights: torch.Tensor, offsets: torch.Tensor
) -> torch.Tensor:
    """The old gather: `embedding_bag` with torch's own backward."""
    return F.embedding_bag(rows, table, offsets, mode="sum", per_sample_weights=weights)


def _voxel_max(h: torch.Tensor, voxel_of_point: torch.Tensor, num_voxels: int) -> torch.Tensor:
    """The old pooling: (V, C) max of (M, C) features, a scatter over an (M, C) index."""
    out = h.new_zeros(num_voxels, h.shape[1])
    index = voxel_of_point[:, None].expand_as(h)
    return out.scatter_reduce(0, index, h, reduce="amax", include_self=True)


def _pointnet_forward(self: PointNetEncoder, inputs: Mapping[str, torch.Tensor]) -> Grid:
    """The old PointNetEncoder.forward: all V x P slots decorated, then the real ones kept."""
    voxels, coordinates = inputs["voxels"], inputs["coordinates"]
    points_per_voxel = inputs["points_per_voxel"]
    mask = torch.arange(voxels.shape[1], device=voxels.device)[None, :] < points_per_voxel[:, None]
    xyz = voxels[..., :3]
    count = points_per_voxel.clamp(min=1).to(voxels.dtype)[:, None]
    mean = (xyz * mask[..., None]).sum(1) / count
    centre = self._lo + (coordinates[:, [2, 3, 1]].to(voxels.dtype) + 0.5) * self._res
    features = (
        torch.cat([xyz, voxels[..., 3:4], xyz - mean[:, None], xyz - centre[:, None]], dim=-1)
        * mask[..., None]
    )
    voxel_of_point = torch.nonzero(mask)[:, 0]
    h = self.layer1(features[mask])
    pooled = _voxel_max(h, voxel_of_point, len(voxels))
    h = self.layer2(torch.cat([h, pooled[voxel_of_point]], dim=1))
    return self.scatter(_voxel_max(h, voxel_of_point, len(voxels)), inputs)


@contextlib.contextmanager
def before() -> Iterator[None]:
    """Today's model runs as the code before the speed-ups while this lasts."""
    resize, forward = warp_module._resize_axes, PointNetEncoder.forward
    point_layer, pointwise = PointLayer.forward, PointwiseConv2d.forward
    gather = raycast_module.weighted_gather
    layout, cat = hourglass_module.conv3d_layout, cost_volume_module.conv3d_cat
    sweep = cost_volume_module.sweep_right_to_left
    window_mean = depth_loss_module.window_mean_3x3
    occupied = occupied_conv_module.applies
    warp_module._resize_axes = lambda *args: None
    occupied_conv_module.applies = lambda *args: False
    PointNetEncoder.forward = _pointnet_forward  # type: ignore[method-assign]
    PointLayer.forward = nn.Sequential.forward  # type: ignore[method-assign]
    PointwiseConv2d.forward = nn.Conv2d.forward  # type: ignore[method-assign]
    raycast_module.weighted_gather = _embedding_bag_gather
    hourglass_module.conv3d_layout = lambda volume: volume
    cost_volume_module.conv3d_cat = lambda parts: torch.cat(parts, 1)
    cost_volume_module.sweep_right_to_left = _grid_sample_sweep
    depth_loss_module.window_mean_3x3 = lambda x: F.avg_pool2d(x, 3, 1)
    try:
        yield
    finally:
        warp_module._resize_axes = resize
        PointNetEncoder.forward = forward  # type: ignore[method-assign]
        PointLayer.forward = point_layer  # type: ignore[method-assign]
        PointwiseConv2d.forward = pointwise  # type: ignore[method-assign]
        raycast_module.weighted_gather = gather
        hourglass_module.conv3d_layout, cost_volume_module.conv3d_cat = layout, cat
        cost_volume_module.sweep_right_to_left = sweep
        depth_loss_module.window_mean_3x3 = window_mean
        occupied_conv_module.applies = occupied
