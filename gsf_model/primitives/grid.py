"""Grid: a feature volume bound to the Space and Pose that say where its cells are."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gsf_model.primitives.pose import Pose
from gsf_model.primitives.space import Space


@dataclass(frozen=True, eq=False)
class Occupancy:
    """The few BEV columns that hold a Grid's features, the rest being zeros it was scattered
    into: convolutions can read these alone (`occupied_conv`).

    cells: (K,) int64 unique columns n * X * Y + x * Y + y; values: (K, C * Z) the Grid's
    `bev()` features there, the tensor they were scattered from, so that gradients reach it
    without passing through the dense map (whose zeros pass none back).
    """

    cells: torch.Tensor
    values: torch.Tensor


@dataclass(frozen=True, eq=False)
class Grid:
    """features (N, C, Z, X, Y) over `space`'s lattice; pose (N or 1) maps the Space's frame
    to the base (ego) frame, `base_from_space`.

    occupied: for features scattered into zeros (a PointNet canvas), where they are
    (`Occupancy`); None when not known. Anything that makes new features drops it.
    """

    features: torch.Tensor
    space: Space
    pose: Pose
    occupied: Occupancy | None = None

    def __post_init__(self) -> None:
        f = self.features
        if not isinstance(f, torch.Tensor) or f.ndim != 5:
            shape = tuple(f.shape) if isinstance(f, torch.Tensor) else type(f).__name__
            raise ValueError(f"Grid.features: expected a (N, C, Z, X, Y) tensor, got {shape}")
        if tuple(f.shape[2:]) != tuple(self.space.shape):
            raise ValueError(
                f"Grid.features: spatial shape {tuple(f.shape[2:])} does not match the Space's "
                f"(Z, X, Y) = {self.space.shape}"
            )
        if len(self.pose) not in (1, f.shape[0]):
            raise ValueError(
                f"Grid.pose: {len(self.pose)} transforms for a batch of {f.shape[0]}; expected 1 "
                "or one per sample"
            )

    @property
    def batch_size(self) -> int:
        return self.features.shape[0]

    @property
    def channels(self) -> int:
        return self.features.shape[1]

    def with_features(self, features: torch.Tensor) -> Grid:
        """The same Space and Pose over new features (same Z, X, Y)."""
        return Grid(features, self.space, self.pose)

    def bev(self) -> torch.Tensor:
        """(N, C * Z, X, Y): Z folded into channels, channel-major (c * Z + z)."""
        n, c, z, x, y = self.features.shape
        return self.features.reshape(n, c * z, x, y)
