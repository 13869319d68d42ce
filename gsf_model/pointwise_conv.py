"""A 1x1 convolution that runs as a batched matrix product on the CPU.

PyTorch sends a 1x1, stride-1 convolution of a batch under 16 on one thread to its slow
im2col path rather than oneDNN (channels-first), and that path's forward + backward took
1.4x as long as the same product through `bmm`; on channels-last maps (the LiDAR Grid's
layout) oneDNN's took 1.2-1.35x as long as one `linear` over the (N, H, W, C) rows (the tiny
configs' heads and the backbone's channel-changing shortcuts, on 4 x 160 x 160 maps). The
module is `nn.Conv2d` in everything else: weights, state dict, and its own forward wherever
the product does not apply.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class PointwiseConv2d(nn.Conv2d):
    """`nn.Conv2d(in_channels, out_channels, 1, stride, bias=bias)`; (N, C, H, W) ->
    (N, O, H', W')."""

    def __init__(
        self, in_channels: int, out_channels: int, stride: int = 1, bias: bool = True
    ) -> None:
        super().__init__(in_channels, out_channels, 1, stride, bias=bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pointwise = self.stride == (1, 1) and self.groups == 1 and x.dim() == 4
        if pointwise and x.device.type == "cpu":
            weight = self.weight.view(self.out_channels, -1)
            if x.is_contiguous(memory_format=torch.channels_last):
                # (N, H, W, C) rows: one product, its output channels-last as conv2d's
                return F.linear(x.permute(0, 2, 3, 1), weight, self.bias).permute(0, 3, 1, 2)
            if x.is_contiguous():
                return self._planes(x, weight)
        return F.conv2d(x, self.weight, self.bias, self.stride, self.padding)

    def _planes(self, x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        """(N, O, H, W) of a channels-first x: the weight times each sample's (C, H * W)."""
        n, c, h, w = x.shape
        weights = weight[None].expand(n, -1, -1)
        planes = x.view(n, c, h * w)
        if self.bias is None:
            out = torch.bmm(weights, planes)
        else:
            bias = self.bias.view(1, self.out_channels, 1).expand(n, -1, 1)
            out = torch.baddbmm(bias, weights, planes)
        return out.view(n, self.out_channels, h, w)
