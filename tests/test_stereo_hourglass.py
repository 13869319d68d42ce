"""The stacked 3D hour-glass aggregation of the stereo cost volume."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from gsf_model.config import ConfigError
from gsf_model.encoders import hourglass as hourglass_module
from gsf_model.encoders.hourglass import HourglassAggregation, conv3d_cat, conv3d_layout
from gsf_model.encoders.image_features import ImageFeatureConfig
from gsf_model.encoders.stereo_cost_volume import (
    StereoCostVolumeConfig,
    StereoCostVolumeEncoder,
    _depth_distribution,
)
from gsf_model.primitives.space import CartesianSpace

# several intra-op threads on a small shared CPU spin against each other
torch.set_num_threads(1)

SPACE_TABLE = {
    "range_min": [0.0, -9.6, -1.0],
    "range_max": [19.2, 9.6, 3.0],
    "resolution": [0.6, 0.6, 1.0],
}


def _encoder(aggregation: str, **keys: object) -> StereoCostVolumeEncoder:
    table = {
        "features": {"channels": [8, 8], "blocks": [1, 1], "out_channels": 8},
        "depth": [2.0, 30.0, 8],
        "volume_channels": 6,
        "volume_layers": 1,
        "aggregation": aggregation,
        "space": SPACE_TABLE,
        **keys,
    }
    return StereoCostVolumeEncoder.from_config(table, "test.toml: encoders[0] (stereo)")


@pytest.mark.parametrize("size", [(8, 12, 16), (7, 11, 13), (5, 23, 48), (1, 1, 1)])
def test_hourglass_keeps_the_plain_aggregations_shapes(size: tuple[int, int, int]) -> None:
    torch.manual_seed(0)
    volume = torch.randn(2, 17, *size)
    plain = _encoder("plain").aggregate
    hourglass = HourglassAggregation(17, 6, stacks=2, stem_layers=1)
    out = hourglass(volume)
    assert out.shape == plain(volume).shape == (2, 6, *size)
    out.square().mean().backward()
    assert all(p.grad is not None for p in hourglass.parameters())


def test_the_channels_last_layout_changes_no_value_or_gradient(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The CPU runs the 3D aggregation channels-last (faster oneDNN kernels): the same
    outputs and parameter gradients as channels-first, to float rounding."""
    torch.manual_seed(0)
    volume = torch.randn(2, 9, 7, 11, 13)  # padded inside: the layout must survive padding
    assert conv3d_layout(volume).is_contiguous(memory_format=torch.channels_last_3d)
    model = HourglassAggregation(9, 4, stacks=2, stem_layers=2)
    seen: list[bool] = []  # whether the stem's first convolution got a channels-last input
    model.stem[0][0].register_forward_pre_hook(
        lambda _, args: seen.append(args[0].is_contiguous(memory_format=torch.channels_last_3d))
    )
    results = []
    for layout in (conv3d_layout, lambda v: v):
        monkeypatch.setattr(hourglass_module, "conv3d_layout", layout)
        model.zero_grad()
        out = model(volume)  # channels-first in: the aggregation lays it out itself
        out.sin().sum().backward()
        results.append((out.detach(), [p.grad.clone() for p in model.parameters()]))
    assert seen == [True, False]
    (last, last_grads), (first, first_grads) = results
    torch.testing.assert_close(last, first, rtol=1e-5, atol=1e-5)
    for a, b in zip(last_grads, first_grads, strict=True):  # summation order differs
        assert float((a - b).norm()) <= 1e-4 * float(b.norm()) + 1e-6


def test_the_volume_is_concatenated_in_the_aggregations_layout() -> None:
    torch.manual_seed(0)
    parts = [torch.randn(2, c, 3, 4, 5) for c in (4, 4, 1)]
    parts[0] = parts[0][:, :, :1].expand(-1, -1, 3, -1, -1)  # as the left features' planes
    volume = conv3d_cat(parts)
    assert volume.is_contiguous(memory_format=torch.channels_last_3d)
    torch.testing.assert_close(volume, torch.cat(parts, 1), rtol=0, atol=0)


def test_an_untrained_stack_is_the_identity_and_then_learns() -> None:
    torch.manual_seed(0)
    hourglass = HourglassAggregation(5, 4, stacks=2, stem_layers=2).eval()
    volume = torch.randn(1, 5, 8, 12, 16)  # multiples of 4: no padding
    torch.testing.assert_close(hourglass(volume), hourglass.stem(volume))
    hourglass.train()
    optimizer = torch.optim.SGD(hourglass.parameters(), lr=0.1)
    for _ in range(2):  # the first step opens the zero-initialised last norms
        optimizer.zero_grad()
        hourglass(volume).sin().sum().backward()
        optimizer.step()
    down = hourglass.stacks[0].down1[0][0].weight
    assert down.grad is not None and bool(down.grad.abs().sum() > 0)


