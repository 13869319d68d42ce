from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from vision_fixtures import CAMERA_FROM_EGO_FORWARD

from gsf_model.encoders.raycast import Raycast, project_voxels, raycast, weighted_gather
from gsf_model.primitives.camera import PinholeCamera, scale_intrinsics
from gsf_model.primitives.pose import Pose
from gsf_model.primitives.space import CartesianSpace

# fx = fy = 4 px, principal point on pixel (3, 2) of an 8 x 6 feature map
K = torch.tensor([[4.0, 0.0, 3.0], [0.0, 4.0, 2.0], [0.0, 0.0, 1.0]])
# voxel centres at x = 4 m, y = -2..2 m, z = 0: u = 3 - y, v = 2 exactly
ROW = CartesianSpace((3.5, -2.5, -0.5), (4.5, 2.5, 0.5), (1.0, 1.0, 1.0))


def _cameras(k: int) -> tuple[torch.Tensor, torch.Tensor]:
    return K.expand(1, k, 3, 3), CAMERA_FROM_EGO_FORWARD.expand(1, k, 4, 4)


def test_voxel_gets_the_feature_of_its_pixel() -> None:
    features = torch.randn(1, 1, 5, 6, 8)
    intrinsics, poses = _cameras(1)
    out = raycast(features, intrinsics, poses, ROW)
    assert out.shape == (1, 5, 1, 1, 5)
    for j, y in enumerate(range(-2, 3)):
        torch.testing.assert_close(out[0, :, 0, 0, j], features[0, 0, :, 2, 3 - y])


def test_voxels_outside_every_frustum_are_zero() -> None:
    # x from -4 to 4 m: the half behind the camera, and rows far to the side, see nothing
    space = CartesianSpace((-4.0, -20.0, -0.5), (4.0, 20.0, 0.5), (1.0, 1.0, 1.0))
    features = torch.rand(1, 1, 3, 6, 8) + 1.0  # never zero
    intrinsics, poses = _cameras(1)
    out = raycast(features, intrinsics, poses, space)
    seen = out.abs().sum(1)[0, 0] > 0  # (X, Y)
    centres = space.cell_centres()[0]
    x, y = centres[..., 0], centres[..., 1]
    u = 3.0 - 4.0 * y / x.clamp(min=1e-9)  # z = 0: v = 2, always inside
    expected = (x > 0.1) & (u >= -0.5) & (u <= 7.5)
    assert torch.equal(seen, expected)
    assert bool(seen.any()) and not bool(seen[centres[..., 0] < 0].any())


@pytest.mark.parametrize("reduce", ["mean", "sum", "max"])
def test_two_cameras_reduce(reduce: str) -> None:
    features = torch.randn(1, 2, 4, 6, 8)
    intrinsics, poses = _cameras(2)
    out = raycast(features, intrinsics, poses, ROW, reduce=reduce)[0, :, 0, 0, 2]  # y = 0
    pixels = features[0, :, :, 2, 3]  # (2, C)
    expected = {"mean": pixels.mean(0), "sum": pixels.sum(0), "max": pixels.amax(0)}[reduce]
    torch.testing.assert_close(out, expected)


def test_absent_camera_is_left_out_of_the_mean() -> None:
    features = torch.randn(1, 2, 4, 6, 8)
    intrinsics, poses = _cameras(2)
    valid = torch.tensor([[True, False]])
    out = raycast(features, intrinsics, poses, ROW, camera_valid=valid)[0, :, 0, 0, 2]
    torch.testing.assert_close(out, features[0, 0, :, 2, 3])


def test_bilinear_between_pixels() -> None:
    features = torch.randn(1, 1, 2, 6, 8)
    intrinsics, poses = _cameras(1)
    intrinsics = intrinsics.clone()
    intrinsics[..., 0, 2] = 3.25  # every u shifts by a quarter pixel
    out = raycast(features, intrinsics, poses, ROW)[0, :, 0, 0, 2]
    expected = 0.75 * features[0, 0, :, 2, 3] + 0.25 * features[0, 0, :, 2, 4]
    torch.testing.assert_close(out, expected)


def test_coordinate_channels_are_the_voxel_centres() -> None:
    module = Raycast(ROW)
    intrinsics, poses = _cameras(1)
    grid = module(
        torch.randn(2, 1, 3, 6, 8),
        intrinsics.expand(2, 1, 3, 3),
        poses.expand(2, 1, 4, 4),
        Pose.identity(2),
    )
    assert grid.features.shape == (2, 6, 1, 1, 5) and module.out_channels(3) == 6
    centres = ROW.cell_centres(torch.float32).permute(3, 0, 1, 2)
    torch.testing.assert_close(grid.features[1, 3:], centres)


