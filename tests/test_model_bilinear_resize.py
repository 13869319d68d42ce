"""Bilinear plane resizing (numba on the CPU) against torch: F.interpolate inside the plane,
grid_sample's zero padding at its edges, and the torch formula other devices run."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from gsf_model.primitives.bilinear_resize import resize_planes


def _positions(source: int, target: int) -> torch.Tensor:
    """A lattice of `target` cells spanning `source` cells exactly, in source cells."""
    return (torch.arange(target, dtype=torch.float64) + 0.5) * source / target - 0.5


@pytest.mark.parametrize(("h", "w", "tx", "ty"), [(8, 6, 10, 9), (9, 12, 4, 5), (5, 5, 5, 5)])
def test_resize_is_grid_sample_with_zero_padding_forward_and_backward(
    h: int, w: int, tx: int, ty: int
) -> None:
    g = torch.Generator().manual_seed(h * w)
    planes = torch.randn(2, 3, h, w, generator=g, dtype=torch.float64).requires_grad_(True)
    grad = torch.randn(2, 3, tx, ty, generator=g, dtype=torch.float64)
    x, y = _positions(h, tx), _positions(w, ty)
    # grid_sample's normalised (W, H) coordinates of the same positions
    grid_x = ((2 * x + 1) / h - 1)[:, None].expand(tx, ty)
    grid_y = ((2 * y + 1) / w - 1)[None, :].expand(tx, ty)
    grid = torch.stack([grid_y, grid_x], -1)[None].expand(2, tx, ty, 2)
    want = F.grid_sample(planes, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    (want_grad,) = torch.autograd.grad(want, planes, grad)
    for dtype in (torch.float64, torch.float32):  # the torch formula, then the numba kernels
        source = planes.detach().to(dtype).requires_grad_(True)
        got = resize_planes(source, x, y)
        (got_grad,) = torch.autograd.grad(got, source, grad.to(dtype))
        atol = 1e-12 if dtype == torch.float64 else 2e-6
        torch.testing.assert_close(got.double(), want, rtol=0, atol=atol)
        torch.testing.assert_close(got_grad.double(), want_grad, rtol=0, atol=atol)


def test_inside_the_plane_it_is_interpolate() -> None:
    planes = torch.randn(1, 4, 16, 16)
    got = resize_planes(planes, _positions(16, 20), _positions(16, 20))
    want = F.interpolate(planes, size=(20, 20), mode="bilinear", align_corners=False)
    # the outer ring of outputs lies beyond the first/last centre: zero padding there
    torch.testing.assert_close(got[..., 1:-1, 1:-1], want[..., 1:-1, 1:-1], atol=1e-5, rtol=0)
