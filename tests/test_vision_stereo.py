from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from vision_fixtures import stereo_dataset  # noqa: F401 (fixture)

from gsf_data.store.dataset import Dataset
from gsf_model.ablate import load_sweep, run_config
from gsf_model.config import from_dict
from gsf_model.encoders.image_features import ImageFeatureConfig
from gsf_model.encoders.stereo_cost_volume import (
    StereoCostVolumeConfig,
    StereoCostVolumeEncoder,
    lidar_depth_image,
)
from gsf_model.encoders.stereo_warp import (
    stereo_baseline,
    sweep_right_to_left,
    warp_right_to_left,
)
from gsf_model.losses.depth import (
    photometric_loss,
    ssim,
    supervised_depth_loss,
    window_mean_3x3,
)
from gsf_model.primitives.space import CartesianSpace
from gsf_model.sweep_parity import SweepEntry, image_featurizers, parity_problems


def _shifted_pair(shift: int, channels: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
    """(left, right) (1, C, 12, 20) views of one random scene with left(u) = right(u - shift)."""
    torch.manual_seed(0)
    scene = torch.rand(1, channels, 12, 20 + shift)
    return scene[..., :20], scene[..., shift : 20 + shift]


def test_the_true_disparity_plane_wins_the_sweep() -> None:
    left, right = _shifted_pair(3, channels=8)
    planes = torch.arange(7.0)[None, :, None, None].expand(1, 7, 12, 20)
    warped, inside = warp_right_to_left(right, planes)
    assert warped.shape == (1, 8, 7, 12, 20) and inside.shape == (1, 7, 12, 20)
    # score each plane where every plane's sample is inside the right image
    cost = ((warped - left[:, :, None]) ** 2).mean(1)[..., 6:]
    assert cost.mean((0, 2, 3)).argmin().item() == 3
    assert torch.all(cost[:, 3] < 1e-10)
    # normalised correlation peaks at the true plane at every pixel
    similarity = torch.nn.functional.cosine_similarity(warped, left[:, :, None], dim=1)
    assert bool((similarity[..., 6:].argmax(1) == 3).all())


@pytest.mark.parametrize("per_sample", [False, True], ids=["one_calibration", "two"])
def test_the_plane_sweep_shifts_as_the_bilinear_warp(per_sample: bool) -> None:
    """Per-plane shifts give warp_right_to_left's values and gradients for maps constant over
    each plane: integer, fractional, zero and beyond-the-image disparities; samples of one
    calibration or of two (other shifts per sample)."""
    torch.manual_seed(0)
    right = torch.randn(2, 3, 5, 17, dtype=torch.float64, requires_grad=True)
    disparity = torch.tensor([0.0, 0.25, 1.0, 3.7, 16.5, 20.0], dtype=torch.float64)
    disparity = disparity.expand(2, -1) * torch.tensor([[1.0], [1.3 if per_sample else 1.0]])
    swept = sweep_right_to_left(right, disparity)
    warped, _ = warp_right_to_left(right, disparity[:, :, None, None].expand(-1, -1, 5, 17))
    torch.testing.assert_close(swept, warped, rtol=0, atol=1e-12)
    (a,) = torch.autograd.grad(swept.sin().sum(), right)
    (b,) = torch.autograd.grad(warped.sin().sum(), right)
    torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match=">= 0"):
        sweep_right_to_left(right, -disparity - 1)


def test_photometric_loss_is_zero_for_a_perfect_warp() -> None:
    left, right = _shifted_pair(2)
    reconstruction, inside = warp_right_to_left(right, torch.full((1, 12, 20), 2.0))
    mask = inside.clone()
    mask[..., :3] = False  # SSIM windows at the first valid column reach unwarped pixels
    assert photometric_loss(left, reconstruction, mask).item() == pytest.approx(0.0, abs=1e-6)
    assert photometric_loss(left, torch.rand_like(left), mask).item() > 0.05
    torch.testing.assert_close(ssim(left, left), torch.ones_like(left))


def test_window_mean_is_avg_pool_forward_and_backward() -> None:
    torch.manual_seed(0)
    image = torch.rand(2, 3, 9, 14, dtype=torch.float64, requires_grad=True)
    weights = torch.rand(2, 3, 7, 12, dtype=torch.float64)
    ours = window_mean_3x3(image)
    (grad_ours,) = torch.autograd.grad((ours * weights).sum(), image)
    pooled = F.avg_pool2d(image, 3, 1)
    (grad_pooled,) = torch.autograd.grad((pooled * weights).sum(), image)
    torch.testing.assert_close(ours, pooled)
    torch.testing.assert_close(grad_ours, grad_pooled)


def test_supervised_depth_loss() -> None:
    target = torch.zeros(1, 4, 5)
    target[0, 1, 2], target[0, 3, 4] = 12.0, 30.0
    perfect = torch.where(target > 0, target, torch.full_like(target, 7.0))
    assert supervised_depth_loss(perfect, target).item() == 0.0
    off = perfect + 2.0
    assert supervised_depth_loss(off, target).item() == pytest.approx(1.5)  # smooth L1 at 2 m
    empty = supervised_depth_loss(perfect.requires_grad_(), torch.zeros(1, 4, 5))
    assert empty.item() == 0.0 and empty.requires_grad


def test_lidar_depth_image_keeps_the_nearest_point() -> None:
    K = np.array([[10.0, 0, 4.0], [0, 10.0, 3.0], [0, 0, 1]])
    points = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, 8.0], [1.0, 0.0, 10.0], [0.0, 0.0, -3.0]])
    depth = lidar_depth_image(points, np.eye(4), K, 8, 6)
    assert depth[3, 4] == 5.0 and depth[3, 5] == 10.0 and np.count_nonzero(depth) == 2


