"""The `afdet` head: the detector of AFDet (Ge et al., 2020, "AFDet: Anchor Free One Stage 3D
Object Detection"), the GSF paper's head, on the head's BEV lattice.

Five sub-heads over one shared 3x3 convolution (`centre_head.CentreHead`):

- the object localisation heatmap, per class: a cell inside a box's BEV footprint at distance
  d cells from its centre cell has target 1 at d = 0, 0.8 at d = 1 and 1/d beyond (max over
  boxes), 0 outside every box; penalty-reduced focal loss;
- the offset regression, over the (2r + 1)^2 cells around each centre cell (r =
  `offset_radius`): from each of those cells to the continuous centre, in cells (L1), so a
  peak one cell off still decodes the right centre; a cell near two centres serves the
  nearer;
- z (metres) and size (length, width, height in metres), at centre cells (L1);
- orientation as two overlapping bins of 8 scalars (Mousavian et al.'s MultiBin): bin 1 is
  centred at -pi/2 and bin 2 at +pi/2, each spanning +-2pi/3 (so they overlap by pi/3 at 0
  and pi); per bin 2 logits (outside, inside; softmax cross-entropy) and the sine and cosine
  of the angle from its centre (L1, in the bins that hold the yaw). Decoding takes the bin
  more sure that it holds the yaw.

Regression channels (14): offset x, offset y (cells), z, length, width, height, then per bin
(logit outside, logit inside, sin, cos).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from gsf_data.store.frame import Boxes, Frame
from gsf_model.heads.base import HeadTargets
from gsf_model.heads.centre_head import CentreHead, focal_loss, gather_cells
from gsf_model.primitives.space import CartesianSpace

REGRESSION_CHANNELS = 14
LOSS_TERMS = ("heatmap", "offset", "z", "size", "yaw")
BIN_CENTRES = (-math.pi / 2, math.pi / 2)
BIN_HALF_WIDTH = 2 * math.pi / 3
_CENTRE_VALUES = 10  # z, length, width, height, then (inside, sin, cos) per bin


@dataclass(frozen=True, kw_only=True)
class AFDetConfig:
    """An afdet head's config keys (beside name, type, loss_weight and its optional [space]).

    head_channels: width of the shared and per-output conv layers; max_objects: boxes per
    frame a target holds; offset_radius: r of the (2r + 1)^2 offset cells around each centre
    (0: the centre cell alone); top_k: peaks decoded per sample; score_threshold: the lowest
    score kept; loss_weights: per term of LOSS_TERMS (1.0 when not named).
    """

    head_channels: int = 64
    max_objects: int = 256
    offset_radius: int = 2
    top_k: int = 100
    score_threshold: float = 0.05
    loss_weights: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.offset_radius < 0:
            raise ValueError(f"AFDetHead.offset_radius: expected >= 0, got {self.offset_radius}")


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Angles in radians wrapped to [-pi, pi)."""
    return np.remainder(np.asarray(angle, np.float64) + np.pi, 2 * np.pi) - np.pi


def yaw_bins(yaw: float) -> list[float]:
    """The 6 orientation targets of `yaw` (radians): per bin (inside, sin, cos) of the angle
    from the bin's centre."""
    out: list[float] = []
    for centre in BIN_CENTRES:
        residual = float(wrap_angle(yaw - centre))
        out += [float(abs(residual) <= BIN_HALF_WIDTH), math.sin(residual), math.cos(residual)]
    return out


