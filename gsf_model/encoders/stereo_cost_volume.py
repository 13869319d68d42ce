"""Stereo cost-volume encoder (DSGN-like plane sweep) with an auxiliary depth task.

Left and right images go through the shared featurizer. For each depth plane the right
features are shifted to the left view by that plane's disparity (fx * baseline / depth, the
baseline read from calibration; one sub-pixel shift a plane, stereo_warp.sweep_right_to_left);
left features, warped right features and their correlation
form a (N, 2C + 1, D, h, w) volume over a FrustumSpace of the left camera. 3D convolutions
aggregate it ("aggregation": "plain", volume_layers conv layers, or "hourglass", a DSGN-style
stacked 3D hour-glass, see encoders/hourglass.py); a 1-channel 3D conv gives per-plane depth
logits, whose softmax is the depth distribution (expected depth = soft-argmin). The frustum
Grid (aggregated features weighted by that distribution, plus the distribution itself) is
SpaceWarped into the encoder's CartesianSpace.

With the hour-glass, "stack_loss_weights" adds intermediate supervision as PSMNet and DSGN do:
every stack before the last gets its own depth-logits conv and the same depth loss on its
depth, weighted (e.g. 0.5, 0.7 before the last stack's 1.0); only the last stack's depth
feeds the Grid and predictions.

Auxiliary depth ("depth_loss"): "supervised" (smooth L1 against the LiDAR projected into the
left image), "unsupervised" (photometric reconstruction of the left image from the right one,
SSIM + L1, with edge-aware smoothness) or "none". "unsupervised_loss" picks the unsupervised
loss: "ssim_l1" (one scale, every pixel inside the right view scored) or "monodepth2"
(losses/photometric.py: per-pixel minimum reprojection, auto-masking, multi-scale).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from gsf_data.geometry.se3 import inverse
from gsf_data.store.frame import Frame
from gsf_model.config import ConfigError, part_config
from gsf_model.encoders.base import Encoder
from gsf_model.encoders.camera_input import CameraImagesInput
from gsf_model.encoders.hourglass import HourglassAggregation, conv3d_cat
from gsf_model.encoders.image_features import ImageFeatureConfig, ImageFeatureNet
from gsf_model.encoders.raycast_encoder import check_image_size
from gsf_model.encoders.stereo_warp import (
    disparity_of_depth,
    stereo_baseline,
    sweep_right_to_left,
    warp_right_to_left,
)
from gsf_model.losses.depth import photometric_loss, smoothness_loss, supervised_depth_loss
from gsf_model.losses.photometric import stereo_multiscale_losses
from gsf_model.primitives.camera import PinholeCamera, scale_intrinsics
from gsf_model.primitives.frustum_space import FrustumSpace, uniform_depth_bins
from gsf_model.primitives.grid import Grid
from gsf_model.primitives.pose import Pose
from gsf_model.primitives.space import CartesianSpace
from gsf_model.primitives.space_warp import space_warp

DepthLoss = Literal["supervised", "unsupervised", "none"]
DEPTH_LOSSES: tuple[DepthLoss, ...] = get_args(DepthLoss)
Aggregation = Literal["plain", "hourglass"]
UnsupervisedLoss = Literal["ssim_l1", "monodepth2"]


def lidar_depth_image(
    points_ego: np.ndarray, camera_from_ego: np.ndarray, K: np.ndarray, width: int, height: int
) -> np.ndarray:
    """(H, W) float32 depth (metres, camera z) of the nearest of (P, 3) ego-frame points at
    each pixel they project to; 0 where none does."""
    cam = points_ego @ camera_from_ego[:3, :3].T + camera_from_ego[:3, 3]
    ahead = cam[:, 2] > 0.1
    cam = cam[ahead]
    u = np.rint(K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2]).astype(np.int64)
    v = np.rint(K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]).astype(np.int64)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    depth = np.full(height * width, np.inf, np.float32)
    np.minimum.at(depth, v[inside] * width + u[inside], cam[inside, 2].astype(np.float32))
    depth[np.isinf(depth)] = 0.0
    return depth.reshape(height, width)


class StereoImagesInput(CameraImagesInput):
    """The left/right images, plus (depth_sensor given) the LiDAR's depth image in the left
    camera at the encoder's image size: "depth_target" (H, W) float32 metres, 0 = no point."""

    def __init__(
        self,
        cameras: Sequence[str],
        image_size: tuple[int, int] | None,
        depth_sensor: str | None,
    ) -> None:
        super().__init__(cameras, image_size, "ego")
        self.depth_sensor = depth_sensor
        if depth_sensor is not None:
            self.components = (*self.components, f"lidar/{depth_sensor}")

    def prepare(self, frame: Frame) -> dict[str, np.ndarray]:
        out = super().prepare(frame)
        if self.depth_sensor is None:
            return out
        if self.depth_sensor not in frame.lidar:
            raise KeyError(
                f"frame {frame.log_id}/{frame.frame_id}: no LiDAR {self.depth_sensor!r} for the "
                f"supervised depth target (has {sorted(frame.lidar)})"
            )
        scan = frame.lidar[self.depth_sensor]
        ego_from_lidar = frame.calibration[self.depth_sensor].ego_from_sensor
        points = scan.xyz.astype(np.float64) @ ego_from_lidar[:3, :3].T + ego_from_lidar[:3, 3]
        _, _, height, width = out["images"].shape
        out["depth_target"] = lidar_depth_image(
            points, inverse(out["ego_from_camera"][0]), out["intrinsics"][0], width, height
        )
        return out


