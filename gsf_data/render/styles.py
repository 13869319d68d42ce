"""How each kind of box is drawn, and the colour map of the points.

A box's role says what it is in the picture: ground truth (green) or a prediction (orange)
when nothing was scored; with an evaluation, counted ground truth that was found (green) or
missed (red), ground truth the evaluation ignores (grey), true positives (blue), false
positives (magenta) and detections dropped on ignored ground truth or outside the region
(light grey). Colours are (r, g, b) 0-255, chosen apart for colour-blind readers as far as
seven classes allow (blue/orange carry the main distinction).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from matplotlib import colormaps

Role = Literal[
    "ground_truth",
    "found",
    "missed",
    "ignored",
    "prediction",
    "true_positive",
    "false_positive",
    "dropped",
]


@dataclass(frozen=True)
class BoxStyle:
    """rgb: outline colour 0-255; width: outline pixels; label: the legend's words."""

    rgb: tuple[int, int, int]
    width: int
    label: str


STYLES: dict[Role, BoxStyle] = {
    "ground_truth": BoxStyle((60, 200, 80), 2, "ground truth"),
    "found": BoxStyle((60, 200, 80), 2, "ground truth, found"),
    "missed": BoxStyle((235, 50, 50), 3, "ground truth, missed"),
    "ignored": BoxStyle((150, 150, 150), 1, "ground truth, ignored"),
    "prediction": BoxStyle((255, 150, 0), 2, "prediction"),
    "true_positive": BoxStyle((50, 130, 255), 2, "true positive"),
    "false_positive": BoxStyle((230, 60, 210), 2, "false positive"),
    "dropped": BoxStyle((200, 200, 200), 1, "prediction, dropped"),
}
# drawn first to last, so that what matters most ends on top
DRAW_ORDER: tuple[Role, ...] = (
    "ignored",
    "dropped",
    "ground_truth",
    "found",
    "prediction",
    "true_positive",
    "false_positive",
    "missed",
)

BACKGROUND = (24, 24, 28)
RINGS = (70, 70, 80)
TEXT = (230, 230, 230)
POINT_COLOURMAP = "turbo"
# the darkest end of the map would vanish on the dark background: it starts this far in
_COLOURMAP_START = 0.12


def point_colours(values: np.ndarray, low: float, high: float) -> np.ndarray:
    """(N, 3) uint8 colours of (N,) values on the point colour map, clipped to [low, high]."""
    span = max(high - low, 1e-9)
    scaled = np.clip((np.asarray(values, np.float64) - low) / span, 0.0, 1.0)
    rgba = colormaps[POINT_COLOURMAP](_COLOURMAP_START + (1 - _COLOURMAP_START) * scaled)
    return np.asarray(np.round(rgba[:, :3] * 255), dtype=np.uint8)
