"""A PointNet point layer: linear, batch norm and ReLU over (M, C) point features.

In training on the CPU the batch norm and the ReLU run as one numba pass over the points
forward (statistics) plus one writing the output, and two backward, instead of torch's
batch norm over an (M, C) input (channels strided across the rows) followed by a separate
ReLU and its backward, and the linear's weight gradient is taken in the product order that
MKL runs fast: together about a fifth of a tiny LiDAR training step went there. The result is
`nn.BatchNorm1d` then `nn.ReLU` to rounding (statistics accumulate in float64), running
statistics included; in evaluation, on other devices and dtypes, torch's own modules run.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from torch import nn

from gsf_model.encoders.voxel_pooling import voxel_broadcast_add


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


class _PointLinear(torch.autograd.Function):
    """(M, O) x @ weight.T of (M, I) points and an (O, I) weight, whose weight gradient is
    computed as (x.T @ grad).T: MKL's single-threaded product for grad.T @ x (what
    torch's linear backward asks for) is ~7x slower at I = 10, O = 16 and 200k points."""

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx, x: torch.Tensor, weight: torch.Tensor
    ) -> torch.Tensor:
        ctx.save_for_backward(x, weight)
        return x @ weight.t()

    @staticmethod
    def backward(
        ctx: torch.autograd.function.FunctionCtx, grad: torch.Tensor
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        x, weight = ctx.saved_tensors  # type: ignore[attr-defined]
        needs_x, needs_weight = ctx.needs_input_grad  # type: ignore[attr-defined]
        grad_x = grad @ weight if needs_x else None
        grad_weight = (x.t() @ grad).t() if needs_weight else None
        return grad_x, grad_weight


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
        scale = (weight.detach().double() * invstd).float()
        shift = (bias.detach().double() - mean * scale.double()).float()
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


class PointLayer(nn.Sequential):
    """Linear (no bias), `nn.BatchNorm1d` and ReLU over (M, in_channels) point features ->
    (M, out_channels); its modules and state dict are those of the plain nn.Sequential."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__(
            nn.Linear(in_channels, out_channels, bias=False),
            nn.BatchNorm1d(out_channels),
            nn.ReLU(inplace=True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        linear = self[0]
        assert isinstance(linear, nn.Linear)
        if not self._fused(x):
            plain: torch.Tensor = super().forward(x)  # type: ignore[no-untyped-call]
            return plain
        return self._norm_relu(_PointLinear.apply(x, linear.weight))  # type: ignore[no-untyped-call]

    def forward_parts(
        self,
        points: torch.Tensor,
        voxels: torch.Tensor,
        lengths: torch.Tensor,
        voxel_of_point: torch.Tensor,
    ) -> torch.Tensor:
        """The layer of (M, P + Q) features whose first P columns are (M, P) `points` and
        whose last Q are each point's voxel's row of (V, Q) `voxels` (a PointNet's point and
        pooled features), without building them: the linear of the voxel part is taken once
        a voxel and added to its points (`voxel_broadcast_add`: lengths (V,), voxel_of_point
        (M,), sorted). The same as forward on the concatenation to rounding, with the
        product over the Q voxel columns done for V rather than M rows."""
        linear = self[0]
        assert isinstance(linear, nn.Linear) and linear.bias is None
        split = points.shape[1]
        per_point, per_voxel = linear.weight[:, :split], linear.weight[:, split:]
        fused = self._fused(points)
        product = _PointLinear.apply if fused else _plain_linear
        y = voxel_broadcast_add(
            product(points, per_point), product(voxels, per_voxel), lengths, voxel_of_point
        )
        if fused:
            return self._norm_relu(y)
        after: torch.Tensor = self[2](self[1](y))
        return after

    def _fused(self, x: torch.Tensor) -> bool:
        """Whether the numba batch norm + ReLU runs: training on the CPU in float32."""
        linear, norm = self[0], self[1]
        assert isinstance(linear, nn.Linear) and isinstance(norm, nn.BatchNorm1d)
        return (
            norm.training
            and norm.affine
            and linear.bias is None
            and x.device.type == "cpu"
            and x.dtype == torch.float32
            and len(x) >= 2
        )

    def _norm_relu(self, y: torch.Tensor) -> torch.Tensor:
        """Batch norm (batch statistics, running ones updated) and ReLU of (M, C) `y`."""
        norm = self[1]
        assert isinstance(norm, nn.BatchNorm1d)
        mean, variance = (torch.from_numpy(m) for m in _moments(y.detach().numpy()))
        if norm.track_running_stats:
            _update_running_statistics(norm, mean, variance, len(y))
        invstd = 1.0 / torch.sqrt(variance + norm.eps)
        out: torch.Tensor = _BatchNormReLU.apply(y, norm.weight, norm.bias, mean, invstd)  # type: ignore[no-untyped-call]
        return out


def _plain_linear(x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    return x @ weight.t()


def _update_running_statistics(
    norm: nn.BatchNorm1d, mean: torch.Tensor, variance: torch.Tensor, rows: int
) -> None:
    """What `nn.BatchNorm1d` does to its buffers in a training forward (the running variance
    takes the unbiased batch variance)."""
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