@dataclass(frozen=True, kw_only=True)
class StereoCostVolumeConfig:
    """A stereo_cost_volume encoder's config keys (beside name, type and its [space] table).

    cameras: (left, right) of a rectified pair; features: the shared image featurizer's
    table; image_size: (W, H) pixels the images are resized to (None: native); depth: (min,
    max, count) plane depths in metres; aggregation: "plain" (volume_layers 3D conv layers
    of volume_channels) or "hourglass" (volume_layers stem layers of volume_channels, then
    hourglass_stacks residual 3D hour-glass stacks of that width); depth_loss: see the
    module; depth_sensor: the LiDAR giving supervised targets; depth_loss_weight: the depth
    (or photometric) loss's weight; smoothness_weight: the unsupervised smoothness term's;
    unsupervised_loss: "ssim_l1" or "monodepth2", whose min_reprojection (per-pixel minimum
    over the source views, else their mean), automask (mask pixels the unwarped right view
    already matches at least as well) and loss_scales (scales of the multi-scale loss) apply
    to it alone; stack_loss_weights: with the hour-glass, the depth-loss weights of the
    stacks before the last (one per stack, relative to the last stack's 1; empty: the last
    stack alone is supervised).
    """

    cameras: tuple[str, str] = ("stereo_left", "stereo_right")
    features: ImageFeatureConfig = field(default_factory=ImageFeatureConfig)
    image_size: tuple[int, int] | None = None
    depth: tuple[float, float, int] = (2.0, 60.0, 48)
    volume_channels: int = 32
    volume_layers: int = 2
    aggregation: Aggregation = "plain"
    hourglass_stacks: int = 1
    depth_loss: DepthLoss = "supervised"
    depth_sensor: str = "lidar_top"
    depth_loss_weight: float = 1.0
    smoothness_weight: float = 1e-3
    unsupervised_loss: UnsupervisedLoss = "ssim_l1"
    min_reprojection: bool = True
    automask: bool = True
    loss_scales: int = 1
    stack_loss_weights: tuple[float, ...] = ()


