"""Per-voxel max pooling of point features and its broadcast back to the points.

The points are sorted voxel by voxel, so voxel v owns the run of `lengths[v]` rows after the
runs of the voxels before it. On the CPU both operations and their gradients are numba loops
over those runs (a row is C contiguous floats); torch's `segment_reduce` walks each channel of
a run with a stride of C and its backward compares every point twice, which made the two
poolings a tenth of a tiny LiDAR training step. Elsewhere (CUDA) torch's own operators run.
"""

from __future__ import annotations

import numba
import numpy as np
import torch

# The kernels below index with unsigned integers where the index is known to be >= 0: numba
# then drops its negative-index wraparound checks from the inner loops.


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _max_kernel(h: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """(V, C) max of each run of rows of (M, C) `h`, starting from zero (an empty run, or one
    below zero, gives 0)."""
    out = np.zeros((lengths.shape[0], h.shape[1]), dtype=h.dtype)
    start = 0
    for v in range(lengths.shape[0]):
        best = out[v]
        for i in range(start, start + lengths[v]):
            row = h[np.uint64(i)]
            for c in range(h.shape[1]):
                best[c] = max(best[c], row[c])
        start += lengths[v]
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _max_backward_kernel(
    h: np.ndarray, lengths: np.ndarray, out: np.ndarray, grad: np.ndarray
) -> np.ndarray:
    """(M, C) gradient of the points: each run's gradient to the rows equal to its max, split
    evenly among them (a run's zero start receives none).

    Both passes are branch-free selects over whole rows, so they vectorise: the ReLU's zeros
    tie in about half the (voxel, channel) pairs, and a loop that looked for the tied rows
    channel by channel took 4x as long.
    """
    voxels, channels = lengths.shape[0], h.shape[1]
    share = np.zeros((voxels, channels), dtype=h.dtype)
    zero, one = h.dtype.type(0.0), h.dtype.type(1.0)
    start = 0
    for v in range(voxels):
        ties = share[v]
        for i in range(start, start + lengths[v]):
            row = h[np.uint64(i)]
            for c in range(channels):
                ties[c] += one if row[c] == out[v, c] else zero
        for c in range(channels):
            ties[c] = grad[v, c] / ties[c] if ties[c] > zero else zero
        start += lengths[v]
    grad_h = np.empty(h.shape, dtype=h.dtype)
    start = 0
    for v in range(voxels):
        for i in range(start, start + lengths[v]):
            row, grad_row = h[np.uint64(i)], grad_h[np.uint64(i)]
            for c in range(channels):
                grad_row[c] = share[v, c] if row[c] == out[v, c] else zero
        start += lengths[v]
    return grad_h


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _broadcast_kernel(pooled: np.ndarray, lengths: np.ndarray, rows: int) -> np.ndarray:
    """(rows, C): each voxel's (C,) row of `pooled` repeated for each of its points."""
    out = np.empty((rows, pooled.shape[1]), dtype=pooled.dtype)
    start = 0
    for v in range(lengths.shape[0]):
        source = pooled[v]
        for i in range(start, start + lengths[v]):
            row = out[np.uint64(i)]
            for c in range(pooled.shape[1]):
                row[c] = source[c]
        start += lengths[v]
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _broadcast_add_kernel(
    points: np.ndarray, pooled: np.ndarray, lengths: np.ndarray
) -> np.ndarray:
    """(M, C) `points` plus each point's voxel's (C,) row of `pooled`, in one pass."""
    out = np.empty_like(points)
    start = 0
    for v in range(lengths.shape[0]):
        source = pooled[v]
        for i in range(start, start + lengths[v]):
            row, out_row = points[np.uint64(i)], out[np.uint64(i)]
            for c in range(points.shape[1]):
                out_row[c] = row[c] + source[c]
        start += lengths[v]
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _run_sum_kernel(values: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """(V, C) sum of each run of rows of (M, C) `values` (0 for an empty run)."""
    out = np.zeros((lengths.shape[0], values.shape[1]), dtype=values.dtype)
    start = 0
    for v in range(lengths.shape[0]):
        total = out[v]
        for i in range(start, start + lengths[v]):
            row = values[np.uint64(i)]
            for c in range(values.shape[1]):
                total[c] += row[c]
        start += lengths[v]
    return out


def _on_cpu(*tensors: torch.Tensor) -> bool:
    """The numba kernels serve float32 features on the CPU."""
    return all(t.device.type == "cpu" for t in tensors) and tensors[0].dtype == torch.float32


def _numpy(tensor: torch.Tensor) -> np.ndarray:
    return tensor.detach().contiguous().numpy()


class _VoxelMax(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx, h: torch.Tensor, lengths: torch.Tensor
    ) -> torch.Tensor:
        pooled = torch.from_numpy(_max_kernel(_numpy(h), _numpy(lengths)))
        ctx.save_for_backward(h, lengths, pooled)
        return pooled

    @staticmethod
    def backward(
        ctx: torch.autograd.function.FunctionCtx, grad: torch.Tensor
    ) -> tuple[torch.Tensor, None]:
        h, lengths, pooled = ctx.saved_tensors  # type: ignore[attr-defined]
        parts = (h, lengths, pooled, grad)
        return torch.from_numpy(_max_backward_kernel(*(_numpy(t) for t in parts))), None


class _VoxelBroadcast(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        pooled: torch.Tensor,
        lengths: torch.Tensor,
        rows: int,
    ) -> torch.Tensor:
        ctx.save_for_backward(lengths)
        return torch.from_numpy(_broadcast_kernel(_numpy(pooled), _numpy(lengths), rows))

    @staticmethod
    def backward(
        ctx: torch.autograd.function.FunctionCtx, grad: torch.Tensor
    ) -> tuple[torch.Tensor, None, None]:
        (lengths,) = ctx.saved_tensors  # type: ignore[attr-defined]
        return torch.from_numpy(_run_sum_kernel(_numpy(grad), _numpy(lengths))), None, None


def voxel_max(h: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """(V, C) max of (M, C) point features over each voxel's run of `lengths[v]` rows.

    lengths: (V,) int64 summing to M. The max starts from zero, so a run of features below
    zero (none after ReLU) or an empty voxel pools to 0. The gradient goes to the row holding
    the max, split evenly where rows tie for it; after ReLU they tie only at zero, where
    ReLU's backward zeroes the gradient whichever rows receive it.
    """
    if _on_cpu(h, lengths):
        pooled: torch.Tensor = _VoxelMax.apply(h, lengths)  # type: ignore[no-untyped-call]
        return pooled
    return torch.segment_reduce(h, "max", lengths=lengths, axis=0, unsafe=True, initial=0.0)


def voxel_broadcast_add(
    points: torch.Tensor,
    pooled: torch.Tensor,
    lengths: torch.Tensor,
    voxel_of_point: torch.Tensor,
) -> torch.Tensor:
    """(M, C) `points` + `voxel_broadcast(pooled, lengths, voxel_of_point)`, without the
    broadcast's (M, C) intermediate: one pass over the points instead of three."""
    if _on_cpu(points, pooled, lengths):
        out: torch.Tensor = _VoxelBroadcastAdd.apply(points, pooled, lengths)  # type: ignore[no-untyped-call]
        return out
    return points + pooled[voxel_of_point]


def voxel_broadcast(
    pooled: torch.Tensor, lengths: torch.Tensor, voxel_of_point: torch.Tensor
) -> torch.Tensor:
    """(M, C): row v of (V, C) `pooled` for each of voxel v's `lengths[v]` points, i.e.
    `pooled[voxel_of_point]` ((M,) int64, sorted); its gradient sums each voxel's rows."""
    if _on_cpu(pooled, lengths):
        rows = len(voxel_of_point)
        out: torch.Tensor = _VoxelBroadcast.apply(pooled, lengths, rows)  # type: ignore[no-untyped-call]
        return out
    return pooled[voxel_of_point]


class _VoxelBroadcastAdd(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        points: torch.Tensor,
        pooled: torch.Tensor,
        lengths: torch.Tensor,
    ) -> torch.Tensor:
        ctx.save_for_backward(lengths)
        parts = (points, pooled, lengths)
        return torch.from_numpy(_broadcast_add_kernel(*(_numpy(t) for t in parts)))

    @staticmethod
    def backward(
        ctx: torch.autograd.function.FunctionCtx, grad: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, None]:
        (lengths,) = ctx.saved_tensors  # type: ignore[attr-defined]
        return grad, torch.from_numpy(_run_sum_kernel(_numpy(grad), _numpy(lengths))), None
