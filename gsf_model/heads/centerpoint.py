"""The `centerpoint` head: CenterPoint-style centre heatmap and centre-cell regression.

Per class, a heatmap whose peaks are object centres (Gaussian targets whose radius follows
the box's footprint); per cell, a regression of the centre's sub-cell offset, z, log size and
yaw as (sin, cos), supervised at object centre cells only (L1). Shared layers, focal loss and
decoding: `centre_head`. gsf's first detection head, kept beside the AFDet paper's (`afdet`)
to compare with it.

Regression channels: (offset x, offset y, z, log length, log width, log height, sin yaw,
cos yaw); offsets in cells in [0, 1), z metres, sizes metres, yaw radians.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from gsf_data.store.frame import Boxes, Frame
from gsf_model.heads.base import HeadTargets
from gsf_model.heads.centre_head import CentreHead, focal_loss, gather_cells
from gsf_model.primitives.space import CartesianSpace

REGRESSION_CHANNELS = 8
# the loss terms, each weighted by CenterPointConfig.loss_weights (1.0 when not named there)
LOSS_TERMS = ("heatmap", "offset", "z", "size", "yaw")
_REGRESSION_GROUPS = {
    "offset": slice(0, 2),
    "z": slice(2, 3),
    "size": slice(3, 6),
    "yaw": slice(6, 8),
}


@dataclass(frozen=True, kw_only=True)
class CenterPointConfig:
    """A centerpoint head's config keys (beside name, type, loss_weight and its optional [space]).

    head_channels: width of the shared and per-output conv layers; max_objects: boxes per
    frame a target holds; min_sigma, sigma_scale: the heatmap Gaussian's radius in cells,
    max(min_sigma, sigma_scale * sqrt(length * width in cells)); top_k: peaks decoded per
    sample; score_threshold: the lowest score kept; loss_weights: per term of LOSS_TERMS.
    """

    head_channels: int = 64
    max_objects: int = 256
    min_sigma: float = 0.5
    sigma_scale: float = 0.25
    top_k: int = 100
    score_threshold: float = 0.05
    loss_weights: dict[str, float] = field(default_factory=dict)


class CenterPointTargets(HeadTargets):
    """Heatmaps and centre-cell regressions for a frame's boxes."""

    def __init__(
        self,
        space: CartesianSpace,
        classes: Sequence[str],
        max_objects: int,
        min_sigma: float,
        sigma_scale: float,
    ) -> None:
        self.space = space
        self.classes = tuple(classes)
        self.max_objects = max_objects
        self.min_sigma = min_sigma
        self.sigma_scale = sigma_scale
        self.components = ("boxes",)

    def prepare(self, frame: Frame) -> dict[str, np.ndarray]:
        boxes = frame.boxes if frame.boxes is not None else Boxes.empty()
        return self.encode(boxes)

    def encode(self, boxes: Boxes) -> dict[str, np.ndarray]:
        """Targets of ego-frame `boxes`.

        heatmap (K, X, Y) float32 in [0, 1], exactly 1 at each centre cell; ignore (K, X, Y)
        bool, cells near boxes with valid = False (no loss there); index (M,) int64 flat
        centre cell x * Y + y; regression (M, 8) float32; mask (M,) bool, M = max_objects.
        Boxes of other classes or with centres outside the lattice are left out; when two
        boxes share a centre cell the later one wins the regression.
        """
        _, nx, ny = self.space.shape
        k = len(self.classes)
        heatmap = np.zeros((k, nx, ny), np.float32)
        ignore = np.zeros((k, nx, ny), bool)
        index = np.zeros(self.max_objects, np.int64)
        regression = np.zeros((self.max_objects, REGRESSION_CHANNELS), np.float32)
        mask = np.zeros(self.max_objects, bool)
        (x0, y0, _), (rx, ry, _) = self.space.range_min, self.space.resolution
        u = (boxes.x - x0) / rx
        v = (boxes.y - y0) / ry
        inside = (u >= 0) & (u < nx) & (v >= 0) & (v < ny)
        valid = boxes.valid if boxes.valid is not None else np.ones(len(boxes.x), bool)
        class_of = {c: i for i, c in enumerate(self.classes)}
        used: dict[int, int] = {}
        for b in np.flatnonzero(inside):
            label = class_of.get(boxes.category[b])
            if label is None:
                continue
            i, j = int(u[b]), int(v[b])
            sigma = max(
                self.min_sigma,
                self.sigma_scale * math.sqrt(boxes.length[b] / rx * boxes.width[b] / ry),
            )
            if not valid[b]:
                _draw(ignore[label], i, j, sigma, as_mask=True)
                continue
            _draw(heatmap[label], i, j, sigma)
            flat = i * ny + j
            slot = used.get(flat)
            if slot is None:
                if len(used) >= self.max_objects:
                    continue
                slot = used[flat] = len(used)
            index[slot] = flat
            mask[slot] = True
            regression[slot] = (
                u[b] - i,
                v[b] - j,
                boxes.z[b],
                math.log(max(boxes.length[b], 1e-3)),
                math.log(max(boxes.width[b], 1e-3)),
                math.log(max(boxes.height[b], 1e-3)),
                math.sin(boxes.yaw[b]),
                math.cos(boxes.yaw[b]),
            )
        ignore &= heatmap < 1.0  # a valid object's own centre always counts
        return {
            "heatmap": heatmap,
            "ignore": ignore,
            "index": index,
            "regression": regression,
            "mask": mask,
        }


