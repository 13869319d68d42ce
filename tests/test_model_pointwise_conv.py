"""PointwiseConv2d is nn.Conv2d with a 1x1 kernel: the same outputs and gradients through its
batched product, its state dict, and torch's convolution where the product does not apply."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from gsf_model.pointwise_conv import PointwiseConv2d


@pytest.mark.parametrize(("stride", "bias", "channels_last"), [
    (1, True, False), (1, False, False), (2, False, False), (1, True, True),
])  # fmt: skip
def test_pointwise_conv_is_a_1x1_conv2d(stride: int, bias: bool, channels_last: bool) -> None:
    torch.manual_seed(stride + 2 * bias)
    conv = PointwiseConv2d(6, 5, stride, bias=bias)
    plain = nn.Conv2d(6, 5, 1, stride, bias=bias)
    plain.load_state_dict(conv.state_dict())
    assert list(conv.state_dict()) == list(plain.state_dict())
    x = torch.randn(3, 6, 9, 7)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    grad = torch.randn(3, 5, *((9, 7) if stride == 1 else (5, 4)))
    outputs, grads = [], []
    for module in (conv, plain):
        source = x.clone().requires_grad_(True)
        out = module(source)
        out.backward(grad)
        outputs.append(out)
        grads.append([source.grad, *(p.grad for p in module.parameters())])
    torch.testing.assert_close(outputs[0], outputs[1], rtol=1e-5, atol=1e-6)
    layout = torch.channels_last if channels_last else torch.contiguous_format
    assert outputs[0].is_contiguous(memory_format=layout)
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
