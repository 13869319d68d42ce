"""Bilinear resampling of feature planes at a lattice of source positions, zeros outside.

`resize_planes` samples every (H, W) plane of an (N, P, H, W) tensor at the positions x (X,)
along H and y (Y,) along W, in source cells (centres at integers), blending with the zero
outside the plane as grid_sample does (zero padding): a position half a cell beyond the
first centre keeps half its weight. Bilinear weights are separable, so each output is two
two-tap blends, one per axis, and their weights (the zero padding folded in) are computed
once per axis. On the CPU numba runs both blends, forward and backward, plane by plane; torch's
`interpolate` followed by the edge scaling took 8x as long on the fusion config's camera
Grid (its backward, a scatter over the 4 taps of every output, most of it). Elsewhere the
torch formula runs.
"""

from __future__ import annotations

import numba
import numpy as np
import torch


def axis_taps(
    positions: torch.Tensor, size: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The two source cells and their weights for (T,) positions along an axis of `size`
    cells: (T,) int64 lower and upper cell, (T,) float32 weights (zero beyond the ends)."""
    u = positions.to(torch.float64)
    clamped = u.clamp(0.0, size - 1.0)
    lower = clamped.floor().to(torch.int64)
    upper = (lower + 1).clamp(max=size - 1)
    upper_weight = clamped - lower.to(torch.float64)
    # grid_sample's zero padding: what lies beyond the first or last centre blends with 0
    kept = 1.0 - torch.relu(-u) - torch.relu(u - (size - 1))
    return lower, upper, (1.0 - upper_weight) * kept, upper_weight * kept


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _forward(
    planes: np.ndarray,
    x_lower: np.ndarray,
    x_upper: np.ndarray,
    x_w0: np.ndarray,
    x_w1: np.ndarray,
    y_lower: np.ndarray,
    y_upper: np.ndarray,
    y_w0: np.ndarray,
    y_w1: np.ndarray,
) -> np.ndarray:
    """(N, P, X, Y) samples of (N, P, H, W) planes: the blend along W, then along H."""
    n, p, h = planes.shape[:3]
    tx, ty = x_lower.shape[0], y_lower.shape[0]
    out = np.empty((n, p, tx, ty), dtype=planes.dtype)
    rows = np.empty((h, ty), dtype=planes.dtype)
    for i in range(n):
        for j in range(p):
            plane = planes[i, j]
            for a in range(h):
                source, row = plane[a], rows[a]
                for b in range(ty):
                    row[b] = y_w0[b] * source[y_lower[b]] + y_w1[b] * source[y_upper[b]]
            target = out[i, j]
            for k in range(tx):
                low, high, result = rows[x_lower[k]], rows[x_upper[k]], target[k]
                w0, w1 = x_w0[k], x_w1[k]
                for b in range(ty):
                    result[b] = w0 * low[b] + w1 * high[b]
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _backward(
    grad: np.ndarray,
    h: int,
    w: int,
    x_lower: np.ndarray,
    x_upper: np.ndarray,
    x_w0: np.ndarray,
    x_w1: np.ndarray,
    y_lower: np.ndarray,
    y_upper: np.ndarray,
    y_w0: np.ndarray,
    y_w1: np.ndarray,
) -> np.ndarray:
    """(N, P, H, W) gradient of the planes from the (N, P, X, Y) gradient of the samples:
    the two blends transposed, in the reverse order."""
    n, p, tx, ty = grad.shape
    out = np.zeros((n, p, h, w), dtype=grad.dtype)
    rows = np.empty((h, ty), dtype=grad.dtype)
    for i in range(n):
        for j in range(p):
            rows[:] = 0.0
            source = grad[i, j]
            for k in range(tx):
                g, low, high = source[k], rows[x_lower[k]], rows[x_upper[k]]
                w0, w1 = x_w0[k], x_w1[k]
                for b in range(ty):
                    low[b] += w0 * g[b]
                    high[b] += w1 * g[b]
            plane = out[i, j]
            for a in range(h):
                row, target = rows[a], plane[a]
                for b in range(ty):
                    target[y_lower[b]] += y_w0[b] * row[b]
                    target[y_upper[b]] += y_w1[b] * row[b]
    return out


class _Resize(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        planes: torch.Tensor,
        *taps: torch.Tensor,
    ) -> torch.Tensor:
        ctx.shape = planes.shape[2:]  # type: ignore[attr-defined]
        ctx.save_for_backward(*taps)
        arrays = [t.numpy() for t in taps]
        return torch.from_numpy(_forward(planes.detach().contiguous().numpy(), *arrays))

    @staticmethod
    def backward(
        ctx: torch.autograd.function.FunctionCtx, grad: torch.Tensor
    ) -> tuple[torch.Tensor | None, ...]:
        taps = [t.numpy() for t in ctx.saved_tensors]  # type: ignore[attr-defined]
        h, w = ctx.shape  # type: ignore[attr-defined]
        planes = _backward(grad.contiguous().numpy(), h, w, *taps)
        return (torch.from_numpy(planes), *([None] * len(taps)))


def resize_planes(planes: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """(N, P, X, Y) bilinear samples of (N, P, H, W) `planes` at source positions x (X,)
    along H and y (Y,) along W (cells, centres at integers), zeros outside the plane."""
    h, w = planes.shape[2:]
    x_taps, y_taps = axis_taps(x, h), axis_taps(y, w)
    if planes.device.type == "cpu" and planes.dtype == torch.float32:
        taps = [t.float() if t.is_floating_point() else t for t in (*x_taps, *y_taps)]
        out: torch.Tensor = _Resize.apply(planes, *taps)  # type: ignore[no-untyped-call]
        return out
    return _torch_resize(planes, x_taps, y_taps)


def _torch_resize(
    planes: torch.Tensor, x_taps: tuple[torch.Tensor, ...], y_taps: tuple[torch.Tensor, ...]
) -> torch.Tensor:
    """The same two blends in torch (other devices, other dtypes)."""
    lower, upper, w0, w1 = (t.to(planes.device) for t in y_taps)
    dtype = planes.dtype
    rows = planes[..., lower] * w0.to(dtype) + planes[..., upper] * w1.to(dtype)
    lower, upper, w0, w1 = (t.to(planes.device) for t in x_taps)
    return rows[..., lower, :] * w0.to(dtype)[:, None] + rows[..., upper, :] * w1.to(dtype)[:, None]