def _rig(k: int, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """k cameras on a ring, yawed 360 / k apart, 60 x 40 feature maps, batch n."""
    poses = []
    for i in range(k):
        yaw = 2 * torch.pi * i / k
        ego_from_camera = (
            Pose.from_xyz_yaw(
                torch.tensor(
                    [[0.3 * torch.cos(torch.tensor(yaw)), 0.3 * torch.sin(torch.tensor(yaw)), 1.6]]
                ),
                torch.tensor([yaw]),
            ).matrix[0]
            @ CAMERA_FROM_EGO_FORWARD.T
        )  # CAMERA_FROM_EGO_FORWARD is a rotation
        poses.append(torch.linalg.inv(ego_from_camera))
    camera = PinholeCamera(30.0, 30.0, 29.5, 19.5, 60, 40)
    intrinsics = torch.tensor(camera.matrix(), dtype=torch.float32)
    return intrinsics.expand(n, k, 3, 3), torch.stack(poses).expand(n, k, 4, 4)


@pytest.mark.parametrize("reduce", ["mean", "max"])
def test_chunked_equals_unchunked(reduce: str) -> None:
    torch.manual_seed(0)
    space = CartesianSpace((-20.0, -20.0, -2.0), (20.0, 20.0, 4.0), (1.0, 1.0, 1.0))
    intrinsics, poses = _rig(4, 2)
    features = torch.randn(2, 4, 8, 40, 60)
    whole = raycast(features, intrinsics, poses, space, reduce=reduce)
    chunked = raycast(features, intrinsics, poses, space, reduce=reduce, memory_budget_bytes=20_000)
    assert torch.equal(whole, chunked)
    assert (whole.abs().sum(1) > 0).float().mean() > 0.5  # most voxels are seen


def test_gradient_reaches_the_seen_pixels_only() -> None:
    features = torch.randn(1, 1, 3, 6, 8, requires_grad=True)
    intrinsics, poses = _cameras(1)
    raycast(features, intrinsics, poses, ROW).sum().backward()
    grad = features.grad[0, 0, 0]
    hit = torch.zeros(6, 8, dtype=torch.bool)
    hit[2, 1:6] = True
    assert bool((grad[hit] == 1).all()) and bool((grad[~hit] == 0).all())


def test_pairs_and_feature_scaling() -> None:
    intrinsics, poses = _cameras(2)
    pairs = project_voxels(ROW.cell_centres().reshape(-1, 3), intrinsics, poses, (6, 8))
    assert pairs.count.tolist() == [[2] * 5]
    assert pairs.camera.tolist() == [0, 1] * 5 and pairs.voxel.tolist() == sorted(
        [0, 1, 2, 3, 4] * 2
    )
    # halving a map keeps pixel centres consistent: pixel 3 of 8 sits at 1.25 of 4
    half = scale_intrinsics(K, 0.5, 0.5)
    assert half[0, 2].item() == pytest.approx(1.25) and half[0, 0].item() == 2.0


def test_bad_shapes_are_reported() -> None:
    with pytest.raises(ValueError, match="camera_from_space"):
        raycast(torch.zeros(1, 2, 3, 6, 8), *_cameras(1), ROW)
    with pytest.raises(ValueError, match="reduce"):
        raycast(torch.zeros(1, 1, 3, 6, 8), *_cameras(1), ROW, reduce="median")


def test_weighted_gather_backward_is_embedding_bags() -> None:
    """The hand-written backward gives torch's own gradients (table and weights), with rows
    read many times, rows never read and empty bags; and it passes gradcheck."""
    g = torch.Generator().manual_seed(0)
    table = torch.randn(7, 3, generator=g, dtype=torch.float64)
    rows = torch.tensor([0, 3, 3, 5, 0, 0, 6, 3, 1, 3])
    offsets = torch.tensor([0, 3, 3, 7, 7, 10])  # bags 1, 3 and 5 (the last) are empty
    weights = torch.rand(len(rows), generator=g, dtype=torch.float64)
    upstream = torch.randn(len(offsets), 3, generator=g, dtype=torch.float64)
    grads = []
    for gather in (weighted_gather, None):
        t, w = table.clone().requires_grad_(), weights.clone().requires_grad_()
        if gather is None:
            out = F.embedding_bag(rows, t, offsets, mode="sum", per_sample_weights=w)
        else:
            out = gather(t, rows, w, offsets)
        out.backward(upstream)
        grads.append((out.detach(), t.grad, w.grad))
    for ours, torch_own in zip(grads[0], grads[1], strict=True):
        torch.testing.assert_close(ours, torch_own)
    assert bool((grads[0][1][[2, 4]] == 0).all())  # rows 2 and 4 are never read
    t, w = table.clone().requires_grad_(), weights.clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda t, w: weighted_gather(t, rows, w, offsets), (t, w))
