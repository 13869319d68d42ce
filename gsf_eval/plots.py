"""The report's figures: AP against distance, precision against recall, grouped bars and the
loss curve (PNG).

Figures are drawn on matplotlib's Agg canvas directly (no pyplot), so plotting needs no
display, keeps no global state between calls and is safe in worker processes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from gsf_data.store.atomic import atomic_path

if TYPE_CHECKING:  # types only: a process that just draws loads no evaluation modules
    from gsf_eval.average_precision import PrecisionRecall
    from gsf_eval.metrics import BucketMetrics
    from gsf_eval.training_log import TrainingLog

_DPI = 110
_PAD_INCHES = 0.1  # matplotlib's savefig.pad_inches default, the margin "tight" leaves


def plot_ap_vs_distance(
    series: Sequence[tuple[str, Sequence[BucketMetrics]]],
    path: Path,
    *,
    title: str,
    iou_threshold: float,
    show_counts: bool = True,
    bars: str = "95 % bootstrap interval over frames",
) -> Path:
    """AP (%) per distance ring, one line per (label, rings); below, ground truth per ring.

    Rings without counted ground truth have no AP and leave a gap in their line. Rings with
    an interval (`BucketMetrics.ap_interval`; `bars` says what it is) carry it as an error
    bar, the series nudged apart sideways so that their bars do not hide each other. The
    counts panel shows the first series' ground truth (show_counts=False leaves it out).
    """
    figure = Figure(figsize=(8.0, 5.2 if show_counts else 4.2), dpi=_DPI)
    FigureCanvasAgg(figure)
    if show_counts:
        top, bottom = figure.subplots(
            2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1], "hspace": 0.08}
        )
    else:
        top, bottom = figure.subplots(1, 1), None
    edges: list[float] = []
    with_bars = False
    for n, (label, rings) in enumerate(series):
        if not rings:
            continue
        edges = [rings[0].min_m, *(r.max_m for r in rings)]
        width = np.array([r.max_m - r.min_m for r in rings])
        shift = (n - (len(series) - 1) / 2) * 0.5 * width / max(len(series), 2)
        middle = np.array([(r.min_m + r.max_m) / 2 for r in rings]) + shift
        ap = np.array([np.nan if r.ap is None else 100.0 * r.ap for r in rings])
        (line,) = top.plot(middle, ap, marker="o", linewidth=1.8, label=label)
        spans = _interval_bars(rings, ap)
        if spans is not None:
            with_bars = True
            top.errorbar(
                middle, ap, yerr=spans, fmt="none", ecolor=line.get_color(), capsize=2.5,
                alpha=0.7, linewidth=1.0,
            )  # fmt: skip
    top.set_ylabel(f"BEV AP@{iou_threshold:g} (%)")
    if with_bars:
        title += f"\nbars: {bars}"
    top.set_ylim(0, 102)
    top.grid(True, alpha=0.3)
    top.set_title(title)
    top.legend(loc="lower left", fontsize="small")
    axis = top
    if bottom is not None and series and series[0][1]:
        rings = series[0][1]
        bottom.bar(
            [(r.min_m + r.max_m) / 2 for r in rings],
            [r.num_gt for r in rings],
            width=[0.85 * (r.max_m - r.min_m) for r in rings],
            color="0.6",
        )
        bottom.set_ylabel("ground truth\n(boxes)")
        bottom.grid(True, axis="y", alpha=0.3)
        axis = bottom
    if edges:
        axis.set_xlim(edges[0], edges[-1])
        if len(edges) <= 25:
            ticks = list(edges)
            # a last ring cut short by max_range (50 -> 51.2 m) would print its two labels
            # on top of each other: label the range's end only
            if len(ticks) > 2 and ticks[-1] - ticks[-2] < 0.5 * (ticks[-2] - ticks[-3]):
                del ticks[-2]
            axis.set_xticks(ticks)
    axis.set_xlabel("distance from the ego vehicle, ground plane (m)")
    _save(figure, path)
    return path


def _interval_bars(rings: Sequence[BucketMetrics], ap: np.ndarray) -> np.ndarray | None:
    """(2, B) distances below and above each ring's AP (%) to its interval's ends; None
    when no ring has an interval."""
    if all(r.ap_interval is None for r in rings):
        return None
    low = np.array([np.nan if r.ap_interval is None else 100 * r.ap_interval[0] for r in rings])
    high = np.array([np.nan if r.ap_interval is None else 100 * r.ap_interval[1] for r in rings])
    bars: np.ndarray = np.nan_to_num(np.stack([ap - low, high - ap]).clip(min=0), nan=0.0)
    return bars


def plot_precision_recall(
    curves: Sequence[tuple[str, PrecisionRecall, float | None]],
    path: Path,
    *,
    title: str,
) -> Path:
    """Precision against recall, one line per (label, curve, AP) with its AP in the legend.

    The solid line is the precision envelope (what all-points AP integrates); the faint one
    the raw precision at each score threshold.
    """
    figure = Figure(figsize=(6.0, 5.0), dpi=_DPI)
    FigureCanvasAgg(figure)
    axis = figure.subplots(1, 1)
    for label, curve, ap in curves:
        if curve.num_gt == 0 or len(curve.tp) == 0:
            continue
        shown = _thinned(curve.recall)
        recall = np.concatenate([[0.0], curve.recall[shown]])
        envelope = curve.envelope()[shown]
        envelope = np.concatenate([[envelope[0]], envelope])
        text = "n/a" if ap is None else f"{100 * ap:.1f}%"
        (line,) = axis.step(recall, envelope, where="pre", label=f"{label} (AP {text})")
        axis.plot(
            curve.recall[shown],
            curve.precision[shown],
            color=line.get_color(),
            alpha=0.3,
            linewidth=0.8,
        )
    axis.set_xlabel("recall (share of ground-truth boxes found)")
    axis.set_ylabel("precision (share of detections correct)")
    axis.set_xlim(0, 1.0)
    axis.set_ylim(0, 1.02)
    axis.grid(True, alpha=0.3)
    axis.set_title(title)
    if axis.get_legend_handles_labels()[0]:
        axis.legend(loc="lower left", fontsize="small")
    else:
        axis.text(0.5, 0.5, "no detections or no ground truth", ha="center", va="center")
    _save(figure, path)
    return path


def plot_grouped_bars(
    groups: Sequence[str],
    series: Sequence[tuple[str, Sequence[float | None]]],
    path: Path,
    *,
    title: str,
    ylabel: str,
    counts: Sequence[int] | None = None,
) -> Path:
    """Bars per group, one colour per (label, values) series; values in [0, 1] drawn in percent.

    A missing value (None) leaves an empty slot marked "n/a"; counts, one per group, label the
    groups with the ground truth behind them.
    """
    figure = Figure(figsize=(max(6.0, 1.2 * len(groups) + 2.5), 4.4), dpi=_DPI)
    FigureCanvasAgg(figure)
    axis = figure.subplots(1, 1)
    width = 0.8 / max(len(series), 1)
    x = np.arange(len(groups))
    for k, (label, values) in enumerate(series):
        at = x - 0.4 + width * (k + 0.5)
        heights = np.array([np.nan if v is None else 100 * v for v in values])
        axis.bar(at, np.nan_to_num(heights), width, label=label)
        for position, height in zip(at, heights, strict=True):
            if np.isnan(height):
                axis.text(position, 1.0, "n/a", ha="center", va="bottom", fontsize="x-small")
    names = list(groups)
    if counts is not None:
        names = [f"{g}\n({n} GT)" for g, n in zip(groups, counts, strict=True)]
    axis.set_xticks(x, names)
    axis.set_ylim(0, 105)
    axis.set_ylabel(ylabel)
    axis.grid(True, axis="y", alpha=0.3)
    axis.set_title(title)
    if series:
        axis.legend(loc="upper right", fontsize="small")
    _save(figure, path)
    return path


def plot_loss_curve(log: TrainingLog, path: Path, *, title: str) -> Path:
    """The training loss by step (each term faint, the total solid, a running mean over 5 % of
    the steps dashed) and the validation loss at its passes, on a log scale."""
    figure = Figure(figsize=(8.0, 4.6), dpi=_DPI)
    FigureCanvasAgg(figure)
    axis = figure.subplots(1, 1)
    for name, values in log.terms.items():
        axis.plot(log.steps, values, linewidth=0.7, alpha=0.35, label=name)
    axis.plot(log.steps, log.loss, color="black", linewidth=1.0, label="training loss")
    window = max(1, len(log) // 20)
    if len(log) > 2 * window:
        smooth = np.convolve(log.loss, np.ones(window) / window, mode="valid")
        axis.plot(log.steps[window - 1 :], smooth, "k--", linewidth=1.2, label=f"mean of {window}")
    if len(log.val_steps):
        axis.plot(log.val_steps, log.val_loss, "o-", color="tab:red", label="validation loss")
    if np.all(log.loss > 0):
        axis.set_yscale("log")
    axis.set_xlabel("training step")
    axis.set_ylabel("loss")
    axis.grid(True, alpha=0.3)
    axis.set_title(title)
    axis.legend(loc="upper right", fontsize="x-small", ncols=2)
    _save(figure, path)
    return path


def _thinned(recall: np.ndarray, points: int = 2000) -> np.ndarray:
    """Indices of at most ~2 * points curve points: the last at each of `points` recall steps
    and the first and last overall. A detector with float scores has one point per detection,
    which no figure can show and which makes drawing slow."""
    if len(recall) <= 2 * points:
        return np.arange(len(recall))
    steps = np.searchsorted(recall, np.linspace(0.0, recall[-1], points), side="right") - 1
    return np.unique(np.concatenate([[0], np.clip(steps, 0, None), [len(recall) - 1]]))


def _save(figure: Figure, path: Path) -> None:
    """`figure` as a PNG cropped to what it draws (matplotlib's bbox_inches="tight" and its
    0.1-inch pad), drawn once: "tight" draws the whole figure an extra time to measure it
    (~30 % of a plot here), while the extents computed from the canvas's renderer are the
    same and give the same pixels (tests/test_eval_figure_pool.py)."""
    # measured with the figure's own Agg canvas's renderer (every figure here has one)
    box = figure.get_tightbbox().padded(_PAD_INCHES)
    # a temporary name and a rename: a half-drawn PNG never sits under the final name
    with atomic_path(Path(path)) as tmp:
        figure.savefig(tmp, format="png", bbox_inches=box)