def test_cost_volume_encoder_on_a_synthetic_pair(stereo_dataset: Path) -> None:  # noqa: F811
    ds = Dataset.open(stereo_dataset)
    frame = ds.frame(0)
    calib = frame.calibration
    poses = torch.tensor(
        np.stack([calib["stereo_left"].ego_from_sensor, calib["stereo_right"].ego_from_sensor])
    )
    assert stereo_baseline(poses[None, 0], poses[None, 1]).item() == pytest.approx(0.356)
    with pytest.raises(ValueError, match="rectified"):
        stereo_baseline(poses[None, 1], poses[None, 0])
    # a batch of any size (a batch of 4 once failed to broadcast against the (N, 2) offsets)
    for n in (3, 4):
        batch = stereo_baseline(poses[0].expand(n, 4, 4), poses[1].expand(n, 4, 4))
        assert batch.shape == (n,) and torch.allclose(batch, batch[:1].expand(n))
    space = CartesianSpace((0.0, -9.6, -1.0), (19.2, 9.6, 3.0), (0.6, 0.6, 1.0))
    features = ImageFeatureConfig(channels=(8, 8), blocks=(1, 1), out_channels=8)
    for loss in ("supervised", "unsupervised"):
        config = StereoCostVolumeConfig(
            cameras=("stereo_left", "stereo_right"),
            features=features,
            depth=(2.0, 30.0, 8),
            volume_channels=6,
            volume_layers=1,
            depth_loss=loss,
        )
        encoder = StereoCostVolumeEncoder(space, config)
        prepare = encoder.make_input()
        sample = prepare.prepare(frame)
        if loss == "supervised":
            target = sample["depth_target"]
            assert target.shape == (48, 96) and np.count_nonzero(target) > 100
        grid = encoder(prepare.collate([sample, sample]))
        assert grid.features.shape == (2, 7, *space.shape)
        assert encoder.last_depth is not None and encoder.last_depth.shape == (2, 12, 24)
        aux = encoder.auxiliary_losses()
        assert set(aux) == ({"depth"} if loss == "supervised" else {"photometric", "smoothness"})
        sum(aux.values()).backward()
        assert encoder.depth_logits.weight.grad is not None


def test_hourglass_and_monodepth2_cost_volume_on_a_synthetic_pair(
    stereo_dataset: Path,  # noqa: F811
) -> None:
    """The hour-glass aggregation and the monodepth2 losses keep the plain encoder's Grid."""
    torch.set_num_threads(1)
    frame = Dataset.open(stereo_dataset).frame(0)
    space = CartesianSpace((0.0, -9.6, -1.0), (19.2, 9.6, 3.0), (0.6, 0.6, 1.0))
    features = ImageFeatureConfig(channels=(8, 8), blocks=(1, 1), out_channels=8)
    shapes = []
    for aggregation, loss in (("plain", "ssim_l1"), ("hourglass", "monodepth2")):
        torch.manual_seed(0)
        config = StereoCostVolumeConfig(
            features=features,
            depth=(2.0, 30.0, 7),  # an odd plane count: the hour-glass pads and crops
            volume_channels=6,
            volume_layers=1,
            aggregation=aggregation,  # type: ignore[arg-type]
            hourglass_stacks=2,
            depth_loss="unsupervised",
            unsupervised_loss=loss,  # type: ignore[arg-type]
            loss_scales=3,
        )
        encoder = StereoCostVolumeEncoder(space, config)
        prepare = encoder.make_input()
        sample = prepare.prepare(frame)
        grid = encoder(prepare.collate([sample, sample]))
        shapes.append(grid.features.shape)
        aux = encoder.auxiliary_losses()
        assert set(aux) == {"photometric", "smoothness"}
        assert all(bool(torch.isfinite(v)) for v in aux.values())
        (sum(aux.values()) + grid.features.mean()).backward()
        assert encoder.depth_logits.weight.grad is not None
        assert encoder.features.stem[0].weight.grad is not None
    assert shapes[0] == shapes[1] == (2, 7, *space.shape)


@pytest.mark.parametrize("tiny", [False, True], ids=["full", "tiny"])
def test_every_stereo_approach_shares_one_image_featurizer(tiny: bool) -> None:
    """The paper's stereo approaches share one image featurizer: every camera encoder of the
    stereo sweep's configs (cost volume, Raycast stereo, Raycast mono) has the same one, and
    parity reports a run whose featurizer differs."""
    sweep = load_sweep("stereo").tiny() if tiny else load_sweep("stereo")
    entries = [SweepEntry(r.name, r.dataset, run_config(sweep, r, {})) for r in sweep.runs]
    featurizers = [f for e in entries for _, f in image_featurizers(e.config)]
    assert len(featurizers) == len(entries) == 5
    assert all(f == featurizers[0] for f in featurizers), featurizers
    assert parity_problems(entries) == []
    first = entries[0].config
    encoder = {
        **first.encoders[0],
        "features": {**first.encoders[0]["features"], "out_channels": 8},
    }
    narrow = from_dict({**first.raw, "encoders": [encoder]}, "narrow.toml")
    problems = parity_problems([*entries[1:], SweepEntry("narrow", "stereo", narrow)])
    assert len(problems) == 1 and "image featurizer" in problems[0]
    assert "'narrow'" in problems[0] and "out_channels" in problems[0]
