"""The BEV backbone fuses encoder maps as their concatenation would, without building it."""

from __future__ import annotations

import pytest
import torch

from gsf_model.backbone import HourglassBackbone, HourglassConfig, ResidualBlock
from gsf_model.primitives.grid import Grid
from gsf_model.primitives.pose import Pose
from gsf_model.primitives.space import CartesianSpace

torch.set_num_threads(1)


def _grads(module: torch.nn.Module, inputs: list[torch.Tensor]) -> list[torch.Tensor]:
    grads = [p.grad for p in module.parameters()] + [x.grad for x in inputs]
    assert all(g is not None for g in grads)
    return [g.clone() for g in grads if g is not None]


@pytest.mark.parametrize(
    ("widths", "out_channels", "stride"),
    [((3, 5), 4, 1), ((2, 3, 4), 6, 2), ((2, 2), 4, 1)],  # the last: an identity shortcut
)
def test_a_block_of_parts_is_the_block_of_their_concatenation(
    widths: tuple[int, ...], out_channels: int, stride: int
) -> None:
    torch.manual_seed(0)
    block = ResidualBlock(sum(widths), out_channels, stride)
    results = []
    for split in (False, True):
        torch.manual_seed(1)
        parts = [torch.randn(2, c, 8, 8, requires_grad=True) for c in widths]
        block.zero_grad()
        out = block.forward_parts(parts) if split else block(torch.cat(parts, 1))
        out.sin().sum().backward()
        results.append((out.detach(), _grads(block, parts)))
    (split_out, split_grads), (whole_out, whole_grads) = results[1], results[0]
    torch.testing.assert_close(split_out, whole_out, rtol=1e-5, atol=1e-5)
    for a, b in zip(split_grads, whole_grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_the_backbone_fuses_two_encoders_as_their_concatenation() -> None:
    space = CartesianSpace((-8.0, -8.0, -2.0), (8.0, 8.0, 6.0), (0.5, 0.5, 8.0))
    config = HourglassConfig(channels=(8, 8, 8), blocks=(2, 1, 1), out_channels=8)
    torch.manual_seed(0)
    backbone = HourglassBackbone(space, [3, 5], config)
    grids = [Grid(torch.randn(2, c, 1, 32, 32), space, Pose.identity(2)) for c in (3, 5)]
    got = backbone(grids, Pose.identity(2)).features
    fused = torch.cat([g.features[:, :, 0] for g in grids], 1)  # one z cell: the BEV maps
    h1 = backbone.stage1(fused)
    h2 = backbone.stage2(h1)
    want = backbone.out(backbone.up2(backbone.up3(backbone.stage3(h2)) + h2) + h1)
    torch.testing.assert_close(got[:, :, 0], want, rtol=1e-5, atol=1e-5)
