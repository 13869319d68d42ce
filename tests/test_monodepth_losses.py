"""monodepth2-style photometric losses: per-pixel minimum reprojection, auto-masking and
multi-scale terms (gsf_model/losses/photometric.py)."""

from __future__ import annotations

import pytest
import torch

from gsf_model.encoders.stereo_warp import warp_right_to_left
from gsf_model.losses.photometric import (
    min_reprojection_loss,
    reprojection_error,
    stereo_multiscale_losses,
)


def _scene(width: int = 20, shift: int = 0) -> torch.Tensor:
    torch.manual_seed(0)
    return torch.rand(1, 3, 12, width + shift)


def test_a_perfectly_warped_pair_gives_zero_photometric_loss() -> None:
    scene = _scene(shift=2)
    left, right = scene[..., :20], scene[..., 2:22]
    reconstruction, inside = warp_right_to_left(right, torch.full((1, 12, 20), 2.0))
    valid = inside.clone()
    valid[..., :3] = False  # SSIM windows at the first valid column reach unwarped pixels
    for identities in ((), (right,)):
        loss, scored = min_reprojection_loss(left, [reconstruction], [valid], identities)
        assert loss.item() == pytest.approx(0.0, abs=1e-6)
        assert bool(scored[..., 3:].all()) and not bool(scored[..., :3].any())
    assert reprojection_error(left, torch.rand_like(left)).mean().item() > 0.05


def test_a_static_pixel_is_masked() -> None:
    """Where the unwarped source already equals the target (static), auto-masking drops the
    pixel; elsewhere the warped source, which matches better, is scored."""
    target = _scene()
    source = target.clone()
    source[..., 10:] = torch.rand(1, 3, 12, 10)  # the right half moved, the left half static
    reconstruction = (target + 0.05 * torch.randn_like(target)).clamp(0, 1)  # a good warp
    loss, scored = min_reprojection_loss(target, [reconstruction], None, [source])
    assert not bool(scored[..., 1:-1, 1:8].any())  # static: masked
    assert bool(scored[..., 1:-1, 12:-1].all())  # moved: the warp scores it
    unmasked, everywhere = min_reprojection_loss(target, [reconstruction])
    assert bool(everywhere.all()) and loss.item() > 0 and unmasked.item() > 0
    # a static image in both views: nothing left to score, a zero (differentiable) loss
    flat = reconstruction.clone().requires_grad_()
    none, nothing = min_reprojection_loss(target, [flat], None, [target])
    assert not bool(nothing.any()) and none.item() == 0.0 and none.requires_grad


def test_the_minimum_picks_the_better_of_two_views() -> None:
    target = _scene()
    other = torch.rand_like(target)
    matching, wrong = target.clone(), other.clone()
    loss, _ = min_reprojection_loss(target, [wrong, matching])
    assert loss.item() == pytest.approx(0.0, abs=1e-6)
    mean, _ = min_reprojection_loss(target, [wrong, matching], minimum=False)
    assert mean.item() > 0.05
    # per pixel: each view matches on one half, the minimum scores ~0 away from the seam
    half_a = torch.cat([target[..., :10], other[..., 10:]], -1)
    half_b = torch.cat([other[..., :10], target[..., 10:]], -1)
    split, _ = min_reprojection_loss(target, [half_a, half_b])
    single, _ = min_reprojection_loss(target, [half_a])
    assert split.item() < 0.2 * single.item()
    # a view that does not see a pixel (outside its image) never wins it
    unseen = torch.zeros_like(target[:, 0], dtype=torch.bool)
    loss, scored = min_reprojection_loss(target, [matching, wrong], [unseen, None])
    assert bool(scored.all()) and loss.item() > 0.05


def test_multiscale_losses_upsample_every_scale_to_full_resolution() -> None:
    scene = _scene(width=32, shift=4)
    left, right = scene[..., :32], scene[..., 4:36]
    true = torch.full((1, 3, 8), 4.0)  # a coarse map (the cost volume's size), image pixels
    wrong = torch.full((1, 3, 8), 1.0)
    one = stereo_multiscale_losses(true, left, right, warp_right_to_left, scales=1)
    three = stereo_multiscale_losses(true, left, right, warp_right_to_left, scales=3)
    bad = stereo_multiscale_losses(wrong, left, right, warp_right_to_left, scales=3)
    # a constant map is the same at every scale; only the border columns' SSIM windows cost
    assert three[0].item() == pytest.approx(one[0].item(), abs=1e-6) and three[1].item() == 0.0
    assert three[0].item() < 0.2 * bad[0].item()
    ramp = torch.linspace(1.0, 6.0, 8).expand(1, 3, 8).clone().requires_grad_()
    photometric, smooth = stereo_multiscale_losses(ramp, left, right, warp_right_to_left, 3)
    (photometric + smooth).backward()
    assert ramp.grad is not None and bool(ramp.grad.abs().sum() > 0) and smooth.item() > 0
    with pytest.raises(ValueError, match="scales"):
        stereo_multiscale_losses(true, left, right, warp_right_to_left, scales=0)
