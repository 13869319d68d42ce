"""A sweep's report over its training seeds: the paper's sensor-configuration table (mean ±
standard deviation over seeds, and each seed's AP with its bootstrap interval), AP by distance
ring (mean over seeds), the plot, and the verdicts of the sweep's findings
(`gsf_eval.findings`), computed from those numbers, never typed.

Written to OUT/compare: sweep.md (what docs/results.md's sweep sections are generated from,
`scripts/sweep_results.py`), sweep.json (every number) and ap_vs_distance.png.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gsf_data.store.atomic import atomic_write_bytes, write_json
from gsf_eval.compare import ComparedRun
from gsf_eval.findings import Finding, RunSeed, findings_table, judge
from gsf_eval.metrics import BucketMetrics
from gsf_eval.plots import plot_ap_vs_distance
from gsf_eval.report import describe_settings, interval
from gsf_model.config import ModelConfig

if TYPE_CHECKING:
    from gsf_model.ablate import Sweep

SWEEP_TABLE = "sweep.md"
SWEEP_JSON = "sweep.json"
SWEEP_PLOT = "ap_vs_distance.png"


def run_results(compared: Mapping[int, Sequence[ComparedRun]]) -> dict[str, dict[int, RunSeed]]:
    """results[run name][seed]: each run's headline numbers at each seed."""
    results: dict[str, dict[int, RunSeed]] = {}
    for seed, rows in compared.items():
        for row in rows:
            head = row.evaluation.headline
            results.setdefault(row.run.path.parent.name, {})[seed] = RunSeed(
                ap=None if head.ap is None else 100 * head.ap,
                depth_error=None
                if head.mean_depth_error_m is None
                else 100 * head.mean_depth_error_m,
                ap_samples=head.ap_samples,
                frames_digest=row.evaluation.frames_digest,
            )
    return results


def write_sweep_report(
    sweep: Sweep,
    compared: Mapping[int, Sequence[ComparedRun]],
    configs: Mapping[str, ModelConfig],
    out_dir: Path,
    parity: Sequence[str] = (),
    left_out: Mapping[str, Sequence[int]] | None = None,
) -> list[Path]:
    """sweep.md, sweep.json and ap_vs_distance.png in `out_dir`; parity: the ways the runs
    differ beyond their encoders (`sweep_parity`), stated under the table; left_out: the
    seeds of each run that were not finished and are missing from `compared`, named under
    the table and in sweep.json."""
    out_dir.mkdir(parents=True, exist_ok=True)
    results = run_results(compared)
    findings = [judge(claim, results) for claim in sweep.claims]
    first = next(iter(compared.values()))
    settings = first[0].evaluation.settings
    seeds = sorted(compared)
    text = [
        f"{settings.category}: BEV AP ({describe_settings(settings)}), split "
        f"{first[0].run.split or 'all'} ({first[0].evaluation.num_frames} frames, "
        f"{first[0].evaluation.headline.num_gt} objects); training seeds "
        f"{', '.join(map(str, seeds))}; intervals: 95 % bootstrap over frames.",
        "",
        sweep_table(sweep, compared, configs),
        ring_table(compared),
    ]
    if left_out:
        missing = "; ".join(
            f"{name} (seed{'s' if len(ss) > 1 else ''} {', '.join(map(str, ss))})"
            for name, ss in left_out.items()
        )
        text.append(f"Not finished, left out: {missing}.\n")
    if parity:
        text.append("Not a sensor comparison alone: " + "; ".join(parity) + ".\n")
    if findings:
        text += [
            "Findings (verdicts computed by `gsf_eval.findings`):",
            "",
            findings_table(findings),
        ]
    markdown = out_dir / SWEEP_TABLE
    atomic_write_bytes(markdown, "\n".join(text).encode())
    numbers = out_dir / SWEEP_JSON
    write_json(numbers, _as_json(sweep, results, findings, seeds, left_out or {}))
    plot = plot_ap_vs_distance(
        [
            (plot_label(name, sorted(results[name]), seeds), rings)
            for name, rings in mean_rings(compared).items()
        ],
        out_dir / SWEEP_PLOT,
        title=f"{settings.category}: BEV AP by distance, mean of seeds "
        f"{', '.join(map(str, seeds))} "
        f"({describe_settings(settings)})",
        iou_threshold=settings.iou_threshold,
        show_counts=True,
        bars="lowest to highest seed",
    )
    return [markdown, numbers, plot]


