"""Rectified-stereo geometry: baseline from calibration, disparity of depth, and the horizontal
warp that brings the right view's pixels (or features) to the left view.

For a rectified pair, a point at depth z (metres, left camera frame) seen at left pixel u is at
right pixel u - d with disparity d = fx * baseline / z (pixels), baseline = the right camera's
x in the left camera's frame (OpenCV, x right).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# rotation between the two cameras a pair may have and still count as rectified (radians)
_RECTIFIED_TOLERANCE = 1e-3


def stereo_baseline(ego_from_left: torch.Tensor, ego_from_right: torch.Tensor) -> torch.Tensor:
    """(N,) baselines in metres of (N, 4, 4) camera poses; raises unless the pair is rectified
    (parallel axes, right camera to the right of the left one along the left camera's x)."""
    left_from_right: torch.Tensor = torch.linalg.solve(ego_from_left, ego_from_right)
    rotation = left_from_right[:, :3, :3]
    eye = torch.eye(3, dtype=rotation.dtype, device=rotation.device)
    offset = left_from_right[:, :3, 3]
    baseline = offset[:, 0]
    if (
        torch.any((rotation - eye).abs() > _RECTIFIED_TOLERANCE)
        or torch.any(
            offset[:, 1:].abs() > _RECTIFIED_TOLERANCE * baseline.abs().clamp(min=1.0)[:, None]
        )
        or torch.any(baseline <= 0)
    ):
        raise ValueError(
            "stereo: the cameras are not a rectified pair with the right camera at +x of the "
            f"left one (left_from_right translations {offset.tolist()}); check the order of the "
            "encoder's cameras"
        )
    return baseline


def disparity_of_depth(
    depth: torch.Tensor, fx: torch.Tensor, baseline: torch.Tensor
) -> torch.Tensor:
    """Disparity (pixels) of depth (N, ...) metres with (N,) focal lengths and baselines."""
    shape = (-1,) + (1,) * (depth.ndim - 1)
    return fx.reshape(shape).to(depth.dtype) * baseline.reshape(shape).to(depth.dtype) / depth


def warp_right_to_left(
    right: torch.Tensor, disparity: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The right view resampled at left pixels (u - disparity, v), bilinear.

    right: (N, C, H, W); disparity: (N, H, W) or (N, D, H, W) pixels (one map per depth
    plane). Returns the warped (N, C, H, W) or (N, C, D, H, W) and the bool mask of samples
    inside the right image (zeros outside).
    """
    n, c, h, w = right.shape
    planes = disparity if disparity.ndim == 4 else disparity[:, None]
    d = planes.shape[1]
    u = torch.arange(w, dtype=right.dtype, device=right.device)
    v = torch.arange(h, dtype=right.dtype, device=right.device)
    source_u = u - planes.to(right.dtype)  # (N, D, H, W)
    # normalised with align_corners=False: pixel centre i at (2i + 1) / size - 1
    gx = (2.0 * source_u + 1.0) / w - 1.0
    gy = ((2.0 * v + 1.0) / h - 1.0)[None, None, :, None].expand_as(gx)
    grid = torch.stack([gx, gy], dim=-1).reshape(n, d * h, w, 2)
    warped = F.grid_sample(right, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    warped = warped.reshape(n, c, d, h, w)
    inside = (source_u >= 0) & (source_u <= w - 1)
    if disparity.ndim == 3:
        return warped[:, :, 0], inside[:, 0]
    return warped, inside


def sweep_right_to_left(right: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
    """The right view at every plane of a plane sweep: warp_right_to_left's values for maps
    that are constant over each plane, as horizontal shifts instead of a sampled grid.

    right: (N, C, H, W); disparity: (N, D) pixels >= 0, one per sample and plane. Returns
    (N, C, D, H, W): at left pixel u, (1 - a) * right[u - k] + a * right[u - k - 1] for the
    plane's k = floor(disparity), a = disparity - k, zero where a tap falls outside. A
    fronto-parallel plane has one disparity over the whole image, so the bilinear grid_sample
    reduces to this: about a third of its time forward and backward.
    """
    n, _, _, w = right.shape
    whole = torch.floor(disparity)
    frac = (disparity - whole).to(right.dtype)
    shifts = whole.to(torch.int64)
    if bool((shifts < 0).any()):
        raise ValueError("sweep_right_to_left: expected disparities >= 0")
    # right[u - 1] - right[u], the same for every plane
    step = F.pad(right[..., :-1], (1, 0)) - right
    planes = []
    for p in range(disparity.shape[1]):
        if bool((shifts[:, p] == shifts[0, p]).all()):
            planes.append(_shifted(right, step, int(shifts[0, p]), frac[:, p], w))
        else:  # samples of other calibrations: one at a time
            planes.append(
                torch.cat(
                    [
                        _shifted(
                            right[i : i + 1],
                            step[i : i + 1],
                            int(shifts[i, p]),
                            frac[i : i + 1, p],
                            w,
                        )
                        for i in range(n)
                    ]
                )
            )
    return torch.stack(planes, dim=2)


def _shifted(
    right: torch.Tensor, step: torch.Tensor, k: int, a: torch.Tensor, w: int
) -> torch.Tensor:
    """(N, C, H, W): (1 - a) * right[u - k] + a * right[u - k - 1], zeros outside; a: (N,);
    step: right[u - 1] - right[u] (zero-padded at u = 0)."""
    if k >= w:
        return right.new_zeros(right.shape)
    blend = right + a[:, None, None, None] * step
    return F.pad(blend[..., : w - k], (k, 0))