def test_soft_argmin_recovers_a_known_depth_after_aggregation() -> None:
    """A noisy plane-sweep volume whose matching cost is lowest at a known plane per pixel: a
    few Adam steps of hour-glass + depth logits bring the soft-argmin to that plane."""
    torch.manual_seed(0)
    d, h, w = 8, 9, 11
    best = torch.randint(0, d, (1, h, w)).float()
    planes = torch.arange(d, dtype=torch.float32)[None, :, None, None]
    cost = (planes - best[:, None]).abs()  # (1, D, h, w)
    volume = torch.stack([-cost, torch.randn_like(cost), torch.randn_like(cost)], 1)
    volume = volume + 0.3 * torch.randn_like(volume)
    aggregate = HourglassAggregation(3, 8, stacks=1, stem_layers=1)
    logits = nn.Conv3d(8, 1, 3, 1, 1)
    parameters = [*aggregate.parameters(), *logits.parameters()]
    optimizer = torch.optim.Adam(parameters, lr=1e-2)

    def error() -> torch.Tensor:
        probability = torch.softmax(logits(aggregate(volume))[:, 0], dim=1)
        return ((probability * planes).sum(1) - best).abs().mean()

    before = float(error().detach())
    for _ in range(60):
        optimizer.zero_grad()
        loss = error()
        loss.backward()
        optimizer.step()
    after = float(error().detach())
    assert after < 0.25 and before > 1.0, (before, after)


def test_stacks_and_width_follow_the_config() -> None:
    encoder = _encoder("hourglass", hourglass_stacks=2, volume_layers=2, volume_channels=5)
    aggregate = encoder.aggregate
    assert isinstance(aggregate, HourglassAggregation)
    assert len(aggregate.stacks) == 2 and len(aggregate.stem) == 2
    assert aggregate.out_channels == 5 and encoder.out_channels == 6
    assert encoder.depth_logits.in_channels == 5
    # the plain aggregation keeps its module layout, so old checkpoints still load
    plain = StereoCostVolumeEncoder(
        CartesianSpace((0.0, -9.6, -1.0), (19.2, 9.6, 3.0), (0.6, 0.6, 1.0)),
        StereoCostVolumeConfig(
            features=ImageFeatureConfig(channels=(8, 8), blocks=(1, 1), out_channels=8),
            volume_channels=6,
            volume_layers=2,
        ),
    )
    assert [k for k in plain.state_dict() if k.startswith("aggregate.")][:2] == [
        "aggregate.0.weight",
        "aggregate.1.weight",
    ]


def test_bad_aggregation_keys_name_the_file_and_key() -> None:
    with pytest.raises(ConfigError, match=r"test\.toml.*aggregation"):
        _encoder("pyramid")
    with pytest.raises(ConfigError, match=r"test\.toml.*hourglass_stacks"):
        _encoder("hourglass", hourglass_stacks=0)
    with pytest.raises(ConfigError, match=r"test\.toml.*loss_scales"):
        _encoder("plain", loss_scales=0)


def _open_stacks(aggregate: nn.Module, seed: int) -> None:
    """Give every stack's zero-initialised last norm random weights, so that the stacks are
    no longer the identity and their outputs differ."""
    assert isinstance(aggregate, HourglassAggregation)
    g = torch.Generator().manual_seed(seed)
    for stack in aggregate.stacks:
        norm = stack.up1[1]
        assert isinstance(norm, nn.BatchNorm3d)
        with torch.no_grad():
            norm.weight.copy_(torch.rand(norm.weight.shape, generator=g) + 0.5)


def test_stack_outputs_end_with_the_forward_output() -> None:
    torch.manual_seed(0)
    hourglass = HourglassAggregation(5, 4, stacks=3, stem_layers=1)
    _open_stacks(hourglass, 0)
    volume = torch.randn(1, 5, 7, 9, 10)  # padded inside, cropped back
    outputs = hourglass.stack_outputs(volume)
    assert [o.shape for o in outputs] == [(1, 4, 7, 9, 10)] * 3
    torch.testing.assert_close(outputs[-1], hourglass(volume))
    for a, b in ((0, 1), (1, 2), (0, 2)):
        assert not torch.allclose(outputs[a], outputs[b]), (a, b)


