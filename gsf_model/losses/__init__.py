"""Auxiliary losses the encoders add (depth, photometric reconstruction)."""

from gsf_model.losses.depth import (
    photometric_loss,
    smoothness_loss,
    ssim,
    supervised_depth_loss,
)

__all__ = ["photometric_loss", "smoothness_loss", "ssim", "supervised_depth_loss"]
