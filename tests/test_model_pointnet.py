"""The PointNet encoder pools each voxel's real points only, whatever its padding holds."""

from __future__ import annotations

import torch

from gsf_model.encoders.pointnet import PointNetConfig, PointNetEncoder
from gsf_model.primitives.space import CartesianSpace


def _inputs(seed: int, padding: float) -> dict[str, torch.Tensor]:
    """Two samples' voxels of up to 5 points; padding slots filled with `padding`."""
    g = torch.Generator().manual_seed(seed)
    coordinates = torch.tensor([[0, 0, 1, 2], [0, 0, 3, 3], [1, 0, 0, 0], [1, 0, 7, 5]])
    counts = torch.tensor([5, 1, 3, 2], dtype=torch.int32)
    voxels = torch.full((4, 5, 4), padding)
    for v, (cell, n) in enumerate(zip(coordinates, counts, strict=True)):
        centre = torch.tensor([-4.0 + cell[2] + 0.5, -4.0 + cell[3] + 0.5, 0.0])
        voxels[v, :n, :3] = centre + torch.rand(int(n), 3, generator=g) - 0.5
        voxels[v, :n, 3] = torch.rand(int(n), generator=g)
    return {
        "voxels": voxels,
        "coordinates": coordinates,
        "points_per_voxel": counts,
        "pose": torch.eye(4, dtype=torch.float64).repeat(2, 1, 1),
        "batch_size": torch.tensor(2),
    }


def _reference(encoder: PointNetEncoder, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
    """(V, C) voxel features computed voxel by voxel (eval mode: batch norm is per point)."""
    out = []
    for v in range(len(inputs["voxels"])):
        n = int(inputs["points_per_voxel"][v])
        points = inputs["voxels"][v, :n]
        xyz = points[:, :3]
        cell = inputs["coordinates"][v, [2, 3, 1]].to(torch.float32)
        centre = encoder._lo + (cell + 0.5) * encoder._res
        features = torch.cat([xyz, points[:, 3:], xyz - xyz.mean(0), xyz - centre], dim=1)
        h = encoder.layer1(features)
        h = encoder.layer2(torch.cat([h, h.max(0).values.expand_as(h)], dim=1))
        out.append(h.max(0).values)
    return torch.stack(out)


def test_pointnet_pools_real_points_only() -> None:
    space = CartesianSpace((-4.0, -4.0, -2.0), (4.0, 4.0, 2.0), (1.0, 1.0, 4.0))
    torch.manual_seed(0)
    encoder = PointNetEncoder(space, PointNetConfig(channels=(6, 8)))
    for layer in (encoder.layer1[1], encoder.layer2[1]):  # running statistics not at identity
        layer.running_mean.uniform_(-0.5, 0.5)
        layer.running_var.uniform_(0.5, 2.0)
    encoder.eval()
    inputs = _inputs(0, padding=0.0)
    grid = encoder(inputs).features  # (2, 8, 1, 8, 8)
    want = _reference(encoder, inputs)
    for v, (sample, z, x, y) in enumerate(inputs["coordinates"].tolist()):
        assert torch.allclose(grid[sample, :, z, x, y], want[v], atol=1e-5), v
    assert int((grid.abs().sum(1) > 0).sum()) <= 4  # nothing outside the four voxels
    # whatever the padding holds (here 1e6 m), the result is the same
    assert torch.allclose(encoder(_inputs(0, padding=1e6)).features, grid, atol=1e-6)


def test_pointnet_gradients_reach_both_layers_through_the_pooling() -> None:
    space = CartesianSpace((-4.0, -4.0, -2.0), (4.0, 4.0, 2.0), (1.0, 1.0, 4.0))
    torch.manual_seed(1)
    encoder = PointNetEncoder(space, PointNetConfig(channels=(6, 8)))
    encoder(_inputs(1, padding=0.0)).features.sum().backward()
    for name, parameter in encoder.named_parameters():
        assert parameter.grad is not None and torch.isfinite(parameter.grad).all(), name
        assert parameter.grad.abs().sum() > 0, name


def test_pointnet_trains_as_the_plain_formula() -> None:
    """In training mode (batch statistics over the real points) the encoder's segment
    reductions give the outputs, running statistics and gradients of the plain formula:
    layer2 over [points; their voxel's max], each voxel's max taken over its own points."""
    space = CartesianSpace((-4.0, -4.0, -2.0), (4.0, 4.0, 2.0), (1.0, 1.0, 4.0))
    torch.manual_seed(2)
    encoder = PointNetEncoder(space, PointNetConfig(channels=(6, 8)))
    plain = PointNetEncoder(space, PointNetConfig(channels=(6, 8)))
    plain.load_state_dict(encoder.state_dict())
    inputs = _inputs(2, padding=0.0)

    features, voxel_of_point, _ = plain.point_features(
        inputs["voxels"], inputs["coordinates"], inputs["points_per_voxel"]
    )
    h = plain.layer1(features)
    pooled = torch.stack([h[voxel_of_point == v].max(0).values for v in range(4)])
    h = plain.layer2(torch.cat([h, pooled[voxel_of_point]], dim=1))
    want = torch.stack([h[voxel_of_point == v].max(0).values for v in range(4)])
    got = encoder(inputs).features
    b, z, x, y = inputs["coordinates"].T
    torch.testing.assert_close(got[b, :, z, x, y], want, rtol=1e-5, atol=1e-6)
    want.sin().sum().backward()
    got[b, :, z, x, y].sin().sum().backward()
    for (name, a), b_ in zip(encoder.named_parameters(), plain.parameters(), strict=True):
        assert a.grad is not None and b_.grad is not None
        torch.testing.assert_close(a.grad, b_.grad, rtol=1e-4, atol=1e-6, msg=name)
    for a, b_ in zip(encoder.buffers(), plain.buffers(), strict=True):
        torch.testing.assert_close(a, b_)


def test_point_features_kernel_is_the_torch_formula() -> None:
    """On the CPU the features come from one numba pass; float64 takes the torch formula
    (as other devices do): both give the same features and voxels."""
    space = CartesianSpace((-4.0, -4.0, -2.0), (4.0, 4.0, 2.0), (1.0, 1.0, 4.0))
    encoder = PointNetEncoder(space, PointNetConfig(channels=(6, 8)))
    inputs = _inputs(3, padding=7.0)
    args = (inputs["coordinates"], inputs["points_per_voxel"])
    features, voxel_of_point, lengths = encoder.point_features(inputs["voxels"], *args)
    want = encoder.point_features(inputs["voxels"].double(), *args)
    assert features.dtype == torch.float32 and features.shape == (11, 10)
    torch.testing.assert_close(features.double(), want[0], rtol=0, atol=1e-6)
    assert torch.equal(voxel_of_point, want[1]) and torch.equal(lengths, want[2])
