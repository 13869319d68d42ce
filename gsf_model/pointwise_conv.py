"""A 1x1 convolution that runs as a batched matrix product on the CPU.

PyTorch sends a 1x1, stride-1 convolution of a batch under 16 on one thread to its slow
im2col path rather than oneDNN, and that path's backward took 1.4x as long as the same
product through `bmm` (the tiny configs' heads and the backbone's channel-changing
shortcuts, on 4 x 160 x 160 maps). The module is `nn.Conv2d` in everything else: weights,
state dict, and its own forward wherever the product does not apply.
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
        if not pointwise or x.device.type != "cpu" or not x.is_contiguous():
            return F.conv2d(x, self.weight, self.bias, self.stride, self.padding)
        n, c, h, w = x.shape
        weight = self.weight.view(1, self.out_channels, c).expand(n, -1, -1)
        planes = x.view(n, c, h * w)
        if self.bias is None:
            out = torch.bmm(weight, planes)
        else:
            bias = self.bias.view(1, self.out_channels, 1).expand(n, -1, 1)
            out = torch.baddbmm(bias, weight, planes)
        return out.view(n, self.out_channels, h, w)
