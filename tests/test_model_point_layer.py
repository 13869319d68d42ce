"""The PointNet point layer (numba batch norm + ReLU in training) is torch's modules to
rounding: outputs, gradients, running statistics, and the state dict."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from gsf_model.encoders.point_layer import PointLayer
from gsf_model.encoders.voxel_pooling import voxel_max


def _layers(seed: int, momentum: float | None = 0.1) -> tuple[PointLayer, nn.Sequential]:
    torch.manual_seed(seed)
    layer = PointLayer(10, 16)
    norm = layer[1]
    assert isinstance(norm, nn.BatchNorm1d)
    norm.momentum = momentum
    with torch.no_grad():
        norm.weight.uniform_(0.5, 1.5)
        norm.bias.uniform_(-0.3, 0.3)
    # the reference in float64: torch's float32 batch norm over 100k rows is itself off by
    # ~1e-5 (its sums run in float32); the layer's run in float64
    return layer, nn.Sequential(*copy.deepcopy(list(layer))).double()


def _step(
    layer: nn.Module, x: torch.Tensor, grad: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
    x = x.clone().requires_grad_(True)
    layer.zero_grad()
    out = layer(x)
    out.backward(grad)
    assert x.grad is not None
    return out.detach(), x.grad, [p.grad for p in layer.parameters() if p.grad is not None]


@pytest.mark.parametrize("momentum", [0.1, None])
def test_training_matches_batch_norm_and_relu(momentum: float | None) -> None:
    layer, reference = _layers(0, momentum)
    g = torch.Generator().manual_seed(1)
    for rows in (100_000, 37):  # two steps: the running statistics move twice
        x = torch.randn(rows, 10, generator=g) * 3.0 + 1.0
        grad = torch.randn(rows, 16, generator=g)
        got = _step(layer, x, grad)
        want = _step(reference, x.double(), grad.double())
        for a, b in zip((got[0], got[1], *got[2]), (want[0], want[1], *want[2]), strict=True):
            scale = float(b.abs().max())
            torch.testing.assert_close(a.double(), b, rtol=0, atol=2e-5 * scale)
    assert torch.equal(got[0] >= 0, torch.ones_like(got[0], dtype=torch.bool))
    for name, buffer in reference[1].named_buffers():
        mine = dict(layer[1].named_buffers())[name]
        torch.testing.assert_close(mine.double(), buffer.double(), rtol=1e-5, atol=1e-6)


def test_evaluation_is_torchs_modules() -> None:
    layer, reference = _layers(2)
    layer.eval()
    reference = reference.float().eval()
    x = torch.randn(500, 10)
    assert torch.equal(layer(x), reference(x))


def test_state_dict_is_the_plain_sequentials() -> None:
    layer, reference = _layers(3)
    assert list(layer.state_dict()) == list(reference.state_dict())
    plain = nn.Sequential(nn.Linear(10, 16, bias=False), nn.BatchNorm1d(16), nn.ReLU())
    plain.load_state_dict(layer.state_dict())


def test_one_point_in_training_is_refused_as_torch_refuses() -> None:
    layer, _ = _layers(4)
    with pytest.raises(ValueError, match="more than 1 value per channel"):
        layer(torch.randn(1, 10))


@pytest.mark.parametrize("training", [True, False])
def test_voxel_max_of_parts_is_the_pooled_layer_of_the_concatenation(training: bool) -> None:
    """voxel_max_of_parts(points, voxels, ...) is voxel_max of the layer of [points,
    voxels[voxel_of_point]] to rounding, forward and backward (inputs and weights), in
    training (the numba pooling inside the batch norm + ReLU) and in evaluation (torch's
    modules), with the same running statistics after; rows that tie for a voxel's max
    (duplicate points) share its gradient as voxel_max's backward shares it."""
    torch.manual_seed(3)
    layer = PointLayer(16 + 8, 32)
    twin = copy.deepcopy(layer)
    layer.train(training)
    twin.train(training)
    g = torch.Generator().manual_seed(4)
    lengths = torch.randint(1, 9, (500,), generator=g)
    voxel_of_point = torch.repeat_interleave(torch.arange(500), lengths)
    points = torch.randn(int(lengths.sum()), 16, generator=g)
    starts = torch.cumsum(lengths, 0) - lengths
    twice = starts[lengths >= 2][::2]  # every other voxel of 2+ points: its first point twice
    points[twice + 1] = points[twice]
    points.requires_grad_(True)
    voxels = torch.randn(500, 8, generator=g).requires_grad_(True)
    grad = torch.randn(500, 32, generator=g)
    pooled = layer.voxel_max_of_parts(points, voxels, lengths, voxel_of_point)
    pooled.backward(grad)
    got = [pooled.detach(), points.grad, voxels.grad, *(p.grad for p in layer.parameters())]
    points.grad, voxels.grad = None, None
    whole = voxel_max(twin(torch.cat([points, voxels[voxel_of_point]], dim=1)), lengths)
    whole.backward(grad)
    want = [whole.detach(), points.grad, voxels.grad, *(p.grad for p in twin.parameters())]
    for a, b in zip(got, want, strict=True):
        assert a is not None and b is not None
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5 * float(b.abs().max()))
    assert points.grad is not None
    # a duplicated point's two rows share: equal gradients, each half of a lone row's
    torch.testing.assert_close(got[1][twice], got[1][twice + 1])
    for (name, mine), (_, theirs) in zip(
        layer[1].named_buffers(), twin[1].named_buffers(), strict=True
    ):
        torch.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-6, msg=name)
