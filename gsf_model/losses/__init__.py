"""Auxiliary losses the encoders add (depth, photometric reconstruction)."""

from gsf_model.losses.depth import (
    photometric_loss,
    smoothness_loss,
    ssim,
    supervised_depth_loss,
)
from gsf_model.losses.photometric import (
    min_reprojection_loss,
    reprojection_error,
    stereo_multiscale_losses,
)

__all__ = [
    "min_reprojection_loss",
    "photometric_loss",
    "reprojection_error",
    "smoothness_loss",
    "ssim",
    "stereo_multiscale_losses",
    "supervised_depth_loss",
]
