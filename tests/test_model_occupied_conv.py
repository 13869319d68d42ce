"""A convolution of a map scattered into zeros, taken at its occupied cells only, is the dense
convolution: output, the scattered features' gradient and the weight's, at the map's edges
too; the backbone and a PointNet Grid use it and give what the dense maps give."""

from __future__ import annotations

from unittest import mock

import pytest
import torch
from torch import nn

from gsf_model import occupied_conv as occupied_module
from gsf_model.backbone import HourglassBackbone, HourglassConfig, ResidualBlock
from gsf_model.encoders.pointnet import PointNetConfig, PointNetEncoder
from gsf_model.occupied_conv import applies, occupied_conv
from gsf_model.primitives.grid import Grid, Occupancy
from gsf_model.primitives.pose import Pose
from gsf_model.primitives.space import CartesianSpace

torch.set_num_threads(1)


def _scattered(values: torch.Tensor, cells: torch.Tensor, n: int, h: int, w: int) -> torch.Tensor:
    """(N, C, H, W) channels-last map of (K, C) `values` at rows `cells`, zeros elsewhere."""
    c = values.shape[1]
    canvas = values.new_zeros(n * h * w, c).index_put((cells,), values)
    return canvas.view(n, h, w, c).permute(0, 3, 1, 2)


def _cells(n: int, h: int, w: int, count: int, seed: int) -> torch.Tensor:
    """`count` unique cells, the four corners of the first sample among them."""
    corners = torch.tensor([0, w - 1, (h - 1) * w, h * w - 1])
    rest = torch.randperm(n * h * w, generator=torch.Generator().manual_seed(seed))
    rest = rest[~torch.isin(rest, corners)][: count - 4]
    return torch.cat([corners, rest])  # unsorted on purpose: only uniqueness is asked


@pytest.mark.parametrize("kernel", [3, 1, 5])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_occupied_convolution_is_the_dense_one(kernel: int, dtype: torch.dtype) -> None:
    n, c, h, w, o = 3, 5, 11, 9, 4
    torch.manual_seed(0)
    conv = nn.Conv2d(c, o, kernel, 1, kernel // 2, bias=False, dtype=dtype)
    cells = _cells(n, h, w, 40, seed=1)
    values = torch.randn(len(cells), c, dtype=dtype)
    grad = torch.randn(n, o, h, w, dtype=dtype)
    results = []
    for occupied in (False, True):
        conv.zero_grad()
        v = values.clone().requires_grad_(True)
        x = _scattered(v, cells, n, h, w)
        # float64 is served by the dense convolution: the occupied one is called directly
        assert applies(conv, x, Occupancy(cells, v)) == (dtype == torch.float32)
        if occupied:
            out = occupied_conv(v, conv.weight, cells, (n, h, w))
            assert out.is_contiguous(memory_format=torch.channels_last)
        else:
            out = conv(x)
        out.backward(grad)
        assert v.grad is not None and conv.weight.grad is not None
        results.append((out.detach(), v.grad, conv.weight.grad.clone()))
    tolerance = {"rtol": 1e-12, "atol": 1e-12} if dtype == torch.float64 else {}
    for got, want in zip(results[1], results[0], strict=True):
        torch.testing.assert_close(got, want, **tolerance)


def test_it_applies_to_sparse_same_padded_convolutions_only() -> None:
    x = torch.zeros(2, 4, 10, 10)
    few = Occupancy(torch.arange(40), torch.zeros(40, 4))
    many = Occupancy(torch.arange(41), torch.zeros(41, 4))
    assert applies(nn.Conv2d(4, 3, 3, 1, 1, bias=False), x, few)
    assert applies(nn.Conv2d(4, 3, 1, 1, 0, bias=False), x, few)
    assert not applies(nn.Conv2d(4, 3, 3, 1, 1, bias=False), x, many)  # over 20 %
    assert not applies(nn.Conv2d(4, 3, 3, 1, 1, bias=False), x, None)
    assert not applies(nn.Conv2d(4, 3, 3, 1, 1), x, few)  # a bias
    assert not applies(nn.Conv2d(4, 3, 3, 2, 1, bias=False), x, few)  # strided
    assert not applies(nn.Conv2d(4, 3, 3, 1, 0, bias=False), x, few)  # "valid" padding
    assert not applies(nn.Conv2d(4, 3, (3, 1), 1, (1, 0), bias=False), x, few)  # not square
    assert not applies(nn.Conv2d(4, 3, 3, 1, 1, bias=False), x.double(), few)


@pytest.mark.parametrize(("in_channels", "out_channels"), [(6, 4), (4, 4)])  # 4, 4: identity
def test_a_residual_block_of_an_occupied_map_is_the_dense_block(
    in_channels: int, out_channels: int
) -> None:
    n, h, w = 2, 12, 12
    torch.manual_seed(0)
    block = ResidualBlock(in_channels, out_channels)
    cells = _cells(n, h, w, 30, seed=2)
    values = torch.randn(len(cells), in_channels)
    results = []
    for occupied in (False, True):
        block.zero_grad()
        v = values.clone().requires_grad_(True)
        x = _scattered(v, cells, n, h, w)
        with mock.patch.object(
            occupied_module, "occupied_conv", wraps=occupied_module.occupied_conv
        ) as spy:
            out = block.forward_parts([x], [Occupancy(cells, v)]) if occupied else block(x)
        # the body's 3x3 and a projecting shortcut's 1x1 ran at the occupied cells
        projecting = in_channels != out_channels
        assert spy.call_count == (1 + projecting if occupied else 0)
        out.sin().sum().backward()
        assert v.grad is not None
        grads = [p.grad.clone() for p in block.parameters() if p.grad is not None]
        results.append((out.detach(), v.grad, *grads))
    for got, want in zip(results[1], results[0], strict=True):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)