def sweep_table(
    sweep: Sweep, compared: Mapping[int, Sequence[ComparedRun]], configs: Mapping[str, ModelConfig]
) -> str:
    """One row per run: sensors, AP mean ± std over seeds, each seed's AP and interval, depth
    error and latency (means over seeds) and the device latency was measured on."""
    seeds = sorted(compared)
    by_seed = {seed: {r.run.path.parent.name: r for r in rows} for seed, rows in compared.items()}
    iou = next(iter(compared.values()))[0].evaluation.settings.iou_threshold
    seed_columns = " | ".join(f"seed {s}: AP [95 % interval]" for s in seeds)
    lines = [
        f"| run | LiDAR | vision | AP@{iou:g} (%), mean ± std | {seed_columns} | "
        "depth error (cm) | latency (ms) | device |",
        "|---|---|---|---:|" + "---:|" * len(seeds) + "---:|---:|---|",
    ]
    for run in sweep.runs:
        cells = [by_seed[s].get(run.name) for s in seeds]
        rows = [r for r in cells if r is not None]
        heads = [r.evaluation.headline for r in rows]
        aps = [100 * h.ap for h in heads if h.ap is not None]
        depth = [100 * h.mean_depth_error_m for h in heads if h.mean_depth_error_m is not None]
        latency = [r.run.latency_ms_mean for r in rows if r.run.latency_ms_mean is not None]
        encoders = configs[run.name].encoders
        lidar = run.dataset if any("sensor" in e for e in encoders) else "-"
        cameras = sorted({c for e in encoders for c in e.get("cameras", [])})
        vision = f"{len(cameras)} camera{'s' if len(cameras) != 1 else ''}" if cameras else "-"
        per_seed = " | ".join(_seed_cell(r) for r in cells)
        devices = sorted({r.run.device for r in rows if r.run.device})
        lines.append(
            f"| {run.name} | {lidar} | {vision} | {_mean_std(aps)} | {per_seed} | "
            f"{_mean(depth)} | {_mean(latency)} | {', '.join(devices) or '-'} |"
        )
    return "\n".join(lines) + "\n"


def plot_label(name: str, run_seeds: Sequence[int], seeds: Sequence[int]) -> str:
    """A run's name in the plot's legend, with the seeds it has when it lacks some of the
    table's (a partial sweep), e.g. "cv_supervised (seed 0 of 0, 1, 2)"."""
    if list(run_seeds) == list(seeds):
        return name
    plural = "s" if len(run_seeds) > 1 else ""
    return f"{name} (seed{plural} {', '.join(map(str, run_seeds))} of {', '.join(map(str, seeds))})"


def _seed_cell(row: ComparedRun | None) -> str:
    """One seed's AP and interval in the table; a run that seed has not finished says so."""
    if row is None:
        return "not finished"
    head = row.evaluation.headline
    return "-" if head.ap is None else f"{100 * head.ap:.1f} {interval(head.ap_interval)}"


def mean_rings(compared: Mapping[int, Sequence[ComparedRun]]) -> dict[str, list[BucketMetrics]]:
    """Each run's rings with the mean AP over seeds, and as interval the lowest and highest
    seed's AP (ground truth counts are the first seed's: every seed scores the same frames)."""
    by_run: dict[str, list[tuple[BucketMetrics, ...]]] = {}
    for rows in compared.values():
        for row in rows:
            by_run.setdefault(row.run.path.parent.name, []).append(
                row.evaluation.headline.ap_by_distance
            )
    out = {}
    for name, seeds in by_run.items():
        rings = []
        for ring in zip(*seeds, strict=True):
            aps = [r.ap for r in ring if r.ap is not None]
            rings.append(
                BucketMetrics(
                    min_m=ring[0].min_m,
                    max_m=ring[0].max_m,
                    ap=float(np.mean(aps)) if aps else None,
                    num_gt=ring[0].num_gt,
                    num_tp=ring[0].num_tp,
                    num_fp=ring[0].num_fp,
                    mean_depth_error_m=ring[0].mean_depth_error_m,
                    ap_interval=(min(aps), max(aps)) if len(aps) > 1 else None,
                )
            )
        out[name] = rings
    return out


def ring_table(compared: Mapping[int, Sequence[ComparedRun]]) -> str:
    """AP (%) by distance ring, mean over seeds, and the ground truth per ring."""
    rings = mean_rings(compared)
    if not rings:
        return ""
    first = next(iter(rings.values()))
    header = " | ".join(f"{r.min_m:g}-{r.max_m:g}" for r in first)
    lines = [
        f"| run (AP %, mean of seeds) | {header} |",
        "|---|" + "---:|" * len(first),
    ]
    for name, run_rings in rings.items():
        cells = " | ".join("-" if r.ap is None else f"{100 * r.ap:.0f}" for r in run_rings)
        lines.append(f"| {name} | {cells} |")
    lines.append("| objects | " + " | ".join(str(r.num_gt) for r in first) + " |")
    return "\n".join(lines) + "\n"


def _as_json(
    sweep: Sweep,
    results: Mapping[str, Mapping[int, RunSeed]],
    findings: Sequence[Finding],
    seeds: Sequence[int],
    left_out: Mapping[str, Sequence[int]],
) -> dict[str, Any]:
    return {
        "sweep": sweep.name,
        "seeds": list(seeds),
        "not_finished": {name: list(ss) for name, ss in left_out.items()},
        "runs": {
            name: {
                str(seed): {"ap": r.ap, "depth_error_cm": r.depth_error}
                for seed, r in sorted(by_seed.items())
            }
            for name, by_seed in results.items()
        },
        "findings": [
            {
                "text": f.claim.text,
                "relation": f.claim.relation,
                "a": f.claim.a,
                "b": f.claim.b,
                "margin": f.claim.margin,
                "metric": f.claim.metric,
                "paper": f.claim.paper,
                "verdict": f.verdict,
                "difference": f.difference,
                "uncertainty": f.uncertainty,
                "seed_spread": f.seed_spread,
                "frames_spread": f.frames_spread,
                "per_seed": list(f.per_seed),
            }
            for f in findings
        ],
    }


def _mean_std(values: Sequence[float]) -> str:
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.1f}"
    return f"{np.mean(values):.1f} ± {np.std(values, ddof=1):.1f}"


def _mean(values: Sequence[float]) -> str:
    return "-" if not values else f"{np.mean(values):.1f}"