class StereoCostVolumeEncoder(Encoder):
    """Plane-sweep cost volume of a rectified pair (see the module and StereoCostVolumeConfig).
    The Grid has volume_channels + 1 channels in `space` (ego frame).
    """

    _depths: torch.Tensor

    def __init__(self, space: CartesianSpace, config: StereoCostVolumeConfig | None = None) -> None:
        super().__init__()
        config = config or StereoCostVolumeConfig()
        cameras, depth, depth_loss = config.cameras, config.depth, config.depth_loss
        if len(cameras) != 2:
            raise ValueError(
                f"StereoCostVolumeEncoder.cameras: expected [left, right], got {cameras}"
            )
        if depth_loss not in DEPTH_LOSSES:
            raise ValueError(
                f"StereoCostVolumeEncoder.depth_loss: expected one of {DEPTH_LOSSES}, "
                f"got {depth_loss!r}"
            )
        if len(depth) != 3:
            raise ValueError(
                f"StereoCostVolumeEncoder.depth: expected [min, max, count], got {depth}"
            )
        self.config = config
        self.space = space
        self.cameras = tuple(str(c) for c in cameras)
        self.image_size = check_image_size(config.image_size, "StereoCostVolumeEncoder.image_size")
        self.features = ImageFeatureNet(config.features)
        self.depth_bins = uniform_depth_bins(float(depth[0]), float(depth[1]), int(depth[2]))
        self.depth_loss: DepthLoss = depth_loss
        self.depth_sensor = config.depth_sensor
        self.depth_loss_weight = float(config.depth_loss_weight)
        self.smoothness_weight = float(config.smoothness_weight)
        self.aggregate, width = _aggregation(config, 2 * self.features.out_channels + 1)
        self.depth_logits = nn.Conv3d(width, 1, 3, 1, 1)
        try:
            self.stack_loss_weights = _stack_loss_weights(config)
        except ValueError as e:
            raise ValueError(f"StereoCostVolumeEncoder.stack_loss_weights: {e}") from None
        # one depth-logits conv per supervised stack before the last (PSMNet's classifiers)
        self.stack_depth_logits = nn.ModuleList(
            nn.Conv3d(width, 1, 3, 1, 1) for _ in self.stack_loss_weights
        )
        self.out_channels = int(width) + 1
        self.register_buffer("_depths", torch.tensor(self.depth_bins), False)
        self._aux: dict[str, torch.Tensor] = {}
        self.last_depth: torch.Tensor | None = None

    @staticmethod
    def from_config(table: Mapping[str, Any], where: str) -> StereoCostVolumeEncoder:
        config = part_config(StereoCostVolumeConfig, table, where, skip=("space",))
        if "space" not in table:
            raise ValueError(f"{where}: missing [space] table (range_min, range_max, resolution)")
        check_image_size(config.image_size, f"{where}.image_size")
        for key in ("volume_layers", "hourglass_stacks", "loss_scales"):
            value, low = getattr(config, key), 0 if key == "volume_layers" else 1
            if value < low:
                raise ConfigError(f"{where}.{key} = {value!r}; expected an int >= {low}")
        try:
            _stack_loss_weights(config)
        except ValueError as e:
            raise ConfigError(f"{where}.stack_loss_weights: {e}") from None
        return StereoCostVolumeEncoder(
            CartesianSpace.from_config(table["space"], f"{where}.space"), config
        )

    def make_input(self) -> StereoImagesInput:
        sensor = self.depth_sensor if self.depth_loss == "supervised" else None
        return StereoImagesInput(self.cameras, self.image_size, sensor)

    def auxiliary_losses(self) -> dict[str, torch.Tensor]:
        return dict(self._aux)

    def forward(self, inputs: Mapping[str, torch.Tensor]) -> Grid:
        images = inputs["images"]  # (N, 2, 3, H, W)
        n, _, _, height, width = images.shape
        features = self.features(images.flatten(0, 1))
        h, w = features.shape[2:]
        features = features.reshape(n, 2, *features.shape[1:])
        left, right = features[:, 0], features[:, 1]
        intrinsics = scale_intrinsics(
            inputs["intrinsics"][:, 0].to(torch.float64), w / width, h / height
        )
        poses = inputs["ego_from_camera"].to(torch.float64)
        baseline = stereo_baseline(poses[:, 0], poses[:, 1])
        depths = self._depths.to(left.dtype)
        # (N, D): one disparity a plane, the whole image over
        disparity = disparity_of_depth(depths[None].expand(n, -1), intrinsics[:, 0, 0], baseline)
        warped = sweep_right_to_left(right, disparity)
        d = len(self.depth_bins)
        left_planes = left[:, :, None].expand(-1, -1, d, -1, -1)
        # a sum, then the (N, 1, D, h, w) division: the mean's backward would divide the whole
        # (N, C, D, h, w) gradient
        correlation = (left_planes * warped).sum(1, keepdim=True) / left.shape[1]
        volume = conv3d_cat([left_planes, warped, correlation])
        # intermediate supervision is a training signal only
        supervise_stacks = self.training and bool(self.stack_loss_weights)
        if supervise_stacks and isinstance(self.aggregate, HourglassAggregation):
            *earlier, aggregated = self.aggregate.stack_outputs(volume)
        else:
            earlier, aggregated = [], self.aggregate(volume)
        probability, expected = _depth_distribution(self.depth_logits(aggregated), depths)
        self.last_depth = expected.detach()
        self._aux = self._depth_losses(expected, inputs, images, intrinsics, baseline, (h, w))
        heads = (
            zip(self.stack_depth_logits, self.stack_loss_weights, strict=True) if earlier else ()
        )
        for i, (stack, (logits, weight)) in enumerate(zip(earlier, heads, strict=True)):
            _, stack_depth = _depth_distribution(logits(stack), depths)
            terms = self._depth_losses(stack_depth, inputs, images, intrinsics, baseline, (h, w))
            self._aux.update({f"{k}_stack{i + 1}": v * weight for k, v in terms.items()})
        frustum = Grid(
            torch.cat([aggregated * probability[:, None], probability[:, None]], dim=1),
            self._frustum_space(intrinsics, (h, w)),
            Pose(poses[:, 0]),
        )
        return space_warp(frustum, self.space, Pose.identity(n, images.device))

    def _frustum_space(self, intrinsics: torch.Tensor, size: tuple[int, int]) -> FrustumSpace:
        """The left camera's feature-map frustum; one Space per batch, so every sample must
        share the intrinsics."""
        if not torch.allclose(intrinsics, intrinsics[:1].expand_as(intrinsics)):
            raise ValueError(
                "StereoCostVolumeEncoder: the samples of a batch have different left-camera "
                "intrinsics; batch frames of one calibration (or resize to a common image_size)"
            )
        camera = PinholeCamera.from_matrix(intrinsics[0], size[1], size[0])
        return FrustumSpace(camera, self.depth_bins)

    def _depth_losses(
        self,
        depth: torch.Tensor,
        inputs: Mapping[str, torch.Tensor],
        images: torch.Tensor,
        intrinsics: torch.Tensor,
        baseline: torch.Tensor,
        size: tuple[int, int],
    ) -> dict[str, torch.Tensor]:
        if self.depth_loss == "none":
            return {}
        height, width = images.shape[-2:]
        full = F.interpolate(depth[:, None], (height, width), mode="bilinear", align_corners=False)
        full = full[:, 0]
        if self.depth_loss == "supervised":
            target = inputs["depth_target"]
            loss = supervised_depth_loss(full, target, max_depth=self.depth_bins[-1])
            return {"depth": loss * self.depth_loss_weight}
        fx_image = intrinsics[:, 0, 0] * width / size[1]
        left_image = images[:, 0].to(depth.dtype) / 255.0
        right_image = images[:, 1].to(depth.dtype) / 255.0
        if self.config.unsupervised_loss == "monodepth2":
            photometric, smooth = stereo_multiscale_losses(
                disparity_of_depth(depth, fx_image, baseline),
                left_image,
                right_image,
                warp_right_to_left,
                scales=self.config.loss_scales,
                automask=self.config.automask,
                minimum=self.config.min_reprojection,
            )
            return {
                "photometric": photometric * self.depth_loss_weight,
                "smoothness": smooth * self.smoothness_weight,
            }
        disparity = disparity_of_depth(full, fx_image, baseline)
        reconstruction, inside = warp_right_to_left(right_image, disparity)
        photometric = photometric_loss(left_image, reconstruction, inside)
        smooth = smoothness_loss(disparity, left_image)
        return {
            "photometric": photometric * self.depth_loss_weight,
            "smoothness": smooth * self.smoothness_weight,
        }


