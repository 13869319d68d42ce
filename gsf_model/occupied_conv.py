"""Convolution of a BEV map that is zero outside a few occupied cells, on the CPU.

A PointNet canvas holds features only where a voxel is (about a seventh of the tiny LiDAR
config's cells) and is built by a scatter into zeros, so the backbone's first convolutions
(a 3x3 and the shortcut's 1x1, about a tenth of a training step as dense oneDNN convolutions)
spend most of their work on zeros. Here each occupied cell's (C,) features are multiplied once
by all the kernel's taps together (one (K, C) x (C, taps * O) product) and the taps' results
added to the output cells they reach; backward, each cell's taps read the output gradient
there (a gather), and the weight and the features' gradients are two more products. The
features are the ones the map was scattered from (`Grid.occupied`), so their gradient goes to
them directly: the dense map and its (N * X * Y, C) gradient are not involved. The output is
the dense convolution's to rounding.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from torch import nn

from gsf_model.primitives.grid import Occupancy

# above this share of occupied cells the dense convolution is the faster one: a 3x3, 32 -> 16
# channels on 4 x 160 x 160 cells, forward + backward, took 7 / 19 / 35 / 50 ms at 5 / 15 / 30 /
# 45 % occupied against oneDNN's 30 ms whatever the share
MAX_DENSITY = 0.2


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _targets(cells: np.ndarray, x_size: int, y_size: int, kernel: int) -> np.ndarray:
    """(K, kernel * kernel) int64 output row (n * X * Y + x * Y + y) that tap (i, j) of
    occupied input row `cells[k]` reaches (x - i + p, y - j + p, p = kernel // 2), or -1
    where that lies off the map."""
    pad = kernel // 2
    plane = x_size * y_size
    out = np.empty((cells.shape[0], kernel * kernel), dtype=np.int64)
    for k in range(cells.shape[0]):
        cell = cells[k]
        n, rest = cell // plane, cell % plane
        x, y = rest // y_size, rest % y_size
        for i in range(kernel):
            ox = x - i + pad
            for j in range(kernel):
                oy = y - j + pad
                inside = 0 <= ox < x_size and 0 <= oy < y_size
                out[k, i * kernel + j] = n * plane + ox * y_size + oy if inside else -1
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _scatter_taps(taps: np.ndarray, targets: np.ndarray, rows: int) -> np.ndarray:
    """(rows, O) sum of (K, T * O) `taps` into the output rows `targets` (K, T) name."""
    channels = taps.shape[1] // targets.shape[1]
    out = np.zeros((rows, channels), dtype=taps.dtype)
    for k in range(targets.shape[0]):
        for t in range(targets.shape[1]):
            row = targets[k, t]
            if row >= 0:
                target = out[np.uint64(row)]
                for o in range(channels):
                    target[o] += taps[k, t * channels + o]
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _gather_taps(grad: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """(K, T * O) rows of (rows, O) `grad` at `targets` (K, T), zero where -1."""
    channels = grad.shape[1]
    out = np.zeros((targets.shape[0], targets.shape[1] * channels), dtype=grad.dtype)
    for k in range(targets.shape[0]):
        for t in range(targets.shape[1]):
            row = targets[k, t]
            if row >= 0:
                source = grad[np.uint64(row)]
                for o in range(channels):
                    out[k, t * channels + o] = source[o]
    return out


def _rows(x: torch.Tensor) -> torch.Tensor:
    """(N * X * Y, C) rows of a (N, C, X, Y) map (a view of a channels-last one)."""
    n, c, h, w = x.shape
    return x.permute(0, 2, 3, 1).reshape(n * h * w, c)


class _OccupiedConv(torch.autograd.Function):
    """(N, O, X, Y) convolution of the map that holds (K, C) `values` at `cells`."""

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        values: torch.Tensor,
        weight: torch.Tensor,
        cells: torch.Tensor,
        shape: tuple[int, int, int],
    ) -> torch.Tensor:
        n, h, w = shape
        c, out_channels, kernel = values.shape[1], weight.shape[0], weight.shape[2]
        # (C, taps * O): column (i * kernel + j) * O + o holds weight[o, :, i, j]
        taps_weight = weight.permute(1, 2, 3, 0).reshape(c, kernel * kernel * out_channels)
        targets = _targets(cells.contiguous().numpy(), h, w, kernel)
        out = _scatter_taps((values @ taps_weight).numpy(), targets, n * h * w)
        ctx.save_for_backward(values, weight, torch.from_numpy(targets))
        return torch.from_numpy(out).view(n, h, w, out_channels).permute(0, 3, 1, 2)

    @staticmethod
    def backward(
        ctx: torch.autograd.function.FunctionCtx, grad: torch.Tensor
    ) -> tuple[torch.Tensor | None, torch.Tensor | None, None, None]:
        values, weight, targets = ctx.saved_tensors  # type: ignore[attr-defined]
        c, out_channels, kernel = values.shape[1], weight.shape[0], weight.shape[2]
        grad_rows = _rows(grad.contiguous(memory_format=torch.channels_last))
        grad_taps = torch.from_numpy(_gather_taps(grad_rows.numpy(), targets.numpy()))
        taps_weight = weight.permute(1, 2, 3, 0).reshape(c, kernel * kernel * out_channels)
        needs_values, needs_weight = ctx.needs_input_grad[:2]  # type: ignore[attr-defined]
        grad_values = grad_taps @ taps_weight.t() if needs_values else None
        grad_weight = None
        if needs_weight:
            grad_taps_weight = values.t() @ grad_taps  # (C, taps * O)
            grad_weight = grad_taps_weight.view(c, kernel, kernel, out_channels).permute(3, 0, 1, 2)
        return grad_values, grad_weight, None, None


def occupied_conv(
    values: torch.Tensor, weight: torch.Tensor, cells: torch.Tensor, shape: tuple[int, int, int]
) -> torch.Tensor:
    """The stride-1 "same" convolution by (O, C, k, k) `weight` (k odd) of the (N, C, X, Y)
    map (shape = (N, X, Y)) that is zero outside (K,) int64 unique rows `cells`
    (n * X * Y + x * Y + y) and holds (K, C) `values` there. Returns (N, O, X, Y),
    channels-last; backward, the gradients of `values` and `weight`."""
    out: torch.Tensor = _OccupiedConv.apply(values, weight, cells, shape)  # type: ignore[no-untyped-call]
    return out


def applies(conv: nn.Module, x: torch.Tensor, occupancy: Occupancy | None) -> bool:
    """Whether `occupied_conv` serves `conv` of the (N, C, X, Y) map `x` that `occupancy`
    describes (None: no), at its values: a bias-free, square, odd, stride-1, "same"-padded
    convolution of a float32 CPU map with at most MAX_DENSITY of its cells occupied."""
    if occupancy is None or not isinstance(conv, nn.Conv2d) or conv.bias is not None:
        return False
    kernel = conv.kernel_size[0]
    return (
        conv.kernel_size == (kernel, kernel)
        and kernel % 2 == 1
        and conv.padding == (kernel // 2, kernel // 2)
        and conv.stride == (1, 1)
        and conv.dilation == (1, 1)
        and conv.groups == 1
        and conv.padding_mode == "zeros"
        and x.dim() == 4
        and x.device.type == "cpu"
        and x.dtype == torch.float32
        and occupancy.values.dtype == torch.float32
        and len(occupancy.cells) <= MAX_DENSITY * x.shape[0] * x.shape[2] * x.shape[3]
    )
