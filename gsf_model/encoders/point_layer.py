"""A PointNet point layer: linear, batch norm and ReLU over (M, C) point features.

In training on the CPU the batch norm and the ReLU run as numba passes over the points
(`batch_norm_relu`), and the linear's weight gradient is taken in the product order that MKL
runs fast. A PointNet's last layer is only ever pooled per voxel, so `voxel_max_of_parts`
pools inside the batch norm + ReLU pass and never writes the (M, C) output: backward, the
gradient reaches only each voxel's max rows, so the batch norm's reductions are taken over
those (V, C) entries and one dense pass writes the input's gradient (three of the five passes
over the points' features that the batch norm + ReLU, max pooling and their backward took).
The result is `nn.BatchNorm1d`, `nn.ReLU` (and `voxel_max`) to rounding, running statistics
included; in evaluation, on other devices and dtypes, torch's own modules run.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from torch import nn

from gsf_model.encoders.batch_norm_relu import (
    batch_norm_relu_rows,
    batch_statistics,
    fusable,
    scale_shift,
)
from gsf_model.encoders.voxel_pooling import voxel_broadcast_add, voxel_max


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _norm_relu_max(
    y: np.ndarray, scale: np.ndarray, shift: np.ndarray, lengths: np.ndarray
) -> np.ndarray:
    """(V, C) max over each voxel's run of rows of ReLU(y * scale + shift), (M, C) y: the
    max starts from zero, which is the ReLU."""
    out = np.zeros((lengths.shape[0], y.shape[1]), dtype=y.dtype)
    start = 0
    for v in range(lengths.shape[0]):
        best = out[v]
        for i in range(start, start + lengths[v]):
            row = y[np.uint64(i)]
            for c in range(y.shape[1]):
                best[c] = max(best[c], row[c] * scale[c] + shift[c])
        start += lengths[v]
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _norm_relu_max_backward(
    y: np.ndarray,
    lengths: np.ndarray,
    pooled: np.ndarray,
    grad: np.ndarray,
    scale: np.ndarray,
    shift: np.ndarray,
    mean: np.ndarray,
    invstd: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M, C) gradient of y, (C,) float64 of the weight and of the bias, from the (V, C)
    gradient of the pooled maxima.

    A voxel's gradient goes to its rows whose output equals the max, split evenly among
    ties, and only where the max is above zero (at zero the ReLU stops it): as `voxel_max`'s
    backward followed by the ReLU's. The first pass counts the ties and sums their
    normalised inputs a voxel; the second writes every row's gradient (the batch statistics
    reach every row). Selects, not branches, so both loops vectorise.
    """
    voxels, channels = pooled.shape
    rows = y.shape[0]
    zero, one = y.dtype.type(0.0), y.dtype.type(1.0)
    mean32, invstd32 = mean.astype(np.float32), invstd.astype(np.float32)
    share = np.zeros((voxels, channels), dtype=y.dtype)
    ties = np.zeros(channels, dtype=y.dtype)
    tied_normalised = np.zeros(channels, dtype=y.dtype)
    grad_bias = np.zeros(channels)
    grad_weight = np.zeros(channels)  # the sum of the rows' gradient * normalised y
    start = 0
    for v in range(voxels):
        ties[:] = zero
        tied_normalised[:] = zero
        best = pooled[v]
        for i in range(start, start + lengths[v]):
            row = y[np.uint64(i)]
            for c in range(channels):
                tied = row[c] * scale[c] + shift[c] == best[c]
                ties[c] += one if tied else zero
                tied_normalised[c] += (row[c] - mean32[c]) * invstd32[c] if tied else zero
        for c in range(channels):
            if best[c] > zero and ties[c] > zero:
                s = grad[v, c] / ties[c]
                share[v, c] = s
                grad_bias[c] += s * ties[c]
                grad_weight[c] += s * tied_normalised[c]
        start += lengths[v]
    mean_grad = (grad_bias / rows).astype(np.float32)
    mean_projection = (grad_weight / rows).astype(np.float32)
    grad_y = np.empty_like(y)
    start = 0
    for v in range(voxels):
        best, given = pooled[v], share[v]
        for i in range(start, start + lengths[v]):
            row, out_row = y[np.uint64(i)], grad_y[np.uint64(i)]
            for c in range(channels):
                value = row[c]
                g = given[c] if value * scale[c] + shift[c] == best[c] else zero
                normalised = (value - mean32[c]) * invstd32[c]
                out_row[c] = scale[c] * (g - mean_grad[c] - normalised * mean_projection[c])
        start += lengths[v]
    return grad_y, grad_weight, grad_bias


