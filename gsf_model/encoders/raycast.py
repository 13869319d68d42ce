"""Raycast: uplift camera feature maps into a CartesianSpace by projecting voxels to pixels.

1. Project and gather: every voxel centre of the target Space goes through every camera
   (camera_from_space, then the feature-map intrinsics); the (sample, voxel, camera, u, v)
   pairs in front of a camera and inside its feature map are kept, and each pair reads its
   camera's features bilinearly at (u, v) (border pixels replicated for the half-pixel rim).
2. Reduce: the pairs of each voxel are averaged (or summed, or max-pooled); voxels no camera
   sees stay zero.

Everything is batched torch (no custom kernels, no loop over voxels or cameras), so it runs on
CPU and CUDA unchanged, and it is differentiable with respect to the features. Bilinear
gathering and the mean/sum reduction are one `embedding_bag` call: a voxel's "bag" is the 4
neighbouring feature pixels of each of its pairs, weighted by bilinear weight / pair count,
so no (pairs, 4, C) intermediate is built. Its backward is written here (`WeightedGather`):
torch's scatters each bag's gradient back entry by entry, 3x slower on CPU than reading the
feature table's rows as bags of their own entries (one stable sort of the rows, then the same
`embedding_bag`). Voxels are processed in chunks sized so that the per-chunk tensors stay
under a memory budget; chunks are independent (a voxel's pairs all belong to its chunk), so
chunking does not change the result.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import torch
import torch.nn.functional as F
from torch import nn

from gsf_model.primitives.grid import Grid
from gsf_model.primitives.pose import Pose
from gsf_model.primitives.space import CartesianSpace

# how the pairs of a voxel (one per camera that sees it) become its features
Reduction = Literal["mean", "sum", "max"]
REDUCTIONS: tuple[Reduction, ...] = get_args(Reduction)

MIN_DEPTH = 0.1  # metres in front of a camera a voxel centre must be to be seen by it
MEMORY_BUDGET_MB = 1024.0  # bound of a chunk's working set

# rough bytes per (sample, voxel, camera) triple of a chunk: the camera-frame point, u, v and
# masks (~40 B), and per visible pair its 4 indices and weights (~48 B, every triple counted
# as visible so the estimate is an upper bound)
_BYTES_PER_TRIPLE = 96


@dataclass(frozen=True, eq=False)
class RayPairs:
    """The visible (sample, voxel, camera) pairs of a chunk of voxels, in row-major order of
    (sample, voxel, camera).

    sample, voxel, camera: (P,) int64 (voxel indexes the chunk); u, v: (P,) float32 feature
    pixel coordinates (pixel centres at integers); count: (N, Vc) int64 pairs per voxel.
    """

    sample: torch.Tensor
    voxel: torch.Tensor
    camera: torch.Tensor
    u: torch.Tensor
    v: torch.Tensor
    count: torch.Tensor


class WeightedGather(torch.autograd.Function):
    """`F.embedding_bag(rows, table, offsets, mode="sum", per_sample_weights=weights)` whose
    backward gathers, for each table row, the weighted gradients of the bags that read it.

    table: (R, C) features; rows: (E,) int64 into table; weights: (E,) float; offsets: (B,)
    int64 start of each bag in rows. Returns (B, C). The gradient reaches table and (when
    they require it, through an (E, C) product that the shipped models never need) weights,
    never rows or offsets. It equals torch's own backward to rounding: each row's sum runs
    over its entries in their order (the sort is stable).
    """

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        table: torch.Tensor,
        rows: torch.Tensor,
        weights: torch.Tensor,
        offsets: torch.Tensor,
    ) -> torch.Tensor:
        ctx.save_for_backward(table, rows, weights, offsets)
        return F.embedding_bag(rows, table, offsets, mode="sum", per_sample_weights=weights)

    @staticmethod
    def backward(
        ctx: torch.autograd.function.FunctionCtx, grad: torch.Tensor
    ) -> tuple[torch.Tensor | None, None, torch.Tensor | None, None]:
        table, rows, weights, offsets = ctx.saved_tensors  # type: ignore[attr-defined]
        sizes = torch.diff(offsets, append=offsets.new_tensor([len(rows)]))
        bag = torch.repeat_interleave(torch.arange(len(offsets), device=rows.device), sizes)
        grad_table = grad_weights = None
        if ctx.needs_input_grad[0]:  # type: ignore[attr-defined]
            # the entries sorted by table row: each row is then a bag over the bags' gradients
            # int32 keys sort faster; tables of 2^31 rows or more keep int64
            keys = rows.to(torch.int32) if len(table) < 2**31 else rows
            order = torch.argsort(keys, stable=True)
            entries = torch.bincount(rows, minlength=len(table))
            starts = torch.cumsum(entries, 0) - entries
            grad_table = F.embedding_bag(
                bag[order], grad, starts, mode="sum", per_sample_weights=weights[order]
            )
        if ctx.needs_input_grad[2]:  # type: ignore[attr-defined]
            grad_weights = (grad[bag] * table[rows]).sum(1)
        return grad_table, None, grad_weights, None


def weighted_gather(
    table: torch.Tensor, rows: torch.Tensor, weights: torch.Tensor, offsets: torch.Tensor
) -> torch.Tensor:
    """(B, C) weighted sums of table rows, bag by bag (`WeightedGather`)."""
    out: torch.Tensor = WeightedGather.apply(table, rows, weights, offsets)  # type: ignore[no-untyped-call]
    return out


def project_voxels(
    centres: torch.Tensor,
    intrinsics: torch.Tensor,
    camera_from_space: torch.Tensor,
    feature_size: tuple[int, int],
    min_depth: float = MIN_DEPTH,
    camera_valid: torch.Tensor | None = None,
) -> RayPairs:
    """The visible pairs of (Vc, 3) metric voxel centres (Space frame) in K cameras.

    intrinsics: (N, K, 3, 3) in feature-map pixels; camera_from_space: (N, K, 4, 4) (OpenCV
    camera frame); feature_size: (h, w) of the feature maps; min_depth: metres in front of the
    camera a pair needs; camera_valid: (N, K) bool, False for an absent camera.
    A pair is visible when depth > min_depth and (u, v) is inside [-0.5, w - 0.5] x
    [-0.5, h - 0.5], the area the feature map covers.
    """
    h, w = feature_size
    rotation = camera_from_space[..., :3, :3].to(torch.float32)
    translation = camera_from_space[..., :3, 3].to(torch.float32)
    points = centres.to(torch.float32)
    # (N, Vc, K, 3): the layout makes nonzero() come out grouped by (sample, voxel)
    cam = torch.einsum("nkij,vj->nvki", rotation, points) + translation[:, None]
    x, y, z = cam.unbind(-1)
    visible = z > min_depth
    depth = torch.where(visible, z, torch.ones_like(z))
    k = intrinsics.to(torch.float32)[:, None]
    u = k[..., 0, 0] * x / depth + k[..., 0, 2]
    v = k[..., 1, 1] * y / depth + k[..., 1, 2]
    visible &= (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
    if camera_valid is not None:
        visible &= camera_valid[:, None, :].to(torch.bool)
    sample, voxel, camera = visible.nonzero().unbind(1)
    return RayPairs(sample, voxel, camera, u[visible], v[visible], visible.sum(-1))


def bilinear_taps(
    pairs: RayPairs, num_cameras: int, feature_size: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """(P, 4) int64 rows of the (N * K * h * w, C) feature table and (P, 4) float32 bilinear
    weights of each pair's 4 neighbouring feature pixels (clamped at the border)."""
    h, w = feature_size
    u0, v0 = torch.floor(pairs.u), torch.floor(pairs.v)
    fu, fv = pairs.u - u0, pairs.v - v0
    u0, v0 = u0.to(torch.int64), v0.to(torch.int64)
    ua, ub = u0.clamp(0, w - 1), (u0 + 1).clamp(0, w - 1)
    va, vb = v0.clamp(0, h - 1), (v0 + 1).clamp(0, h - 1)
    base = (pairs.sample * num_cameras + pairs.camera) * h
    rows = torch.stack(
        [(base + va) * w + ua, (base + va) * w + ub, (base + vb) * w + ua, (base + vb) * w + ub],
        dim=1,
    )
    weights = torch.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], dim=1)
    return rows, weights