def _supervised_batch() -> dict[str, torch.Tensor]:
    """A random rectified pair (0.5 m baseline) with a LiDAR depth target at every 3rd pixel."""
    g = torch.Generator().manual_seed(0)
    n, height, width = 1, 24, 32
    poses = torch.eye(4, dtype=torch.float64).repeat(n, 2, 1, 1)
    poses[:, :, :3, :3] = torch.tensor([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=torch.float64)
    poses[:, 1, 1, 3] = -0.5  # the right camera 0.5 m to the right (ego y negative)
    intrinsics = torch.tensor([[20.0, 0, 16], [0, 20.0, 12], [0, 0, 1]]).repeat(n, 2, 1, 1)
    target = torch.zeros(n, height, width)
    target[:, ::3, ::3] = 5.0 + 20.0 * torch.rand(n, 8, 11, generator=g)
    return {
        "images": torch.randint(0, 255, (n, 2, 3, height, width), generator=g).to(torch.uint8),
        "intrinsics": intrinsics,
        "ego_from_camera": poses,
        "depth_target": target,
    }


def test_intermediate_supervision_weights_each_earlier_stack() -> None:
    torch.manual_seed(0)
    plain_last = _encoder("hourglass", hourglass_stacks=3, depth_loss="supervised")
    torch.manual_seed(0)
    supervised = _encoder(
        "hourglass", hourglass_stacks=3, depth_loss="supervised", stack_loss_weights=[0.5, 0.7]
    )
    for encoder in (plain_last, supervised):  # the same weights, stacks that differ
        _open_stacks(encoder.aggregate, 1)
    assert len(supervised.stack_depth_logits) == 2
    aggregate = supervised.aggregate
    assert isinstance(aggregate, HourglassAggregation)
    # what the forward aggregates and the geometry it scores depth with, kept for checking
    stacks: list[list[torch.Tensor]] = []
    geometry: list[tuple[object, ...]] = []
    stack_outputs, depth_losses = aggregate.stack_outputs, supervised._depth_losses
    aggregate.stack_outputs = lambda v: stacks.append(stack_outputs(v)) or stacks[-1]  # type: ignore[method-assign]
    supervised._depth_losses = (  # type: ignore[method-assign]
        lambda depth, *rest: geometry.append(rest) or depth_losses(depth, *rest)
    )
    batch = _supervised_batch()
    grid = supervised(batch)
    losses = supervised.auxiliary_losses()
    assert sorted(losses) == ["depth", "depth_stack1", "depth_stack2"]
    # the last stack's path (the Grid and its loss) is the same as without the extra terms
    torch.testing.assert_close(grid.features, plain_last(batch).features)
    torch.testing.assert_close(losses["depth"], plain_last.auxiliary_losses()["depth"])
    # each earlier term is its own stack's depth loss, weighted
    assert not torch.allclose(losses["depth_stack1"] / 0.5, losses["depth_stack2"] / 0.7)
    for i, weight in enumerate((0.5, 0.7)):
        logits = supervised.stack_depth_logits[i](stacks[0][i])
        _, depth = _depth_distribution(logits, supervised._depths)
        want = depth_losses(depth, *geometry[0])["depth"]  # type: ignore[arg-type]
        torch.testing.assert_close(losses[f"depth_stack{i + 1}"], weight * want)
    sum(losses.values()).backward()
    for conv in supervised.stack_depth_logits:
        assert isinstance(conv, nn.Conv3d) and conv.weight.grad is not None
        assert bool(conv.weight.grad.abs().sum() > 0)
    supervised.eval()  # a training signal only
    with torch.no_grad():
        supervised(batch)
    assert sorted(supervised.auxiliary_losses()) == ["depth"]


def test_bad_stack_loss_weights_name_the_key() -> None:
    with pytest.raises(ConfigError, match=r"test\.toml.*stack_loss_weights.*hourglass"):
        _encoder("plain", stack_loss_weights=[0.5])
    with pytest.raises(ConfigError, match=r"stack_loss_weights.*2 stacks before the last"):
        _encoder("hourglass", hourglass_stacks=3, stack_loss_weights=[0.5])
    with pytest.raises(ConfigError, match=r"stack_loss_weights.*finite weights >= 0"):
        _encoder("hourglass", hourglass_stacks=2, stack_loss_weights=[float("nan")])
    with pytest.raises(ConfigError, match=r"stack_loss_weights.*depth_loss"):
        _encoder("hourglass", hourglass_stacks=2, depth_loss="none", stack_loss_weights=[1.0])


def test_intermediate_supervision_of_the_unsupervised_loss() -> None:
    torch.manual_seed(0)
    encoder = _encoder(
        "hourglass",
        hourglass_stacks=2,
        depth_loss="unsupervised",
        unsupervised_loss="monodepth2",
        loss_scales=2,
        stack_loss_weights=[0.5],
    )
    encoder(_supervised_batch())
    losses = encoder.auxiliary_losses()
    assert sorted(losses) == [
        "photometric",
        "photometric_stack1",
        "smoothness",
        "smoothness_stack1",
    ]
    assert all(bool(torch.isfinite(v)) for v in losses.values())
    sum(losses.values()).backward()
    assert encoder.stack_depth_logits[0].weight.grad is not None


@pytest.mark.parametrize("aggregation", ["plain", "hourglass"])
def test_the_encoder_aggregates_a_channels_last_volume(aggregation: str) -> None:
    encoder = _encoder(aggregation, depth_loss="none")
    seen: list[bool] = []
    encoder.aggregate.register_forward_pre_hook(
        lambda _, args: seen.append(args[0].is_contiguous(memory_format=torch.channels_last_3d))
    )
    encoder(_supervised_batch())
    assert seen == [True]