class _NormReLUMax(torch.autograd.Function):
    """(V, C) voxel max of ReLU(batch norm of (M, C) y with its batch statistics)."""

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        y: torch.Tensor,
        weight: torch.Tensor,
        bias: torch.Tensor,
        mean: torch.Tensor,
        invstd: torch.Tensor,
        lengths: torch.Tensor,
    ) -> torch.Tensor:
        scale, shift = scale_shift(weight, bias, mean, invstd)
        pooled = torch.from_numpy(
            _norm_relu_max(y.numpy(), scale.numpy(), shift.numpy(), lengths.numpy())
        )
        ctx.save_for_backward(y, lengths, pooled, scale, shift, mean, invstd)
        return pooled

    @staticmethod
    def backward(
        ctx: torch.autograd.function.FunctionCtx, grad: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, None, None, None]:
        y, lengths, pooled, scale, shift, mean, invstd = ctx.saved_tensors  # type: ignore[attr-defined]
        parts = _norm_relu_max_backward(
            y.numpy(),
            lengths.numpy(),
            pooled.numpy(),
            grad.contiguous().numpy(),
            scale.numpy(),
            shift.numpy(),
            mean.numpy(),
            invstd.numpy(),
        )
        grad_y, grad_weight, grad_bias = (torch.from_numpy(p) for p in parts)
        return grad_y, grad_weight.float(), grad_bias.float(), None, None, None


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

    def voxel_max_of_parts(
        self,
        points: torch.Tensor,
        voxels: torch.Tensor,
        lengths: torch.Tensor,
        voxel_of_point: torch.Tensor,
    ) -> torch.Tensor:
        """(V, C) `voxel_max` over each voxel's run of points of the layer of (M, P + Q)
        features whose first P columns are (M, P) `points` and whose last Q are each point's
        voxel's row of (V, Q) `voxels` (a PointNet's point and pooled features), without
        building them: the linear of the voxel part is taken once a voxel and added to its
        points (`voxel_broadcast_add`: lengths (V,), voxel_of_point (M,), sorted), and in
        training on the CPU the max is taken inside the batch norm + ReLU pass. The same as
        `voxel_max(layer(concatenation))` to rounding."""
        linear, norm = self[0], self[1]
        assert isinstance(linear, nn.Linear) and linear.bias is None
        assert isinstance(norm, nn.BatchNorm1d)
        split = points.shape[1]
        per_point, per_voxel = linear.weight[:, :split], linear.weight[:, split:]
        fused = self._fused(points)
        product = _PointLinear.apply if fused else _plain_linear
        y = voxel_broadcast_add(
            product(points, per_point), product(voxels, per_voxel), lengths, voxel_of_point
        )
        if not fused:
            return voxel_max(self[2](norm(y)), lengths)
        mean, invstd = batch_statistics(norm, y)
        lengths = lengths.contiguous()
        pooled: torch.Tensor = _NormReLUMax.apply(y, norm.weight, norm.bias, mean, invstd, lengths)
        return pooled

    def _fused(self, x: torch.Tensor) -> bool:
        """Whether the numba batch norm + ReLU runs: training on the CPU in float32."""
        linear, norm = self[0], self[1]
        assert isinstance(linear, nn.Linear) and isinstance(norm, nn.BatchNorm1d)
        return linear.bias is None and fusable(norm, x)

    def _norm_relu(self, y: torch.Tensor) -> torch.Tensor:
        """Batch norm (batch statistics, running ones updated) and ReLU of (M, C) `y`."""
        norm = self[1]
        assert isinstance(norm, nn.BatchNorm1d)
        return batch_norm_relu_rows(norm, y)


def _plain_linear(x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    return x @ weight.t()