def test_the_backbone_reads_an_occupied_grid_as_its_dense_map() -> None:
    """One encoder Grid with `occupied` (the single-encoder path) and beside a dense one
    (the parts path): the same output and gradients as the Grids without it."""
    space = CartesianSpace((-8.0, -8.0, -2.0), (8.0, 8.0, 6.0), (0.5, 0.5, 8.0))
    config = HourglassConfig(channels=(8, 8, 8), blocks=(1, 1, 1), out_channels=8)
    n, h, w = 2, 32, 32
    cells = _cells(n, h, w, 150, seed=3)
    for widths in ([6], [6, 3]):
        torch.manual_seed(0)
        backbone = HourglassBackbone(space, widths, config)
        values = torch.randn(len(cells), widths[0])
        dense = [torch.randn(n, c, 1, h, w) for c in widths[1:]]
        results = []
        for occupied in (False, True):
            backbone.zero_grad()
            v = values.clone().requires_grad_(True)
            lidar = _scattered(v, cells, n, h, w)[:, :, None]
            occupancy = Occupancy(cells, v) if occupied else None
            grids = [Grid(lidar, space, Pose.identity(n), occupancy)]
            grids += [Grid(d, space, Pose.identity(n)) for d in dense]
            with mock.patch.object(
                occupied_module, "occupied_conv", wraps=occupied_module.occupied_conv
            ) as spy:
                out = backbone(grids, Pose.identity(n)).features
            assert spy.call_count == (2 if occupied else 0)  # stage 1's 3x3 and 1x1
            out.sin().sum().backward()
            assert v.grad is not None
            grads = [p.grad.clone() for p in backbone.parameters() if p.grad is not None]
            results.append((out.detach(), v.grad, *grads))
        # float32 through three stages of batch norm: rounding grows to ~1e-4 of the largest
        for got, want in zip(results[1], results[0], strict=True):
            scale = float(want.abs().max())
            torch.testing.assert_close(got, want, rtol=1e-3, atol=1e-4 * scale)


def test_a_pointnet_pillar_grid_records_its_occupied_columns() -> None:
    """The PointNet's Grid is zero outside `occupied.cells`, holds `occupied.values` there,
    and the values are the voxel features the canvas was scattered from."""
    space = CartesianSpace((-4.0, -4.0, -2.0), (4.0, 4.0, 6.0), (0.5, 0.5, 8.0))
    encoder = PointNetEncoder(space, PointNetConfig(channels=(4, 6)))
    rng = torch.Generator().manual_seed(0)
    coordinates = torch.tensor([[0, 0, 3, 4], [0, 0, 15, 0], [1, 0, 3, 4], [1, 0, 0, 15]])
    inputs = {
        "coordinates": coordinates,
        "batch_size": torch.tensor(2),
        "pose": torch.eye(4)[None].repeat(2, 1, 1),
    }
    features = torch.randn(4, 6, generator=rng)
    grid = encoder.scatter(features, inputs)
    assert grid.occupied is not None
    rows = grid.bev().permute(0, 2, 3, 1).reshape(-1, 6)
    assert torch.equal(rows[grid.occupied.cells], features)
    assert grid.occupied.values is features
    outside = torch.ones(len(rows), dtype=torch.bool)
    outside[grid.occupied.cells] = False
    assert not rows[outside].any()
