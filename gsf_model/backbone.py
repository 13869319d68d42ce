"""Backbone: warp every encoder Grid into one Space, fuse, run a BEV hour-glass, yield a Grid.

Each encoder Grid is warped onto the backbone Space's x/y lattice but keeps its own z slabs
(a CartesianSpace encoder's z range and z resolution), then its Z cells are folded into
channels: a pillar Grid (one z cell) and a Raycast Grid of true 3D voxels (e.g. 14 z cells)
fuse without the 3D one being sampled at a single height. An encoder whose Space is not
Cartesian (e.g. a camera frustum) is warped into the backbone Space itself.

The hour-glass has three ResNet-style stages at strides 1, 2 and 4 of the backbone Space's
x/y lattice; the deeper stages are upsampled and added back to the shallower ones, so the
output is at stride 1, one Z cell spanning the backbone Space's z range.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, get_args

import torch
from torch import nn

from gsf_model import occupied_conv
from gsf_model.config import part_config
from gsf_model.pointwise_conv import PointwiseConv2d
from gsf_model.primitives.grid import Grid, Occupancy
from gsf_model.primitives.pose import Pose
from gsf_model.primitives.space import CartesianSpace, Space
from gsf_model.primitives.space_warp import SpaceWarp

# how encoder Grids become one: channels side by side, or summed (equal channels)
Fusion = Literal["concat", "sum"]
FUSIONS: tuple[Fusion, ...] = get_args(Fusion)


@dataclass(frozen=True, kw_only=True)
class HourglassConfig:
    """The [backbone] keys of the hour-glass (beside type and its optional [space] table).

    fusion: "concat" (channels add up) or "sum" (all encoders must have equal channels x z
    cells); channels / blocks: per-stage widths and residual block counts (3 each);
    out_channels: the output Grid's channels.
    """

    fusion: Fusion = "concat"
    channels: tuple[int, int, int] = (64, 128, 256)
    blocks: tuple[int, int, int] = (2, 2, 2)
    out_channels: int = 128


class ResidualBlock(nn.Module):
    """Two 3x3 conv-BN layers with an identity (or strided 1x1) shortcut."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False),
            nn.BatchNorm2d(out_channels),
        )
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                PointwiseConv2d(in_channels, out_channels, stride, bias=False),
                nn.BatchNorm2d(out_channels),
            )
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.relu(self.body(x) + self.shortcut(x))
        return out

    def forward_parts(
        self, parts: Sequence[torch.Tensor], occupied: Sequence[Occupancy | None] = ()
    ) -> torch.Tensor:
        """`forward` of the channel concatenation of (N, C_i, H, W) `parts`, without building
        it: the first convolutions of the body and of a projecting shortcut split their
        weights by part and add the parts' outputs (the same sums). Fusing a wide Raycast
        map beside a LiDAR one, this saves the concatenation and a third of those
        convolutions' time, forward and backward, on a CPU. occupied: each part's
        `Grid.occupied` (or none); a part that has one is convolved at its occupied cells
        where `occupied_conv.applies`."""
        where = list(occupied) or [None] * len(parts)
        if not isinstance(self.shortcut, nn.Sequential):  # the identity needs the whole input
            whole = parts[0] if len(parts) == 1 else torch.cat(list(parts), dim=1)
            alone = where if len(parts) == 1 else [None]
            body = self.body[1:](_conv_of_parts(self.body[0], [whole], alone))
            residual: torch.Tensor = self.relu(body + whole)
            return residual
        body = self.body[1:](_conv_of_parts(self.body[0], parts, where))
        shortcut = self.shortcut[1](_conv_of_parts(self.shortcut[0], parts, where))
        out: torch.Tensor = self.relu(body + shortcut)
        return out


def _conv_of_parts(
    conv: nn.Module, parts: Sequence[torch.Tensor], occupied: Sequence[Occupancy | None]
) -> torch.Tensor:
    """`conv` (a bias-free nn.Conv2d) of the channel concatenation of `parts`, as the sum of
    each part's convolution with its slice of the weights (at a part's occupied cells where
    `occupied_conv.applies`)."""
    assert isinstance(conv, nn.Conv2d) and conv.bias is None
    if len(parts) == 1:
        weights: Sequence[torch.Tensor] = [conv.weight]
    else:
        weights = torch.split(conv.weight, [int(p.shape[1]) for p in parts], dim=1)
    total: torch.Tensor | None = None
    for part, weight, occupancy in zip(parts, weights, occupied, strict=True):
        if occupancy is not None and occupied_conv.applies(conv, part, occupancy):
            n, _, h, w = part.shape
            out = occupied_conv.occupied_conv(occupancy.values, weight, occupancy.cells, (n, h, w))
        elif len(parts) == 1:
            out = conv(part)
        else:
            out = nn.functional.conv2d(part, weight, None, conv.stride, conv.padding)
        total = out if total is None else total + out
    assert total is not None
    return total


