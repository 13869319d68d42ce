"""Encoders by config `type`; each registered encoder is one file."""

from __future__ import annotations

from gsf_model.encoders.base import Encoder, EncoderInput
from gsf_model.encoders.pointnet import PointNetEncoder
from gsf_model.encoders.raycast_encoder import RaycastEncoder
from gsf_model.encoders.stereo_cost_volume import StereoCostVolumeEncoder

ENCODERS: dict[str, type[Encoder]] = {
    "pointnet": PointNetEncoder,
    "raycast": RaycastEncoder,
    "stereo_cost_volume": StereoCostVolumeEncoder,
}

__all__ = [
    "ENCODERS",
    "Encoder",
    "EncoderInput",
    "PointNetEncoder",
    "RaycastEncoder",
    "StereoCostVolumeEncoder",
]
