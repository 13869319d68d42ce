"""Encoders by config `type`; each registered encoder is one file."""

from __future__ import annotations

from gsf_model.encoders.base import Encoder, EncoderInput
from gsf_model.encoders.pointnet import PointNetEncoder

ENCODERS: dict[str, type[Encoder]] = {"pointnet": PointNetEncoder}

__all__ = ["ENCODERS", "Encoder", "EncoderInput", "PointNetEncoder"]
