"""What the anchor-free detection heads share: a per-class centre heatmap and a dense
regression map over the head's BEV lattice, decoded without NMS.

Both heads (`afdet`, the AFDet paper's, and `centerpoint`) predict, from one shared 3x3
convolution, a heatmap of object centres per class (logits, trained with the penalty-reduced
focal loss of CornerNet/CenterNet: alpha 2, beta 4) and a map of regression channels whose
meaning each head defines. Decoding keeps the 3x3 local maxima of the heatmap, the top K of
them over every class, and reads each one's box from the regression channels at its cell, so
no NMS is needed. Boxes are in the ego frame: the head's Space is taken to be in the ego frame
for targets, and its Pose maps decoded boxes.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from gsf_model.config import part_config
from gsf_model.heads.base import Head
from gsf_model.pointwise_conv import PointwiseConv2d
from gsf_model.primitives.grid import Grid
from gsf_model.primitives.pose import Pose
from gsf_model.primitives.space import CartesianSpace
from gsf_model.primitives.space_warp import SpaceWarp


@dataclass(frozen=True, eq=False)
class Detections:
    """Decoded boxes of one sample, ego frame.

    label: (M,) int64 class index; boxes: (M, 7) float64 (x, y, z, length, width, height, yaw)
    metres / radians with yaw in [-pi, pi); score: (M,) float32 in (0, 1).
    """

    label: np.ndarray
    boxes: np.ndarray
    score: np.ndarray


def check_loss_weights(
    owner: str, weights: Mapping[str, float], terms: Sequence[str]
) -> dict[str, float]:
    """Every loss term's weight (1.0 unless `weights` names it); ValueError naming `owner` for
    a term the head does not have."""
    unknown = set(weights) - set(terms)
    if unknown:
        raise ValueError(
            f"{owner}.loss_weights: unknown terms {sorted(unknown)}; expected some of "
            f"{sorted(terms)}"
        )
    return {term: 1.0 for term in terms} | dict(weights)


def focal_loss(logits: torch.Tensor, target: torch.Tensor, ignore: torch.Tensor) -> torch.Tensor:
    """Penalty-reduced focal loss of heatmap `logits` (N, K, X, Y) against `target` (same
    shape, 1 at centres, lower near them), cells where `ignore` is True left out; summed and
    divided by the number of centres (at least 1)."""
    target = target.to(logits.dtype)
    weight = (~ignore).to(logits.dtype)
    positive = (target >= 1.0).to(logits.dtype)
    p = torch.sigmoid(logits)
    pos_loss = -((1 - p) ** 2) * F.logsigmoid(logits) * positive
    neg_loss = -((1 - target) ** 4) * p**2 * F.logsigmoid(-logits) * (1 - positive)
    return ((pos_loss + neg_loss) * weight).sum() / positive.sum().clamp(min=1.0)


def gather_cells(maps: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """maps (N, C, X, Y) read at flat cells `index` (N, M) (x * Y + y) -> (N, M, C)."""
    n, c, nx, ny = maps.shape
    flat = maps.reshape(n, c, nx * ny)
    return flat.gather(2, index[:, None, :].expand(n, c, index.shape[1])).transpose(1, 2)


class CentreHeadConfig(Protocol):
    """The config keys every centre head has (its own dataclass adds the rest)."""

    @property
    def head_channels(self) -> int: ...
    @property
    def top_k(self) -> int: ...
    @property
    def score_threshold(self) -> float: ...
    @property
    def loss_weights(self) -> dict[str, float]: ...


class CentreHead(Head):
    """The shared layers, heatmap loss and decoding of the centre-heatmap heads.

    space: the head's BEV lattice (ego frame); in_channels: channels of the backbone Grid after
    folding the head Space's Z cells into channels; classes: category names as in the
    dataset; config: an instance of the subclass's `config_class` (head_channels: width of
    the shared and per-output conv layers; top_k: peaks decoded per sample; score_threshold:
    the lowest score kept; loss_weights by term; None: its defaults). A subclass names its
    config dataclass (`config_class`, which `from_config` reads a [[heads]] table into), its
    `regression_channels` and its `loss_terms`.
    """

    space: CartesianSpace
    config_class: ClassVar[type[Any]]
    regression_channels: ClassVar[int]
    loss_terms: ClassVar[tuple[str, ...]]

    def __init__(
        self,
        space: CartesianSpace,
        in_channels: int,
        classes: Sequence[str],
        config: CentreHeadConfig | None = None,
    ) -> None:
        super().__init__()
        config = config if config is not None else self.config_class()
        self.space = space
        self.classes = tuple(classes)
        self.config = config
        self.top_k = config.top_k
        self.score_threshold = config.score_threshold
        self.loss_weights = check_loss_weights(
            type(self).__name__, config.loss_weights, self.loss_terms
        )
        head_channels = config.head_channels
        self.warp = SpaceWarp(space)
        self.shared = nn.Sequential(
            nn.Conv2d(in_channels, head_channels, 3, 1, 1, bias=False),
            nn.BatchNorm2d(head_channels),
            nn.ReLU(True),
        )
        self.heatmap = nn.Sequential(
            nn.Conv2d(head_channels, head_channels, 3, 1, 1),
            nn.ReLU(True),
            PointwiseConv2d(head_channels, len(self.classes)),
        )
        self.regression = nn.Sequential(
            nn.Conv2d(head_channels, head_channels, 3, 1, 1),
            nn.ReLU(True),
            PointwiseConv2d(head_channels, self.regression_channels),
        )
        # start every cell at a 0.1 object prior so the focal loss does not begin swamped
        prior = self.heatmap[-1]
        assert isinstance(prior, nn.Conv2d) and prior.bias is not None
        nn.init.constant_(prior.bias, -math.log(9.0))

    @classmethod
    def from_config(
        cls,
        table: Mapping[str, Any],
        where: str,
        input_space: CartesianSpace,
        in_channels: int,
        classes: Sequence[str],
    ) -> CentreHead:
        """table: the head's table less name, type and loss_weight; input_space: the
        backbone Grid's Space (the head's when the table has none)."""
        config = part_config(cls.config_class, table, where, skip=("space",))
        space = (
            CartesianSpace.from_config(table["space"], f"{where}.space")
            if "space" in table
            else input_space
        )
        return cls(space, in_channels * space.shape[0], classes, config)

    def forward(self, grid: Grid) -> dict[str, torch.Tensor]:
        """heatmap (N, K, X, Y) logits; regression (N, C, X, Y); pose (N, 4, 4) of the head."""
        grid = self.warp(grid, grid.pose)
        h = self.shared(grid.bev())
        return {
            "heatmap": self.heatmap(h),
            "regression": self.regression(h),
            "pose": grid.pose.expand(grid.batch_size).matrix,
        }

    @abstractmethod
    def boxes_at(self, regression: torch.Tensor, i: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
        """Boxes (N, P, 7) float64 in the head frame (x, y, z, l, w, h, yaw) from the
        regression channels (N, P, C) float64 read at peak cells (i, j) (N, P)."""

    @torch.no_grad()
    def decode(self, outputs: Mapping[str, torch.Tensor]) -> list[Detections]:
        """Per-sample boxes from raw outputs: 3x3 peaks of the heatmap, top K, score threshold,
        mapped by the head's Pose into the ego frame."""
        heat = torch.sigmoid(outputs["heatmap"].float())
        n, k, nx, ny = heat.shape
        peaks = heat * (F.max_pool2d(heat, 3, 1, 1) == heat)
        top = min(self.top_k, k * nx * ny)
        scores, flat = peaks.reshape(n, -1).topk(top, dim=1)
        label = flat // (nx * ny)
        cell = flat % (nx * ny)
        regression = gather_cells(outputs["regression"].float(), cell).double()
        boxes = self.boxes_at(regression, (cell // ny).double(), (cell % ny).double())
        pose = Pose(outputs["pose"].double())
        centres = pose.apply(boxes[..., :3])
        heading = torch.atan2(pose.matrix[:, 1, 0], pose.matrix[:, 0, 0])[:, None]
        yaw = torch.remainder(boxes[..., 6] + heading + math.pi, 2 * math.pi) - math.pi
        boxes = torch.cat([centres, boxes[..., 3:6], yaw[..., None]], dim=-1)
        out = []
        for b in range(n):
            keep = scores[b] > self.score_threshold
            out.append(
                Detections(
                    label=label[b][keep].cpu().numpy(),
                    boxes=boxes[b][keep].cpu().numpy(),
                    score=scores[b][keep].cpu().numpy().astype(np.float32),
                )
            )
        return out

    def cell_centres(self, i: torch.Tensor, j: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
        """Metric (x, y) (N, P, 2) of cells (i, j) (N, P) moved by `offset` (N, P, 2) cells."""
        (x0, y0, _), (rx, ry, _) = self.space.range_min, self.space.resolution
        return torch.stack([x0 + (i + offset[..., 0]) * rx, y0 + (j + offset[..., 1]) * ry], -1)