def _draw(plane: np.ndarray, i: int, j: int, sigma: float, as_mask: bool = False) -> None:
    """Max-merge a Gaussian (peak 1 at cell (i, j)) into the (X, Y) plane, or mark its window."""
    r = math.ceil(3 * sigma)
    i0, i1 = max(0, i - r), min(plane.shape[0], i + r + 1)
    j0, j1 = max(0, j - r), min(plane.shape[1], j + r + 1)
    if as_mask:
        plane[i0:i1, j0:j1] = True
        return
    di = np.arange(i0, i1)[:, None] - i
    dj = np.arange(j0, j1)[None, :] - j
    g = np.exp(-(di * di + dj * dj) / (2.0 * sigma * sigma)).astype(np.float32)
    np.maximum(plane[i0:i1, j0:j1], g, out=plane[i0:i1, j0:j1])


class CenterPointHead(CentreHead):
    """The centerpoint head; see the module docstring for outputs and targets and
    `CentreHead` for space, in_channels and classes; config: see CenterPointConfig."""

    config_class = CenterPointConfig
    regression_channels = REGRESSION_CHANNELS
    loss_terms = LOSS_TERMS
    config: CenterPointConfig

    def make_targets(self) -> CenterPointTargets:
        c = self.config
        return CenterPointTargets(
            self.space, self.classes, c.max_objects, c.min_sigma, c.sigma_scale
        )

    def loss(
        self, outputs: Mapping[str, torch.Tensor], targets: Mapping[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        losses = {"heatmap": focal_loss(outputs["heatmap"], targets["heatmap"], targets["ignore"])}
        predicted = gather_cells(outputs["regression"], targets["index"])  # (N, M, 8)
        mask = targets["mask"].to(predicted.dtype)[..., None]
        num_obj = mask.sum().clamp(min=1.0)
        error = (predicted - targets["regression"].to(predicted.dtype)).abs() * mask
        for name, channels in _REGRESSION_GROUPS.items():
            losses[name] = error[..., channels].sum() / num_obj
        return {k: v * self.loss_weights[k] for k, v in losses.items()}

    def boxes_at(self, regression: torch.Tensor, i: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
        xy = self.cell_centres(i, j, regression[..., 0:2])
        dims = torch.exp(regression[..., 3:6].clamp(max=6.0))
        yaw = torch.atan2(regression[..., 6], regression[..., 7])
        return torch.cat([xy, regression[..., 2:3], dims, yaw[..., None]], dim=-1)