def voxels_per_chunk(
    batch: int, cameras: int, channels: int, reduce: Reduction, memory_budget_bytes: int
) -> int:
    """How many voxels one chunk may hold so its tensors stay under the budget."""
    per_voxel = batch * cameras * _BYTES_PER_TRIPLE + batch * channels * 4
    if reduce == "max":  # the per-pair features are materialised before the max
        per_voxel += batch * cameras * channels * 4
    return max(1, int(memory_budget_bytes) // per_voxel)


def raycast(
    features: torch.Tensor,
    intrinsics: torch.Tensor,
    camera_from_space: torch.Tensor,
    space: CartesianSpace,
    reduce: Reduction = "mean",
    min_depth: float = MIN_DEPTH,
    memory_budget_bytes: int = int(MEMORY_BUDGET_MB * 2**20),
    camera_valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """(N, C, Z, X, Y) voxel features of `space` from K cameras' feature maps.

    features: (N, K, C, h, w); intrinsics: (N, K, 3, 3) in feature-map pixels;
    camera_from_space: (N, K, 4, 4) maps the Space's frame (metres) into each OpenCV camera
    frame; reduce: "mean" | "sum" | "max" over the cameras that see a voxel; voxels no camera
    sees are zero. memory_budget_bytes bounds the per-chunk working set (the output and the
    autograd graph come on top).
    """
    if reduce not in REDUCTIONS:
        raise ValueError(f"raycast: reduce must be one of {REDUCTIONS}, got {reduce!r}")
    if features.ndim != 5:
        raise ValueError(f"raycast: expected (N, K, C, h, w) features, got {tuple(features.shape)}")
    n, k, c, h, w = features.shape
    if intrinsics.shape != (n, k, 3, 3) or camera_from_space.shape != (n, k, 4, 4):
        raise ValueError(
            f"raycast: for {n} samples x {k} cameras expected intrinsics ({n}, {k}, 3, 3) and "
            f"camera_from_space ({n}, {k}, 4, 4), got {tuple(intrinsics.shape)} and "
            f"{tuple(camera_from_space.shape)}"
        )
    device = features.device
    centres = space.cell_centres(torch.float32, device).reshape(-1, 3)
    table = features.permute(0, 1, 3, 4, 2).reshape(n * k * h * w, c)
    chunk = voxels_per_chunk(n, k, c, reduce, memory_budget_bytes)
    pieces = []
    for start in range(0, len(centres), chunk):
        part = centres[start : start + chunk]
        pairs = project_voxels(part, intrinsics, camera_from_space, (h, w), min_depth, camera_valid)
        pieces.append(_reduce(table, pairs, k, (h, w), n, len(part), reduce))
    out = pieces[0] if len(pieces) == 1 else torch.cat(pieces, dim=1)
    return out.permute(0, 2, 1).reshape(n, c, *space.shape)


def _reduce(
    table: torch.Tensor,
    pairs: RayPairs,
    num_cameras: int,
    feature_size: tuple[int, int],
    batch: int,
    voxels: int,
    reduce: Reduction,
) -> torch.Tensor:
    """(N, Vc, C) reduced features of one chunk."""
    c = table.shape[1]
    if len(pairs.u) == 0:
        return table.new_zeros(batch, voxels, c) + 0 * table.sum()  # keeps the graph connected
    rows, weights = bilinear_taps(pairs, num_cameras, feature_size)
    weights = weights.to(table.dtype)
    if reduce == "max":
        per_pair = weighted_gather(
            table,
            rows.reshape(-1),
            weights.reshape(-1),
            torch.arange(0, rows.numel(), 4, device=rows.device),
        )
        bag = (pairs.sample * voxels + pairs.voxel)[:, None].expand(-1, c)
        out = table.new_zeros(batch * voxels, c)
        out = out.scatter_reduce(0, bag, per_pair, reduce="amax", include_self=False)
        return out.reshape(batch, voxels, c)
    counts = pairs.count.reshape(-1)
    if reduce == "mean":
        per_pair_count = counts[pairs.sample * voxels + pairs.voxel]
        weights = weights / per_pair_count[:, None].to(weights.dtype)
    offsets = (torch.cumsum(counts, 0) - counts) * 4
    out = weighted_gather(table, rows.reshape(-1), weights.reshape(-1), offsets)
    return out.reshape(batch, voxels, c)


@dataclass(frozen=True, kw_only=True)
class RaycastSettings:
    """How a Raycast module uplifts features (and a raycast encoder's config keys for it).

    reduce: "mean" | "sum" | "max" over the cameras that see a voxel; coordinates: append each
    voxel centre's (x, y, z) in metres (Space frame) as 3 channels; min_depth: metres in front
    of a camera a voxel needs; memory_budget_mb: bound of the per-chunk working set (see
    `raycast`).
    """

    reduce: Reduction = "mean"
    coordinates: bool = True
    min_depth: float = MIN_DEPTH
    memory_budget_mb: float = MEMORY_BUDGET_MB


class Raycast(nn.Module):
    """Raycast into a fixed CartesianSpace, with the voxel centres appended as channels.

    space: the target lattice (its frame is the Grid's, placed by the Pose given per call);
    settings: see RaycastSettings.
    """

    def __init__(self, space: CartesianSpace, settings: RaycastSettings | None = None) -> None:
        super().__init__()
        settings = settings or RaycastSettings()
        if settings.reduce not in REDUCTIONS:
            raise ValueError(
                f"Raycast.reduce: expected one of {REDUCTIONS}, got {settings.reduce!r}"
            )
        self.space = space
        self.reduce: Reduction = settings.reduce
        self.coordinates = bool(settings.coordinates)
        self.min_depth = float(settings.min_depth)
        self.memory_budget_bytes = int(settings.memory_budget_mb * 2**20)

    def out_channels(self, feature_channels: int) -> int:
        return feature_channels + (3 if self.coordinates else 0)

    def forward(
        self,
        features: torch.Tensor,
        intrinsics: torch.Tensor,
        camera_from_space: torch.Tensor,
        pose: Pose,
        camera_valid: torch.Tensor | None = None,
    ) -> Grid:
        """features (N, K, C, h, w), intrinsics (N, K, 3, 3) in feature pixels,
        camera_from_space (N, K, 4, 4), pose `base_from_space` -> Grid (N, C [+ 3], Z, X, Y)."""
        voxels = raycast(
            features,
            intrinsics,
            camera_from_space,
            self.space,
            self.reduce,
            self.min_depth,
            self.memory_budget_bytes,
            camera_valid,
        )
        if self.coordinates:
            centres = self.space.cell_centres(voxels.dtype, voxels.device).permute(3, 0, 1, 2)
            centres = centres[None].expand(voxels.shape[0], *centres.shape)
            voxels = torch.cat([voxels, centres], dim=1)
        return Grid(voxels, self.space, pose)
