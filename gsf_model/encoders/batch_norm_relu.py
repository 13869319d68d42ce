"""Batch norm then ReLU in training as numba passes over (M, C) rows, on the CPU.

torch runs a training batch norm over (M, C) points (channels strided across the rows) and
the ReLU after it as separate operators: statistics, the normalisation, the ReLU, and backward
the ReLU's mask, then the batch norm's two reductions and its input gradient, each a pass over
memory. Here the forward is one pass for the statistics (accumulated in float64) and one
writing the output, and the backward two passes, the ReLU's mask recomputed from the input
rather than stored: with the PointNet's linear layers (`point_layer`) about a fifth of a tiny
LiDAR training step went there. The result is `nn.BatchNorm1d` then `nn.ReLU` to rounding,
running statistics included. (The same passes over a channels-last (N, C, H, W) map's cells,
for the backbone's batch norm + ReLU pairs, were no faster than torch's there: dropped.)
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from torch import nn
from torch.nn.modules.batchnorm import _BatchNorm


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _moments(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(C,) float64 mean and biased variance of each column of (M, C) `x`."""
    rows, channels = x.shape
    total = np.zeros(channels)
    squares = np.zeros(channels)
    for i in range(rows):
        row = x[i]
        for c in range(channels):
            value = np.float64(row[c])
            total[c] += value
            squares[c] += value * value
    mean = total / rows
    return mean, np.maximum(squares / rows - mean * mean, 0.0)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _scale_relu(x: np.ndarray, scale: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """(M, C) max(0, x * scale + shift), float32 scale and shift per column."""
    out = np.empty_like(x)
    zero = np.float32(0.0)
    for i in range(x.shape[0]):
        x_row, out_row = x[i], out[i]
        for c in range(x.shape[1]):
            out_row[c] = max(x_row[c] * scale[c] + shift[c], zero)
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _backward(
    x: np.ndarray,
    grad: np.ndarray,
    scale: np.ndarray,
    shift: np.ndarray,
    mean: np.ndarray,
    invstd: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M, C) gradient of x, (C,) float64 of the weight and of the bias, through the ReLU
    (zero where the output is) and the batch statistics.

    The ReLU's mask is a select, not a branch: with about half the outputs at zero a branch
    mispredicts every other element and stops the loop from vectorising (4x slower).
    """
    rows, channels = x.shape
    zero = np.float32(0.0)
    mean32, invstd32 = mean.astype(np.float32), invstd.astype(np.float32)
    grad_bias = np.zeros(channels)
    grad_weight = np.zeros(channels)  # the sum of grad * normalised x
    for i in range(rows):
        x_row, grad_row = x[i], grad[i]
        for c in range(channels):
            value = x_row[c]
            g = grad_row[c] if value * scale[c] + shift[c] > zero else zero
            grad_bias[c] += g
            grad_weight[c] += g * ((value - mean32[c]) * invstd32[c])
    mean_grad = (grad_bias / rows).astype(np.float32)
    mean_projection = (grad_weight / rows).astype(np.float32)
    grad_x = np.empty_like(x)
    for i in range(rows):
        x_row, grad_row, out_row = x[i], grad[i], grad_x[i]
        for c in range(channels):
            value = x_row[c]
            g = grad_row[c] if value * scale[c] + shift[c] > zero else zero
            normalised = (value - mean32[c]) * invstd32[c]
            out_row[c] = scale[c] * (g - mean_grad[c] - normalised * mean_projection[c])
    return grad_x, grad_weight, grad_bias


class _BatchNormReLU(torch.autograd.Function):
    """ReLU(batch norm of (M, C) x with its batch statistics), weight and bias (C,)."""

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        x: torch.Tensor,
        weight: torch.Tensor,
        bias: torch.Tensor,
        mean: torch.Tensor,
        invstd: torch.Tensor,
    ) -> torch.Tensor:
        scale, shift = scale_shift(weight, bias, mean, invstd)
        ctx.save_for_backward(x, scale, shift, mean, invstd)
        return torch.from_numpy(_scale_relu(x.numpy(), scale.numpy(), shift.numpy()))

    @staticmethod
    def backward(
        ctx: torch.autograd.function.FunctionCtx, grad: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, None, None]:
        x, scale, shift, mean, invstd = ctx.saved_tensors  # type: ignore[attr-defined]
        parts = _backward(
            x.numpy(),
            grad.contiguous().numpy(),
            scale.numpy(),
            shift.numpy(),
            mean.numpy(),
            invstd.numpy(),
        )
        grad_x, grad_weight, grad_bias = (torch.from_numpy(p) for p in parts)
        return grad_x, grad_weight.float(), grad_bias.float(), None, None


def scale_shift(
    weight: torch.Tensor, bias: torch.Tensor, mean: torch.Tensor, invstd: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """(C,) float32 scale and shift of the normalisation: batch norm is x * scale + shift."""
    scale = (weight.detach().double() * invstd).float()
    shift = (bias.detach().double() - mean * scale.double()).float()
    return scale, shift


def fusable(norm: nn.Module, x: torch.Tensor) -> bool:
    """Whether batch norm `norm` + ReLU of `x` runs here: an affine torch batch norm in
    training, on float32 CPU input with more than one value a channel (torch raises for one)."""
    rows = x.numel() // x.shape[1] if x.dim() >= 2 and x.shape[1] else 0
    return (
        isinstance(norm, _BatchNorm)
        and norm.training
        and norm.affine
        and x.device.type == "cpu"
        and x.dtype == torch.float32
        and rows >= 2
    )


def batch_statistics(norm: _BatchNorm, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(C,) float64 batch mean and 1 / std of (M, C) float32 `rows`, with `norm`'s running
    statistics updated as its training forward would."""
    mean, variance = (torch.from_numpy(m) for m in _moments(rows.detach().numpy()))
    if norm.track_running_stats:
        _update_running_statistics(norm, mean, variance, len(rows))
    return mean, 1.0 / torch.sqrt(variance + norm.eps)


def batch_norm_relu_rows(norm: _BatchNorm, rows: torch.Tensor) -> torch.Tensor:
    """ReLU(norm(rows)) in training of (M, C) contiguous float32 rows (`fusable`)."""
    mean, invstd = batch_statistics(norm, rows)
    out: torch.Tensor = _BatchNormReLU.apply(rows, norm.weight, norm.bias, mean, invstd)  # type: ignore[no-untyped-call]
    return out


def _update_running_statistics(
    norm: _BatchNorm, mean: torch.Tensor, variance: torch.Tensor, rows: int
) -> None:
    """What a torch batch norm does to its buffers in a training forward (the running
    variance takes the unbiased batch variance)."""
    assert norm.running_mean is not None and norm.running_var is not None
    assert norm.num_batches_tracked is not None
    with torch.no_grad():
        norm.num_batches_tracked.add_(1)
        # momentum None: a cumulative average
        momentum = norm.momentum
        factor = 1.0 / float(norm.num_batches_tracked) if momentum is None else momentum
        unbiased = variance * (rows / (rows - 1))
        norm.running_mean.mul_(1 - factor).add_(mean.to(norm.running_mean.dtype), alpha=factor)
        norm.running_var.mul_(1 - factor).add_(unbiased.to(norm.running_var.dtype), alpha=factor)
