"""What a benchmark protocol adds to a report: its report.md section, its figure, its lines
in the printed summary."""

from __future__ import annotations

from pathlib import Path

from gsf_eval.plots import plot_grouped_bars
from gsf_eval.protocols.nuscenes import NuScenesMetrics
from gsf_eval.protocols.select import ProtocolMetrics
from gsf_eval.protocols.waymo import LEVELS, LevelMetrics, WaymoMetrics, range_labels


def figure_name(result: ProtocolMetrics) -> str:
    """The file name of the protocol's figure in the report directory."""
    return f"{result.name}.png"


def plot_protocol(result: ProtocolMetrics, out_dir: Path, title: str) -> Path:
    """The protocol's figure: nuScenes AP per class and threshold; Waymo AP and APH of the
    headline class by range and level."""
    path = out_dir / figure_name(result)
    if isinstance(result, NuScenesMetrics):
        classes = [c.name for c in result.per_class]
        return plot_grouped_bars(
            classes,
            [
                (f"< {t:g} m", [c.ap_by_threshold[t] for c in result.per_class])
                for t in result.config.dist_ths
            ],
            path,
            title=f"{title}: nuScenes AP by centre-distance threshold "
            f"(mAP {_pct(result.mean_ap)}, NDS {_pct(result.nds)})",
            ylabel="AP (%)",
            counts=[c.num_gt for c in result.per_class],
        )
    head = result.headline
    shells = range_labels(result.config.range_edges)
    series: list[tuple[str, list[float | None]]] = []
    for level in LEVELS:
        for key in ("ap", "aph"):
            values = [
                None if head is None else getattr(head.by_range[s][level], key) for s in shells
            ]
            series.append((f"{level} {key.upper()}", values))
    name = "no Waymo class" if head is None else head.name
    return plot_grouped_bars(
        shells,
        series,
        path,
        title=f"{title}: Waymo {name} by range ({result.config.iou.upper()} IoU)",
        ylabel="AP / APH (%)",
        counts=None if head is None else [head.by_range[s]["L2"].num_gt for s in shells],
    )


def protocol_markdown(result: ProtocolMetrics) -> list[str]:
    """The protocol's section of report.md."""
    if isinstance(result, NuScenesMetrics):
        return _nuscenes_markdown(result)
    return _waymo_markdown(result)


def summary_lines(result: ProtocolMetrics) -> list[str]:
    """One or two lines for the printed summary."""
    if isinstance(result, NuScenesMetrics):
        classes = ", ".join(c.name for c in result.per_class) or "none"
        return [
            f"nuScenes: mAP {_pct(result.mean_ap)} NDS {_pct(result.nds)} mATE "
            f"{_num(result.tp_error('trans_err'))} mASE {_num(result.tp_error('scale_err'))} "
            f"mAOE {_num(result.tp_error('orient_err'))} (classes: {classes})"
        ]
    figures = " ".join(f"{label} {_pct(value)}" for label, value in result.headline_figures())
    name = "no class" if result.headline is None else result.headline.name
    return [f"Waymo {name} ({result.config.iou.upper()} IoU): {figures}"]


def _nuscenes_markdown(result: NuScenesMetrics) -> list[str]:
    thresholds = result.config.dist_ths
    out = [
        "## nuScenes protocol",
        "",
        "As nuscenes-devkit computes it: class ranges from the ego, ground truth without LiDAR "
        "points removed, centre-distance matching, AP above 10 % recall and precision, TP "
        f"errors at {result.config.dist_th_tp:g} m; boxes in the {result.frame} frame.",
        "",
        *_notes(result.notes),
        "| mAP (%) | NDS (%) | mATE (m) | mASE | mAOE (rad) | mAVE | mAAE |",
        "|---:|---:|---:|---:|---:|---:|---:|",
        f"| {_pct(result.mean_ap)} | {_pct(result.nds)} | "
        f"{_num(result.tp_error('trans_err'))} | {_num(result.tp_error('scale_err'))} | "
        f"{_num(result.tp_error('orient_err'))} | absent | absent |",
        "",
        "| class | AP (%) | "
        + " | ".join(f"AP < {t:g} m" for t in thresholds)
        + " | ATE (m) | ASE | AOE (rad) | GT | detections |",
        "|---|---:|" + "---:|" * len(thresholds) + "---:|---:|---:|---:|---:|",
    ]
    for c in result.per_class:
        aps = " | ".join(_pct(c.ap_by_threshold[t]) for t in thresholds)
        out.append(
            f"| {c.name} | {_pct(c.ap)} | {aps} | {_num(c.tp_errors['trans_err'])} | "
            f"{_num(c.tp_errors['scale_err'])} | {_num(c.tp_errors['orient_err'])} | "
            f"{c.num_gt} | {c.num_pred} |"
        )
    return [*out, "", f"![nuScenes AP]({figure_name(result)})", ""]


def _waymo_markdown(result: WaymoMetrics) -> list[str]:
    thresholds = ", ".join(f"{k} {v:g}" for k, v in result.config.iou_threshold.items())
    out = [
        "## Waymo protocol",
        "",
        f"{result.config.iou.upper()} IoU ({thresholds}); LEVEL_2: {result.config.l2_max_points} "
        "LiDAR points or fewer in the box, LEVEL_1: more (L1 ignores L2 boxes, L2 counts both; "
        "boxes without points are ignored); AP from Waymo's 101 score cutoffs; APH weighs each "
        "true positive by 1 - |dyaw| / pi.",
        "",
        *_notes(result.notes),
        "| class | L1 AP (%) | L1 APH (%) | L2 AP (%) | L2 APH (%) | GT L1 | GT L2 |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for c in result.per_class:
        out.append(f"| {c.name} | {_levels(c.levels)} |")
    means = {level: (result.mean(level, "ap"), result.mean(level, "aph")) for level in LEVELS}
    out.append(
        "| mean | "
        + " | ".join(f"{_pct(ap)} | {_pct(aph)}" for ap, aph in means.values())
        + " | | |"
    )
    head = result.headline
    if head is not None:
        out += [
            "",
            f"### {head.name} by range",
            "",
            "| range (m) | L1 AP (%) | L1 APH (%) | L2 AP (%) | L2 APH (%) | GT L1 | GT L2 |",
            "|---|---:|---:|---:|---:|---:|---:|",
        ]
        for shell, levels in head.by_range.items():
            out.append(f"| {shell} | {_levels(levels)} |")
    return [*out, "", f"![Waymo AP by range]({figure_name(result)})", ""]


def _levels(levels: dict[str, LevelMetrics]) -> str:
    cells = [_pct(v) for level in LEVELS for v in (levels[level].ap, levels[level].aph)]
    return " | ".join(cells + [str(levels[level].num_gt) for level in LEVELS])


def _notes(notes: tuple[str, ...]) -> list[str]:
    return [*(f"- {note}" for note in notes), ""] if notes else []


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.1f}"


def _num(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"
