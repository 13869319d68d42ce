"""Per-voxel max pooling and its broadcast (numba on the CPU) against torch's own operators."""

from __future__ import annotations

import pytest
import torch

from gsf_model.encoders.voxel_pooling import voxel_broadcast, voxel_broadcast_add, voxel_max

# runs of 3, 0 (an empty voxel), 5, 1 and 7 points
LENGTHS = torch.tensor([3, 0, 5, 1, 7])


def _runs(lengths: torch.Tensor) -> torch.Tensor:
    return torch.repeat_interleave(torch.arange(len(lengths)), lengths)


def _plain_max(h: torch.Tensor, lengths: torch.Tensor, grad: torch.Tensor) -> tuple:
    """The plain formula, voxel by voxel: each run's max starting from zero, and the gradient
    of each run's max shared evenly by the points equal to it (none below zero)."""
    pooled = torch.zeros(len(lengths), h.shape[1])
    grad_h = torch.zeros_like(h)
    start = 0
    for v, n in enumerate(lengths.tolist()):
        run = h[start : start + n]
        if n:
            pooled[v] = run.max(0).values.clamp(min=0)
            winners = run == pooled[v]
            grad_h[start : start + n] = winners * grad[v] / winners.sum(0).clamp(min=1)
        start += n
    return pooled, grad_h


def _features(seed: int, ties: bool) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    h = torch.relu(torch.randn(int(LENGTHS.sum()), 6, generator=g))  # zeros tie in every run
    if ties:  # positive ties too: run 2's first two points equal
        h[3:5] = h[3]
    return h


@pytest.mark.parametrize("ties", [False, True])
def test_voxel_max_is_the_plain_formula_forward_and_backward(ties: bool) -> None:
    h = _features(0, ties).requires_grad_(True)
    grad = torch.randn(len(LENGTHS), 6, generator=torch.Generator().manual_seed(1))
    got = voxel_max(h, LENGTHS)
    (got_grad,) = torch.autograd.grad(got, h, grad)
    want, want_grad = _plain_max(h.detach(), LENGTHS, grad)
    assert torch.equal(got, want)
    assert torch.equal(got[1], torch.zeros(6))  # the empty voxel pools to zero
    torch.testing.assert_close(got_grad, want_grad, rtol=0, atol=1e-7)


def test_voxel_max_splits_a_tie_whatever_the_gradient_sign() -> None:
    """torch's segment_reduce backward splits a tie's gradient only when it is positive (on
    the CPU, torch 2.13); the pooling splits it whatever its sign."""
    h = torch.tensor([[2.0], [2.0], [1.0]], requires_grad=True)
    for sign in (1.0, -1.0):
        (grad,) = torch.autograd.grad(voxel_max(h, torch.tensor([3])), h, torch.tensor([[sign]]))
        assert grad[:, 0].tolist() == [sign / 2, sign / 2, 0.0]


def test_voxel_max_of_negative_features_is_zero_without_gradient() -> None:
    h = -torch.rand(4, 3).requires_grad_(True)
    pooled = voxel_max(h, torch.tensor([4]))
    (grad,) = torch.autograd.grad(pooled, h, torch.ones(1, 3))
    assert torch.equal(pooled, torch.zeros(1, 3)) and torch.equal(grad, torch.zeros(4, 3))


def test_voxel_broadcast_is_an_index_and_its_gradient_a_sum_per_voxel() -> None:
    g = torch.Generator().manual_seed(2)
    pooled = torch.randn(len(LENGTHS), 6, generator=g).requires_grad_(True)
    grad = torch.randn(int(LENGTHS.sum()), 6, generator=g)
    got = voxel_broadcast(pooled, LENGTHS, _runs(LENGTHS))
    (got_grad,) = torch.autograd.grad(got, pooled, grad)
    want = pooled[_runs(LENGTHS)]
    (want_grad,) = torch.autograd.grad(want, pooled, grad)
    assert torch.equal(got, want)
    torch.testing.assert_close(got_grad, want_grad, rtol=0, atol=1e-6)
    assert torch.equal(got_grad[1], torch.zeros(6))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])  # numba, then torch's
def test_voxel_broadcast_add_is_points_plus_the_index(dtype: torch.dtype) -> None:
    g = torch.Generator().manual_seed(5)
    points = torch.randn(int(LENGTHS.sum()), 6, generator=g, dtype=dtype).requires_grad_(True)
    pooled = torch.randn(len(LENGTHS), 6, generator=g, dtype=dtype).requires_grad_(True)
    grad = torch.randn(len(points), 6, generator=g, dtype=dtype)
    got = voxel_broadcast_add(points, pooled, LENGTHS, _runs(LENGTHS))
    got_grads = torch.autograd.grad(got, (points, pooled), grad)
    want = points + pooled[_runs(LENGTHS)]
    want_grads = torch.autograd.grad(want, (points, pooled), grad)
    assert torch.equal(got, want)
    for a, b in zip(got_grads, want_grads, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6)


def test_other_dtypes_take_torchs_operators() -> None:
    """float64 (as on a device without the kernels) gives the same values through torch."""
    h = _features(3, ties=False).double().requires_grad_(True)
    want = torch.segment_reduce(h, "max", lengths=LENGTHS, axis=0, unsafe=True, initial=0.0)
    torch.testing.assert_close(voxel_max(h, LENGTHS), want)
    pooled = torch.randn(len(LENGTHS), 2, dtype=torch.float64)
    assert torch.equal(voxel_broadcast(pooled, LENGTHS, _runs(LENGTHS)), pooled[_runs(LENGTHS)])
