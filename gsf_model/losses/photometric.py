"""monodepth2-style (Godard et al. 2019) photometric losses for unsupervised stereo depth.

Per source view the reprojection error is the per-pixel 0.85 * (1 - SSIM) / 2 + 0.15 * L1
of the target image against that view warped into it. Per-pixel minimum reprojection takes, at
every pixel, the smallest error over the source views (an occluded or out-of-view pixel in one
view is scored by another) instead of their mean. Auto-masking also scores every source view
unwarped (its identity error): a pixel where an unwarped view already matches at least as well
as every warped one (static relative to the camera, or too far for any disparity) is masked out.
Multi-scale: the loss is the mean over scales of that loss, each scale's disparity upsampled to
the full image size first; the smoothness term of scale s, at that scale's size, weighs 1 / 2^s.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F

from gsf_model.losses.depth import smoothness_loss, ssim

# warps a source view (N, C, H, W) by the target view's disparity (N, H, W) into the target view:
# the warped view and the (N, H, W) bool mask of samples inside the source
Warp = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def reprojection_error(
    target: torch.Tensor, reconstruction: torch.Tensor, alpha: float = 0.85
) -> torch.Tensor:
    """(N, H, W) alpha * (1 - SSIM) / 2 + (1 - alpha) * L1 of two (N, 3, H, W) images in [0, 1],
    averaged over channels; 0 where they agree."""
    l1 = (target - reconstruction).abs().mean(1)
    structure = ((1 - ssim(target, reconstruction)) / 2).clamp(0, 1).mean(1)
    return alpha * structure + (1 - alpha) * l1


def min_reprojection_loss(
    target: torch.Tensor,
    reconstructions: Sequence[torch.Tensor],
    valid: Sequence[torch.Tensor | None] | None = None,
    identities: Sequence[torch.Tensor] = (),
    minimum: bool = True,
    alpha: float = 0.85,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The photometric loss of `target` (N, 3, H, W) against its reconstructions from source
    views (each (N, 3, H, W)) and the (N, H, W) bool mask of the pixels it scores.

    valid: per reconstruction, (N, H, W) bool of pixels it samples inside its view (None: all).
    identities: the unwarped source views; given, a pixel whose smallest identity error is at
    most its warped error is masked (auto-masking). minimum: per-pixel minimum over the
    reconstructions (False: their mean over the valid ones). A pixel no reconstruction sees is
    not scored; with none left the loss is zero (still differentiable).
    """
    if not reconstructions:
        raise ValueError("min_reprojection_loss: expected at least one reconstruction")
    errors = torch.stack([reprojection_error(target, r, alpha) for r in reconstructions], 1)
    masks = [
        torch.ones_like(errors[:, 0], dtype=torch.bool) if v is None else v
        for v in valid or [None] * len(reconstructions)
    ]
    seen = torch.stack(masks, 1)  # (N, S, H, W)
    if minimum:
        per_pixel = torch.where(seen, errors, torch.full_like(errors, float("inf"))).amin(1)
    else:
        count = seen.sum(1).clamp(min=1)
        per_pixel = torch.where(seen, errors, torch.zeros_like(errors)).sum(1) / count
    scored = seen.any(1)
    if identities:
        identity = torch.stack([reprojection_error(target, s, alpha) for s in identities], 1)
        scored &= per_pixel < identity.amin(1).detach()
    if not bool(scored.any()):
        return errors.sum() * 0.0, scored
    return per_pixel[scored].mean(), scored


def stereo_multiscale_losses(
    disparity: torch.Tensor,
    left: torch.Tensor,
    right: torch.Tensor,
    warp: Warp,
    scales: int = 1,
    automask: bool = True,
    minimum: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(photometric, smoothness) of reconstructing `left` from `right` (N, 3, H, W) in [0, 1].

    disparity: (N, h, w) left-view disparity in full-image pixels (any h, w: the predicted
    map's size). Scale s >= 1 is that map 2^s-average-pooled; every scale is upsampled
    (bilinear) to (H, W) for its photometric term; the photometric loss is the mean over scales
    and the smoothness the sum over scales of edge-aware smoothness at each scale's size / 2^s
    (scales narrower than 2 pixels add none).
    warp: right view and disparity -> the right view in the left one (stereo_warp's
    warp_right_to_left). The right view is the only source (the stereo input holds one frame
    per camera, so there are no temporal sources).
    """
    if scales < 1:
        raise ValueError(f"stereo_multiscale_losses: expected scales >= 1, got {scales}")
    height, width = left.shape[-2:]
    photometric = disparity.new_zeros(())
    smooth = disparity.new_zeros(())
    for s in range(scales):
        scaled = (
            disparity if s == 0 else F.avg_pool2d(disparity[:, None], 2**s, ceil_mode=True)[:, 0]
        )
        full = F.interpolate(scaled[:, None], (height, width), mode="bilinear", align_corners=False)
        reconstruction, inside = warp(right, full[:, 0])
        loss, _ = min_reprojection_loss(
            left, [reconstruction], [inside], [right] if automask else (), minimum
        )
        photometric = photometric + loss / scales
        if min(scaled.shape[-2:]) > 1:  # a 1-pixel-wide map has no gradient to smooth
            image = F.interpolate(left, scaled.shape[-2:], mode="area")
            smooth = smooth + smoothness_loss(scaled, image) / 2**s
    return photometric, smooth
