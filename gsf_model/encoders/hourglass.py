"""3D aggregation of a plane-sweep cost volume: a stacked hour-glass (DSGN / PSMNet style).

A stem of 3x3x3 conv + batch norm + ReLU layers maps the (N, C_in, D, H, W) volume to `width`
channels; each stack is an encoder-decoder over (depth, height, width): two stride-2 3D conv
levels (2 * width channels) down, two stride-2 transposed 3D convs back up, the first level's
features added back on the way up (skip connection), and the stack's output added to its
input (residual across stacks). The last batch norm of every stack starts at zero, so an
untrained stack is the identity and the hour-glass starts as its stem. Sizes that are not
multiples of 4 are replicate-padded at their far ends and cropped back.
"""

from __future__ import annotations

from itertools import pairwise

import torch
import torch.nn.functional as F
from torch import nn

# the volume's D, H and W are padded to a multiple of this (two stride-2 levels)
HOURGLASS_MULTIPLE = 4


def conv3d_layout(volume: torch.Tensor) -> torch.Tensor:
    """(N, C, D, H, W) `volume` in the memory layout 3D convolutions run fastest in here:
    channels-last on the CPU, where oneDNN's 3x3x3 convolutions with their backward take
    about half the time they take channels-first (benchmarks/bench_cost_volume.py); as it
    is elsewhere, since cuDNN's choice has not been measured here. The values, and so the
    model, are the same."""
    if volume.device.type != "cpu":
        return volume
    return volume.contiguous(memory_format=torch.channels_last_3d)


def conv3d_cat(parts: list[torch.Tensor]) -> torch.Tensor:
    """(N, sum C_i, D, H, W) concatenation of (N, C_i, D, H, W) `parts` along the channels, in
    conv3d_layout's layout: built channels-last in one copy on the CPU (a concatenation
    followed by a layout change would copy the volume twice)."""
    if parts[0].device.type != "cpu":
        return torch.cat(parts, 1)
    return torch.cat([p.permute(0, 2, 3, 4, 1) for p in parts], -1).permute(0, 4, 1, 2, 3)


def conv3d_bn_relu(in_channels: int, out_channels: int, stride: int = 1) -> nn.Sequential:
    """3x3x3 conv (padding 1, no bias) + BatchNorm3d + ReLU."""
    return nn.Sequential(
        nn.Conv3d(in_channels, out_channels, 3, stride, 1, bias=False),
        nn.BatchNorm3d(out_channels),
        nn.ReLU(inplace=True),
    )


def _up(in_channels: int, out_channels: int) -> nn.Sequential:
    """Stride-2 3x3x3 transposed conv (doubles D, H, W exactly) + BatchNorm3d."""
    return nn.Sequential(
        nn.ConvTranspose3d(in_channels, out_channels, 3, 2, 1, output_padding=1, bias=False),
        nn.BatchNorm3d(out_channels),
    )


class Hourglass3d(nn.Module):
    """One hour-glass: (N, width, D, H, W) -> the same shape (D, H, W multiples of 4).

    down1 / down2: stride-2 levels of 2 * width channels; up2 / up1: transposed convs back to
    the first level and to the input size. Returns input + decoder output (a residual stack).
    """

    def __init__(self, width: int) -> None:
        super().__init__()
        inner = 2 * width
        self.down1 = nn.Sequential(conv3d_bn_relu(width, inner, 2), conv3d_bn_relu(inner, inner))
        self.down2 = nn.Sequential(conv3d_bn_relu(inner, inner, 2), conv3d_bn_relu(inner, inner))
        self.up2 = _up(inner, inner)
        self.up1 = _up(inner, width)
        last_norm = self.up1[1]
        assert isinstance(last_norm, nn.BatchNorm3d)
        nn.init.zeros_(last_norm.weight)  # the untrained stack is the identity

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        level1 = self.down1(x)  # (N, 2w, D/2, H/2, W/2)
        level2 = self.down2(level1)  # (N, 2w, D/4, H/4, W/4)
        up = F.relu(self.up2(level2) + level1)  # skip connection at the first level
        out: torch.Tensor = x + self.up1(up)
        return out


class HourglassAggregation(nn.Module):
    """(N, in_channels, D, H, W) cost volume -> (N, width, D, H, W) aggregated features.

    stem_layers (>= 1) conv layers to `width` channels, then `stacks` (>= 1) residual
    Hourglass3d stacks; any D, H, W (padded to a multiple of 4 inside, cropped back).
    """

    def __init__(self, in_channels: int, width: int, stacks: int = 1, stem_layers: int = 2) -> None:
        super().__init__()
        if stacks < 1 or stem_layers < 1 or width < 1:
            raise ValueError(
                f"HourglassAggregation: expected width, stacks and stem_layers >= 1, got "
                f"width={width}, stacks={stacks}, stem_layers={stem_layers}"
            )
        widths = [in_channels] + [width] * stem_layers
        self.stem = nn.Sequential(*(conv3d_bn_relu(a, b) for a, b in pairwise(widths)))
        self.stacks = nn.ModuleList(Hourglass3d(width) for _ in range(stacks))
        self.out_channels = int(width)

    def forward(self, volume: torch.Tensor) -> torch.Tensor:
        x, (d, h, w) = self._stem(volume)
        for stack in self.stacks:  # each stack's output freed as the next one runs
            x = stack(x)
        return x[:, :, :d, :h, :w]

    def stack_outputs(self, volume: torch.Tensor) -> list[torch.Tensor]:
        """Every stack's (N, width, D, H, W) output, first to last (the last is `forward`'s):
        what intermediate supervision (PSMNet, DSGN) regresses a depth from. All of them
        stay alive until the caller drops the list: for training, where autograd keeps them
        anyway."""
        x, (d, h, w) = self._stem(volume)
        outputs = []
        for stack in self.stacks:
            x = stack(x)
            outputs.append(x[:, :, :d, :h, :w])
        return outputs

    def _stem(self, volume: torch.Tensor) -> tuple[torch.Tensor, tuple[int, int, int]]:
        """The stem's output on `volume` padded to multiples of 4, and the (D, H, W) to crop
        back to."""
        d, h, w = volume.shape[2:]
        pads = [(-size) % HOURGLASS_MULTIPLE for size in (w, h, d)]
        if any(pads):
            volume = F.pad(volume, (0, pads[0], 0, pads[1], 0, pads[2]), mode="replicate")
        # again after the padding: a guard, as padding need not keep the layout
        x: torch.Tensor = self.stem(conv3d_layout(volume))
        return x, (d, h, w)