class AFDetTargets(HeadTargets):
    """Heatmaps, neighbourhood offsets and centre regressions of a frame's boxes."""

    def __init__(
        self, space: CartesianSpace, classes: Sequence[str], max_objects: int, radius: int
    ) -> None:
        self.space = space
        self.classes = tuple(classes)
        self.max_objects = max_objects
        self.radius = radius
        self.components = ("boxes",)

    def prepare(self, frame: Frame) -> dict[str, np.ndarray]:
        return self.encode(frame.boxes if frame.boxes is not None else Boxes.empty())

    def encode(self, boxes: Boxes) -> dict[str, np.ndarray]:
        """Targets of ego-frame `boxes`.

        heatmap (K, X, Y) float32 in [0, 1], exactly 1 at each centre cell; ignore (K, X, Y)
        bool, the footprints of boxes with valid = False; index (M,) int64 flat centre cell
        x * Y + y, mask (M,) bool and centre (M, 10) float32 (z, l, w, h, then per bin inside,
        sin, cos), M = max_objects; offset_index (M * S,), offset (M * S, 2) float32 cells and
        offset_mask (M * S,) bool, S = (2r + 1)^2. Boxes of other classes or with centres
        outside the lattice are left out; two boxes in one centre cell: the later one wins.
        """
        _, nx, ny = self.space.shape
        k, m = len(self.classes), self.max_objects
        side = 2 * self.radius + 1
        out = {
            "heatmap": np.zeros((k, nx, ny), np.float32),
            "ignore": np.zeros((k, nx, ny), bool),
            "index": np.zeros(m, np.int64),
            "mask": np.zeros(m, bool),
            "centre": np.zeros((m, _CENTRE_VALUES), np.float32),
        }
        (x0, y0, _), (rx, ry, _) = self.space.range_min, self.space.resolution
        u, v = (boxes.x - x0) / rx, (boxes.y - y0) / ry
        inside = (u >= 0) & (u < nx) & (v >= 0) & (v < ny)
        valid = boxes.valid if boxes.valid is not None else np.ones(len(boxes.x), bool)
        class_of = {c: i for i, c in enumerate(self.classes)}
        slots: dict[int, int] = {}
        centres: list[tuple[float, float]] = []
        for b in np.flatnonzero(inside):
            label = class_of.get(boxes.category[b])
            if label is None:
                continue
            i, j = int(u[b]), int(v[b])
            footprint, distance = self._footprint(boxes, int(b), i, j)
            if not valid[b]:
                out["ignore"][label][footprint] = True
                out["ignore"][label][i, j] = True
                continue
            plane = out["heatmap"][label]
            value = np.where(
                distance <= 0, 1.0, np.where(distance <= 1, 0.8, 1 / np.maximum(distance, 1))
            )
            plane[footprint] = np.maximum(plane[footprint], value[footprint])
            plane[i, j] = 1.0  # a box smaller than a cell still has its centre
            flat = i * ny + j
            slot = slots.get(flat)
            if slot is None:
                if len(slots) >= m:
                    continue
                slot = slots[flat] = len(slots)
                centres.append((float(u[b]), float(v[b])))
            centres[slot] = (float(u[b]), float(v[b]))
            out["index"][slot], out["mask"][slot] = flat, True
            out["centre"][slot] = [
                boxes.z[b], boxes.length[b], boxes.width[b], boxes.height[b],
                *yaw_bins(float(boxes.yaw[b])),
            ]  # fmt: skip
        out["ignore"] &= out["heatmap"] < 1.0  # a valid object's own centre always counts
        out |= self._offsets(centres, m * side * side)
        return out

    def _footprint(
        self, boxes: Boxes, b: int, i: int, j: int
    ) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
        """The cells whose centres lie inside box b's BEV rectangle (index arrays into an
        (X, Y) plane) and the distance in cells of every plane cell from centre cell (i, j)
        (only read at those cells)."""
        _, nx, ny = self.space.shape
        (x0, y0, _), (rx, ry, _) = self.space.range_min, self.space.resolution
        reach = math.ceil(math.hypot(boxes.length[b], boxes.width[b]) / 2 / min(rx, ry)) + 1
        ii = np.arange(max(0, i - reach), min(nx, i + reach + 1))
        jj = np.arange(max(0, j - reach), min(ny, j + reach + 1))
        gi, gj = np.meshgrid(ii, jj, indexing="ij")
        dx = x0 + (gi + 0.5) * rx - boxes.x[b]
        dy = y0 + (gj + 0.5) * ry - boxes.y[b]
        c, s = math.cos(boxes.yaw[b]), math.sin(boxes.yaw[b])
        along, across = c * dx + s * dy, -s * dx + c * dy
        inside = (np.abs(along) <= boxes.length[b] / 2) & (np.abs(across) <= boxes.width[b] / 2)
        distance = np.full((nx, ny), np.inf)
        distance[gi, gj] = np.hypot(gi - i, gj - j)
        return (gi[inside], gj[inside]), distance

    def _offsets(self, centres: list[tuple[float, float]], size: int) -> dict[str, np.ndarray]:
        """Offset targets of the (2r + 1)^2 cells around each centre (continuous cell
        coordinates (u, v)); a cell claimed by two centres serves the nearer."""
        _, nx, ny = self.space.shape
        claims: dict[int, tuple[float, float, float]] = {}  # flat cell -> (distance, du, dv)
        steps = np.arange(-self.radius, self.radius + 1)
        for cu, cv in centres:
            i, j = int(cu), int(cv)
            for di in steps:
                for dj in steps:
                    a, b = i + int(di), j + int(dj)
                    if not (0 <= a < nx and 0 <= b < ny):
                        continue
                    du, dv = cu - a, cv - b
                    distance = math.hypot(du - 0.5, dv - 0.5)
                    flat = a * ny + b
                    if flat not in claims or distance < claims[flat][0]:
                        claims[flat] = (distance, du, dv)
        index = np.zeros(size, np.int64)
        offset = np.zeros((size, 2), np.float32)
        mask = np.zeros(size, bool)
        for n, (flat, (_, du, dv)) in enumerate(sorted(claims.items())[:size]):
            index[n], offset[n], mask[n] = flat, (du, dv), True
        return {"offset_index": index, "offset": offset, "offset_mask": mask}