def _stage(in_channels: int, out_channels: int, blocks: int, stride: int) -> nn.Sequential:
    layers = [ResidualBlock(in_channels, out_channels, stride)]
    layers += [ResidualBlock(out_channels, out_channels) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


def bev_space(space: CartesianSpace) -> CartesianSpace:
    """The same x/y lattice with one Z cell over the whole z range."""
    extent = space.range_max[2] - space.range_min[2]
    return CartesianSpace(space.range_min, space.range_max, (*space.resolution[:2], extent))


def column_space(backbone: CartesianSpace, encoder: Space | None) -> CartesianSpace:
    """The backbone's x/y lattice over the encoder Space's z slabs (z range and resolution of
    a CartesianSpace, taken in the backbone frame); the backbone Space for other Spaces."""
    if not isinstance(encoder, CartesianSpace):
        return backbone
    return CartesianSpace(
        (*backbone.range_min[:2], encoder.range_min[2]),
        (*backbone.range_max[:2], encoder.range_max[2]),
        (*backbone.resolution[:2], encoder.resolution[2]),
    )


class HourglassBackbone(nn.Module):
    """Fuses encoder Grids in `space` and runs a 3-stage hour-glass over BEV features.

    in_channels: each encoder's Grid channels, in the order Grids are passed to forward;
    in_spaces: each encoder's Space (None: every Grid is warped into `space` itself);
    config: fusion, stage widths and block counts, output channels (HourglassConfig).
    The output Grid is (N, out_channels, 1, X, Y) in bev_space(space), Pose = the target pose.
    """

    def __init__(
        self,
        space: CartesianSpace,
        in_channels: Sequence[int],
        config: HourglassConfig | None = None,
        in_spaces: Sequence[Space] | None = None,
    ) -> None:
        super().__init__()
        config = config or HourglassConfig()
        fusion, channels, blocks = config.fusion, config.channels, config.blocks
        if fusion not in FUSIONS:
            raise ValueError(f"HourglassBackbone.fusion: expected one of {FUSIONS}, got {fusion!r}")
        if len(channels) != 3 or len(blocks) != 3:
            raise ValueError(
                f"HourglassBackbone: expected 3 stage widths and 3 block counts, got "
                f"channels={list(channels)}, blocks={list(blocks)}"
            )
        if in_spaces is not None and len(in_spaces) != len(in_channels):
            raise ValueError(
                f"HourglassBackbone: {len(in_spaces)} encoder Spaces for {len(in_channels)} "
                "encoder channel counts"
            )
        spaces: Sequence[Space | None] = in_spaces or [None] * len(in_channels)
        columns = [column_space(space, s) for s in spaces]
        bev_channels = [c * col.shape[0] for c, col in zip(in_channels, columns, strict=True)]
        if fusion == "sum" and len(set(bev_channels)) > 1:
            raise ValueError(
                f"HourglassBackbone: fusion 'sum' needs equal encoder channels x z cells, got "
                f"{bev_channels}"
            )
        _, nx, ny = space.shape
        if nx % 4 or ny % 4:
            raise ValueError(
                f"HourglassBackbone.space: X, Y = {nx}, {ny} cells must be multiples of 4 for "
                "the stride-4 stage"
            )
        self.config = config
        self.space = space
        self.output_space = bev_space(space)
        self.fusion: Fusion = fusion
        self.warps = nn.ModuleList(SpaceWarp(col) for col in columns)
        fused = sum(bev_channels) if fusion == "concat" else bev_channels[0]
        c1, c2, c3 = (int(c) for c in channels)
        self.stage1 = _stage(fused, c1, int(blocks[0]), 1)
        self.stage2 = _stage(c1, c2, int(blocks[1]), 2)
        self.stage3 = _stage(c2, c3, int(blocks[2]), 2)
        self.up3 = nn.Sequential(
            nn.ConvTranspose2d(c3, c2, 2, 2, bias=False), nn.BatchNorm2d(c2), nn.ReLU(True)
        )
        self.up2 = nn.Sequential(
            nn.ConvTranspose2d(c2, c1, 2, 2, bias=False), nn.BatchNorm2d(c1), nn.ReLU(True)
        )
        out_channels = config.out_channels
        self.out = nn.Sequential(
            nn.Conv2d(c1, out_channels, 3, 1, 1, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(True),
        )
        self.out_channels = int(out_channels)

    @staticmethod
    def from_config(
        table: Mapping[str, Any],
        where: str,
        in_channels: Sequence[int],
        default_space: CartesianSpace,
        in_spaces: Sequence[Space] | None = None,
    ) -> HourglassBackbone:
        """table: the [backbone] table less its type; default_space: the Space when the
        table has none (the first encoder's)."""
        config = part_config(HourglassConfig, table, where, skip=("space",))
        space = (
            CartesianSpace.from_config(table["space"], f"{where}.space")
            if "space" in table
            else default_space
        )
        return HourglassBackbone(space, in_channels, config, in_spaces)

    def forward(self, grids: Sequence[Grid], target_pose: Pose) -> Grid:
        """grids: encoder Grids; target_pose: `base_from_backbone` (identity: the ego frame)."""
        if len(grids) != len(self.warps):
            raise ValueError(
                f"HourglassBackbone: built for {len(self.warps)} encoder Grids, got {len(grids)}"
            )
        on_lattice = [warp(g, target_pose) for warp, g in zip(self.warps, grids, strict=True)]
        warped = [g.bev() for g in on_lattice]
        first = self.stage1[0]
        assert isinstance(first, ResidualBlock)
        if self.fusion == "concat" or len(warped) == 1:
            h1 = self.stage1[1:](first.forward_parts(warped, [g.occupied for g in on_lattice]))
        else:
            h1 = self.stage1(torch.stack(warped).sum(0))
        h2 = self.stage2(h1)
        h3 = self.stage3(h2)
        h = self.up2(self.up3(h3) + h2) + h1
        out = self.out(h)
        return Grid(out[:, :, None], self.output_space, target_pose.expand(out.shape[0]))
