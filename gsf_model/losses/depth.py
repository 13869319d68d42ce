"""Auxiliary depth losses of the stereo encoders.

Supervised: a smooth-L1 penalty on predicted depth at pixels where a LiDAR point projects
(the target image holds the nearest point's depth there, 0 elsewhere). Unsupervised
(monodepth2-like): the left image reconstructed from the right one through the predicted
disparity should match the left image, scored by 0.85 * (1 - SSIM) / 2 + 0.15 * L1 per pixel,
plus a small edge-aware smoothness term on the mean-normalised disparity.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

SSIM_C1 = 0.01**2  # stabilisers of SSIM for images in [0, 1]
SSIM_C2 = 0.03**2


def supervised_depth_loss(
    depth: torch.Tensor, target: torch.Tensor, max_depth: float | None = None
) -> torch.Tensor:
    """Mean smooth-L1 (metres) of depth (N, H, W) against target (N, H, W), over pixels with a
    target (> 0, and <= max_depth when given); zero (still differentiable) when none has one."""
    valid = target > 0
    if max_depth is not None:
        valid &= target <= max_depth
    if not bool(valid.any()):
        return depth.sum() * 0.0
    return F.smooth_l1_loss(depth[valid], target[valid].to(depth.dtype))


def window_mean_3x3(x: torch.Tensor) -> torch.Tensor:
    """(..., H - 2, W - 2) mean of every 3x3 window of x (..., H, W): avg_pool2d(x, 3, 1).

    Summed as three shifted views a dimension: on the CPU this is about 9x faster forward and
    4x forward + backward than avg_pool2d at the stereo configs' image size, and equal to it up
    to float rounding.
    """
    rows = x[..., :-2] + x[..., 1:-1] + x[..., 2:]
    return (rows[..., :-2, :] + rows[..., 1:-1, :] + rows[..., 2:, :]) / 9


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """(N, C, H, W) per-pixel SSIM of two (N, C, H, W) images in [0, 1] over 3x3 windows
    (reflection-padded), in [-1, 1]; 1 where the images agree."""
    x = F.pad(x, (1, 1, 1, 1), mode="reflect")
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x, mu_y = window_mean_3x3(x), window_mean_3x3(y)
    var_x = window_mean_3x3(x * x) - mu_x**2
    var_y = window_mean_3x3(y * y) - mu_y**2
    cov = window_mean_3x3(x * y) - mu_x * mu_y
    numerator = (2 * mu_x * mu_y + SSIM_C1) * (2 * cov + SSIM_C2)
    denominator = (mu_x**2 + mu_y**2 + SSIM_C1) * (var_x + var_y + SSIM_C2)
    return numerator / denominator


def photometric_loss(
    target: torch.Tensor,
    reconstruction: torch.Tensor,
    mask: torch.Tensor | None = None,
    alpha: float = 0.85,
) -> torch.Tensor:
    """Mean over (masked) pixels of alpha * (1 - SSIM) / 2 + (1 - alpha) * |target - recon|.

    target, reconstruction: (N, 3, H, W) in [0, 1]; mask: (N, H, W) bool, pixels to score.
    Zero for a perfect reconstruction.
    """
    l1 = (target - reconstruction).abs().mean(1)
    structure = ((1 - ssim(target, reconstruction)) / 2).clamp(0, 1).mean(1)
    per_pixel = alpha * structure + (1 - alpha) * l1
    if mask is None:
        return per_pixel.mean()
    if not bool(mask.any()):
        return per_pixel.sum() * 0.0
    return per_pixel[mask].mean()


def smoothness_loss(disparity: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware first-order smoothness of disparity (N, H, W) (normalised by its mean per
    image), down-weighted where image (N, 3, H, W) has gradients."""
    d = disparity / disparity.mean((1, 2), keepdim=True).clamp(min=1e-6)
    dx = (d[:, :, 1:] - d[:, :, :-1]).abs()
    dy = (d[:, 1:] - d[:, :-1]).abs()
    ix = (image[..., 1:] - image[..., :-1]).abs().mean(1)
    iy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(1)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()