class AFDetHead(CentreHead):
    """The afdet head; see the module docstring for outputs and targets and `CentreHead` for
    space, in_channels and classes; config: see AFDetConfig."""

    config_class = AFDetConfig
    regression_channels = REGRESSION_CHANNELS
    loss_terms = LOSS_TERMS
    config: AFDetConfig

    def make_targets(self) -> AFDetTargets:
        c = self.config
        return AFDetTargets(self.space, self.classes, c.max_objects, c.offset_radius)

    def loss(
        self, outputs: Mapping[str, torch.Tensor], targets: Mapping[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        regression = outputs["regression"]
        losses = {"heatmap": focal_loss(outputs["heatmap"], targets["heatmap"], targets["ignore"])}
        cells = gather_cells(regression[:, 0:2], targets["offset_index"])  # (N, M * S, 2)
        near = targets["offset_mask"].to(cells.dtype)[..., None]
        error = (cells - targets["offset"].to(cells.dtype)).abs() * near
        losses["offset"] = error.sum() / near.sum().clamp(min=1.0)
        at = gather_cells(regression[:, 2:], targets["index"])  # (N, M, 12)
        want = targets["centre"].to(at.dtype)
        mask = targets["mask"].to(at.dtype)
        num_obj = mask.sum().clamp(min=1.0)
        losses["z"] = ((at[..., 0] - want[..., 0]).abs() * mask).sum() / num_obj
        size = (at[..., 1:4] - want[..., 1:4]).abs().sum(-1)
        losses["size"] = (size * mask).sum() / num_obj
        yaw = at.new_zeros(())
        for b in range(len(BIN_CENTRES)):
            logits = at[..., 4 + 4 * b : 6 + 4 * b]
            held = want[..., 4 + 3 * b]
            chosen = F.cross_entropy(
                logits.reshape(-1, 2), held.reshape(-1).long(), reduction="none"
            )
            yaw = yaw + (chosen.reshape(held.shape) * mask).sum() / num_obj
            residual = (at[..., 6 + 4 * b : 8 + 4 * b] - want[..., 5 + 3 * b : 7 + 3 * b]).abs()
            in_bin = held * mask
            yaw = yaw + (residual.sum(-1) * in_bin).sum() / in_bin.sum().clamp(min=1.0)
        losses["yaw"] = yaw
        return {k: v * self.loss_weights[k] for k, v in losses.items()}

    def boxes_at(self, regression: torch.Tensor, i: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
        xy = self.cell_centres(i, j, regression[..., 0:2])
        dims = regression[..., 3:6].clamp(min=0.05)
        inside = torch.stack(
            [torch.softmax(regression[..., 6 + 4 * b : 8 + 4 * b], -1)[..., 1] for b in (0, 1)],
            -1,
        )
        angles = torch.stack(
            [
                torch.atan2(regression[..., 8 + 4 * b], regression[..., 9 + 4 * b]) + BIN_CENTRES[b]
                for b in (0, 1)
            ],
            -1,
        )
        yaw = angles.gather(-1, inside.argmax(-1, keepdim=True))
        return torch.cat([xy, regression[..., 2:3], dims, yaw], dim=-1)