def _depth_distribution(
    logits: torch.Tensor, depths: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, D, h, w) softmax over the D planes of (N, 1, D, h, w) depth logits, and its
    (N, h, w) expected depth in metres (the soft-argmin over `depths`, (D,) metres)."""
    probability = torch.softmax(logits[:, 0], dim=1)
    return probability, (probability * depths[None, :, None, None]).sum(1)


def _stack_loss_weights(config: StereoCostVolumeConfig) -> tuple[float, ...]:
    """The checked stack_loss_weights: one finite weight >= 0 per stack before the last, with
    the hour-glass and a depth loss to weight. Raises ValueError saying what is expected."""
    weights = tuple(float(w) for w in config.stack_loss_weights)
    if not weights:
        return weights
    if config.aggregation != "hourglass" or config.depth_loss == "none":
        raise ValueError(
            "intermediate supervision needs aggregation = 'hourglass' and a depth_loss, got "
            f"{config.aggregation!r} and {config.depth_loss!r}"
        )
    if len(weights) != config.hourglass_stacks - 1:
        raise ValueError(
            f"expected one weight for each of the {config.hourglass_stacks - 1} stacks before "
            f"the last (hourglass_stacks = {config.hourglass_stacks}), got {len(weights)}"
        )
    if not all(np.isfinite(w) and w >= 0 for w in weights):
        raise ValueError(f"expected finite weights >= 0, got {list(weights)}")
    return weights


def _aggregation(config: StereoCostVolumeConfig, in_channels: int) -> tuple[nn.Module, int]:
    """The 3D aggregation of a (N, in_channels, D, h, w) volume and its output channels:
    "plain" (volume_layers conv + batch norm + ReLU layers) or "hourglass"
    (HourglassAggregation of volume_channels width, volume_layers stem layers and
    hourglass_stacks stacks)."""
    layers, stacks, width = int(config.volume_layers), int(config.hourglass_stacks), in_channels
    if config.aggregation == "hourglass":
        if layers < 1 or stacks < 1:
            raise ValueError(
                "StereoCostVolumeEncoder: the hourglass aggregation needs volume_layers >= 1 and "
                f"hourglass_stacks >= 1, got {layers} and {stacks}"
            )
        module = HourglassAggregation(in_channels, config.volume_channels, stacks, layers)
        return module, module.out_channels
    if config.aggregation != "plain":
        raise ValueError(
            "StereoCostVolumeEncoder.aggregation: expected 'plain' or 'hourglass', got "
            f"{config.aggregation!r}"
        )
    plain: list[nn.Module] = []
    for _ in range(layers):
        plain += [
            nn.Conv3d(width, config.volume_channels, 3, 1, 1, bias=False),
            nn.BatchNorm3d(config.volume_channels),
            nn.ReLU(inplace=True),
        ]
        width = config.volume_channels
    return nn.Sequential(*plain), width
